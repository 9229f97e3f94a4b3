"""Body completion: the visible reconstructed body plus the body model under the garment.

The paper completes the hidden body with the parametric model and stitches it to the
visible body; the authors' release does it with MeshLab's Poisson reconstruction through
the command line. Here both parts are signed distance fields on the same tet grid, combined
and extracted again with `marching_tets`, in process:

    f(x) = min(visible(x), hidden(x))
    hidden(x)  = max(body_model_sdf(x), clothed_sdf(x) + clearance)
                 (with `tight_gap`, blended towards clothed_sdf(x) + clearance where the
                 garment is that near the body model: the skin under a tight garment)
    visible(x) = clothed_sdf(x) + clearance * ramp(x)   where x is nearer the visible body
                 than the garment and within `visible_depth` of it, +inf elsewhere

with clothed_sdf the exact signed distance to the reconstructed clothed surface, and the
visible body the body faces some camera saw (all of them when no views are given): a closing
surface no camera saw, such as the underside of a skirt's hem, is not body skin, and the body
model takes its place.

`hidden` is the body model clipped to stay `clearance` inside the clothed surface, so no
garment vertex lies inside the body; `visible` is the reconstructed surface itself where the
images saw skin, drawn in by up to `clearance` towards the seam (`ramp` is 1 at the seam and
0 from `seam_width` on) so the garment's edge stays outside too. The extracted zero level of
a field on a tet grid is closed and manifold once the grid's own boundary is kept off it
(outer boundary positive, inner boundary negative), and the largest component is kept.
Linear interpolation on the grid can bring the extracted hidden body a few millimetres
closer to the garment than the field says in tight concave creases (crotch, armpits: an
error of about cell^2 / (8 radius)); `push_outside` then moves the few garment vertices
concerned out of the body (moving the body instead folds it, which makes inside and
outside ambiguous).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..errors import OptimizationError
from .marching_tets import marching_tets
from .mesh import is_consistently_oriented, is_manifold, is_watertight, remove_unused_vertices
from .regions import connected_components
from .sdf import MeshSDF
from .tetgrid import TetGrid

# Field values this close to zero (in cells) are moved off it, so no output vertex lands on
# a grid vertex (that would make zero-area triangles).
_ZERO_NUDGE = 1e-3
_FAR = 1.0  # metres: "outside" for the field beyond the visible zone


@dataclass(frozen=True)
class CompletedBody:
    """A completed body mesh.

    Attributes:
        verts: (V, 3) float32 metres, canonical space.
        faces: (F, 3) int32, outward wound, watertight and manifold.
        visible: (F,) bool, faces that come from the reconstructed visible body (the others
            are the completed, hidden body).
    """

    verts: np.ndarray
    faces: np.ndarray
    visible: np.ndarray


def boundary_vertices(grid: TetGrid) -> torch.Tensor:
    """(Vt,) bool: grid vertices on the boundary of the tet mesh (faces used by one tet)."""
    tets = grid.tets.cpu().numpy()
    local = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    faces = np.sort(tets[:, local].reshape(-1, 3), axis=1)
    _, inverse, counts = np.unique(faces, axis=0, return_inverse=True, return_counts=True)
    on_boundary = faces[counts[inverse.reshape(-1)] == 1].reshape(-1)
    mask = np.zeros(grid.num_verts, dtype=bool)
    mask[on_boundary] = True
    return torch.from_numpy(mask).to(grid.verts.device)


def seal_boundary(field: torch.Tensor, boundary: torch.Tensor, inside: torch.Tensor,
                  value: float) -> torch.Tensor:
    """Keep the zero level off the grid's boundary: outer boundary >= value, inner <= -value.

    Args:
        field: (Vt,) float sdf-like values, metres.
        boundary: (Vt,) bool from `boundary_vertices`.
        inside: (Vt,) bool, which side of the band each boundary vertex is on (grid.sdf < 0).
        value: positive magnitude, metres.
    Returns:
        (Vt,) the sealed field (differentiable where not clamped).
    """
    outer = boundary & ~inside
    inner = boundary & inside
    field = torch.where(outer, field.clamp_min(value), field)
    return torch.where(inner, field.clamp_max(-value), field)


def _nearest_distance(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    if len(points) == 0:
        return np.full(len(queries), np.inf)
    return cKDTree(points).query(queries, k=1, workers=-1)[0]


def _largest_component(verts: np.ndarray, faces: np.ndarray):
    count, comp = connected_components(faces)
    if count > 1:
        keep = comp == np.bincount(comp).argmax()
        faces = faces[keep]
    return remove_unused_vertices(verts, faces)


def complete_body(grid: TetGrid, verts: torch.Tensor, surface_verts: np.ndarray,
                  surface_faces: np.ndarray, cloth_faces: np.ndarray,
                  body_model_sdf: torch.Tensor, clearance: float = 0.004,
                  visible_depth: float = 0.04, seam_width: float = 0.02,
                  seen_faces: np.ndarray | None = None,
                  tight_gap: float = 0.0) -> CompletedBody:
    """Build one watertight, manifold body from the visible body and the body model.

    Args:
        grid: the TetGrid of the reconstruction.
        verts: (Vt, 3) float32 metres, the (deformed) grid vertex positions.
        surface_verts, surface_faces: (S, 3) float metres and (F, 3) int: the reconstructed
            clothed surface, closed, manifold and outward wound (after the hmSDF split).
        cloth_faces: (F,) bool, the garment's faces of that surface (the rest is visible body).
        body_model_sdf: (Vt,) float32 metres, the body model's SDF at `verts`.
        clearance: how far inside the clothed surface the hidden body stays, metres.
        visible_depth: depth of the visible-body zone under its surface, metres.
        seam_width: distance over which the visible body is drawn in near the seam, metres.
        seen_faces: (F,) bool, the faces some camera saw; None: all. Body faces no camera
            saw are completed from the body model like the clothing's.
        tight_gap: where the clothed surface is within half this distance of the body
            model (a tight garment), the hidden body fills the gap up to `clearance` inside
            it, so the body under a tight garment has the garment's size rather than the
            body model's; blended out towards a gap of `tight_gap` (metres; 0: the body
            model as it is).
    Returns:
        CompletedBody.
    Raises:
        OptimizationError when the result is empty or not watertight and manifold.
    """
    surface_verts = np.asarray(surface_verts, np.float64)
    surface_faces = np.asarray(surface_faces, np.int64)
    cloth_faces = np.asarray(cloth_faces, bool)
    surface_sdf = MeshSDF(surface_verts, surface_faces)
    skin_faces = ~cloth_faces if seen_faces is None else ~cloth_faces & np.asarray(seen_faces,
                                                                                  bool)
    if not skin_faces.any():
        skin_faces = ~cloth_faces  # nothing seen: keep the reconstruction rather than nothing
    cloth_points = surface_verts[np.unique(surface_faces[cloth_faces])]
    visible_points = surface_verts[np.unique(surface_faces[skin_faces])]
    with torch.no_grad():
        x = verts.detach().cpu().double().numpy()
        # The exact distance to the clothed surface, not the optimized field (which is only
        # roughly a distance): the clearance is then metres, not field units.
        s = surface_sdf(x, band=visible_depth + 2 * grid.cell)
        d_body = body_model_sdf.detach().cpu().double().numpy()
        d_cloth = _nearest_distance(cloth_points, x)
        d_vis = _nearest_distance(visible_points, x)
        hidden = np.maximum(d_body, s + clearance)
        if tight_gap > 0:
            # Between the body model and the clothed surface the gap is about d_body - s.
            # Where it is under half of tight_gap the skin follows the garment, beyond
            # tight_gap the body model stays, and the two fields are blended in between
            # (a switch would leave a step in the body).
            follow = np.clip(2.0 - 2.0 * (d_body - s) / tight_gap, 0.0, 1.0)
            hidden = follow * (s + clearance) + (1.0 - follow) * hidden
        ramp = np.clip(1.0 - (d_cloth - d_vis) / max(seam_width, 1e-9), 0.0, 1.0)
        zone = (d_vis < d_cloth) & (d_vis <= visible_depth)
        visible = np.where(zone, s + clearance * ramp, _FAR)
        field = np.minimum(visible, hidden)
        nudge = _ZERO_NUDGE * grid.cell
        field = np.where(np.abs(field) < nudge, nudge, field)
        boundary = boundary_vertices(grid)
        if not (field[~boundary.cpu().numpy()] < 0).any():
            raise OptimizationError("body completion produced an empty surface: the clothed SDF "
                                "and the body model do not overlap (check the motion and shape)")
        field_t = torch.from_numpy(field).to(grid.verts.device, torch.float32)
        inside = grid.sdf.to(field_t.device) < 0 if grid.sdf is not None else field_t < 0
        field_t = seal_boundary(field_t, boundary, inside, grid.cell)
        # Wound on the undeformed grid (all tets positive), placed on the deformed one.
        _, out_f, edges = marching_tets(grid.verts, field_t, grid)
        x = verts.detach().float()
        x_a, x_b = x[edges.edge_verts[:, 0]], x[edges.edge_verts[:, 1]]
        out_v = x_a + edges.weight.unsqueeze(1) * (x_b - x_a)
    v, f, _ = _largest_component(out_v.cpu().numpy(), out_f.cpu().numpy())
    if not (is_watertight(f) and is_manifold(f) and is_consistently_oriented(f)):
        raise OptimizationError("body completion is not watertight and manifold; this is a bug "
                                "(please report it with the result folder)")
    centroids = v[f].mean(axis=1)
    near_vis = _nearest_distance(visible_points, centroids)
    near_cloth = _nearest_distance(cloth_points, centroids)
    visible_face = near_vis < np.minimum(near_cloth, clearance + grid.cell)
    return CompletedBody(v.astype(np.float32), f.astype(np.int32), visible_face)


def push_outside(points: np.ndarray, body: CompletedBody, margin: float,
                 iterations: int = 3) -> tuple[np.ndarray, int, float]:
    """Move the points that are inside the body, or closer than `margin` to it, out.

    The last guarantee that no garment vertex is inside the body: where the piecewise-linear
    extraction leaves a body triangle across a garment vertex (a few millimetres at most),
    the vertex moves to `margin` outside, along the direction to its nearest body point.

    Args:
        points: (P, 3) float metres (garment vertices). body: the completed body.
        margin: metres.
    Returns:
        (P, 3) float32 moved points, how many moved and the largest move (metres).
    """
    start = np.asarray(points, np.float64)
    p = start.copy()
    sdf = MeshSDF(body.verts, body.faces)
    moved = np.zeros(len(p), bool)
    for _ in range(iterations):
        signed, closest = sdf.query(p)
        bad = signed < 0.99 * margin
        if not bad.any():
            break
        offset = p[bad] - closest[bad]
        length = np.linalg.norm(offset, axis=1, keepdims=True)
        direction = np.where(signed[bad, None] < 0, -offset, offset) / np.maximum(length, 1e-12)
        p[bad] = closest[bad] + margin * direction
        moved |= bad
    largest = float(np.linalg.norm(p - start, axis=1).max(initial=0.0))
    return p.astype(np.float32), int(moved.sum()), largest
