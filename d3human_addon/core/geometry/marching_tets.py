"""Differentiable marching tetrahedra on a `TetGrid`.

One output vertex per grid edge whose endpoints have opposite signs, placed where the linear
interpolation of the sdf along the edge is zero. Because the grid's edge list is unique, the
vertex is shared by every tetrahedron around that edge without any per-step deduplication.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import InputError, OptimizationError
from .tetgrid import TET_EDGE_PAIRS, TetGrid


def _triangle_table() -> tuple[np.ndarray, np.ndarray]:
    """Triangles of each of the 16 inside/outside configurations of a tetrahedron.

    The configuration code sets bit i when corner i is inside (sdf < 0). Triangles are given
    as local edge indices (TET_EDGE_PAIRS order); their winding is fixed per face later, from
    the geometry, so the table only has to get the topology right.

    Returns:
        table: (16, 2, 3) int64 local edge indices, rows past `count` are zero.
        count: (16,) int64 number of triangles (0, 1 or 2).
    """
    table = np.zeros((16, 2, 3), dtype=np.int64)
    count = np.zeros(16, dtype=np.int64)
    pair_index = {tuple(p): k for k, p in enumerate(TET_EDGE_PAIRS.tolist())}

    def edge(a: int, b: int) -> int:
        return pair_index[(min(a, b), max(a, b))]

    for code in range(16):
        inside = [c for c in range(4) if code >> c & 1]
        outside = [c for c in range(4) if not code >> c & 1]
        if len(inside) in (1, 3):
            lone, others = (inside[0], outside) if len(inside) == 1 else (outside[0], inside)
            table[code, 0] = [edge(lone, o) for o in others]
            count[code] = 1
        elif len(inside) == 2:
            (i0, i1), (o0, o1) = inside, outside
            # A cycle: consecutive crossing edges share a corner, so they lie on a common
            # tetrahedron face and the quad's sides are the cut lines of those faces.
            quad = [edge(i0, o0), edge(i0, o1), edge(i1, o1), edge(i1, o0)]
            table[code, 0] = quad[:3]
            table[code, 1] = [quad[0], quad[2], quad[3]]
            count[code] = 2
    return table, count


TRIANGLE_TABLE, TRIANGLE_COUNT = _triangle_table()


@dataclass(frozen=True, eq=False)
class SurfaceEdges:
    """Where each marching-tets output vertex came from.

    Attributes:
        edge_idx: (S,) int64 indices into `grid.edges`, one crossing edge per surface vertex.
        edge_verts: (S, 2) int64 grid vertex indices (a, b) of that edge, a < b.
        weight: (S,) float, same dtype/device as the sdf: the vertex is
            (1 - weight) * x_a + weight * x_b with weight = sdf_a / (sdf_a - sdf_b); keeps
            its autograd graph to the sdf.
        face_tet: (F,) int64 index of the tetrahedron each output face came from.
    """

    edge_idx: torch.Tensor
    edge_verts: torch.Tensor
    weight: torch.Tensor
    face_tet: torch.Tensor


def marching_tets(verts: torch.Tensor, sdf: torch.Tensor, grid: TetGrid
                  ) -> tuple[torch.Tensor, torch.Tensor, SurfaceEdges]:
    """Extract the zero level set of a per-vertex sdf on a tetrahedral grid.

    Corners with sdf < 0 are inside; sdf == 0 counts as outside. Every face is wound so its
    normal (right-hand rule) points from the inside corners of its tetrahedron to the outside
    ones, so a closed surface has positive signed volume.

    Args:
        verts: (Vt, 3) float tensor, metres: grid vertex positions, usually
            `grid.verts + offsets` (deformed); gradients flow to it.
        sdf: (Vt,) float tensor, metres, same device; gradients flow to it.
        grid: the TetGrid (on the same device) whose topology is used.
    Returns:
        surf_verts: (S, 3) float tensor, metres, differentiable in `verts` and `sdf`.
        faces: (F, 3) int64 tensor, indices into surf_verts, outward wound.
        edge_info: SurfaceEdges, for interpolating other per-grid-vertex fields
            (see `hmsdf.interpolate_on_surface`).
    An sdf with no sign change gives S = F = 0 (empty tensors); callers decide if that is
    an error. An sdf exactly 0 at a grid vertex next to an inside one puts output vertices
    on that grid vertex (zero-area faces); nudge exact zeros first where that matters.
    Raises:
        InputError: wrong shapes, types or devices.
        OptimizationError: the sdf contains NaN or infinity.
    """
    _check_inputs(verts, sdf, grid)
    if not bool(torch.isfinite(sdf.detach()).all()):
        raise OptimizationError("marching_tets: the sdf contains NaN or infinite values")
    inside = sdf.detach() < 0
    surf_verts, edge_idx, edge_verts, weight = _edge_vertices(verts, sdf, inside, grid.edges)
    faces, face_tet = _tet_faces(verts.detach(), surf_verts.detach(), inside, edge_idx, grid)
    return surf_verts, faces, SurfaceEdges(edge_idx, edge_verts, weight, face_tet)


def gather_rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x[idx] for an integer index of any shape, via index_select (about twice as fast on
    CPU as advanced indexing, and differentiable the same way).

    Args:
        x: (N, ...) tensor; idx: (...) int64 tensor on the same device.
    Returns:
        (*idx.shape, *x.shape[1:]) tensor.
    """
    return x.index_select(0, idx.reshape(-1)).view(*idx.shape, *x.shape[1:])


def _edge_vertices(verts, sdf, inside, edges):
    """One vertex per crossing edge: (S, 3) positions, (S,) edge ids, (S, 2) ends, (S,) weights."""
    ends_inside = gather_rows(inside, edges)                          # (E, 2)
    edge_idx = torch.nonzero(ends_inside[:, 0] != ends_inside[:, 1]).squeeze(1)
    edge_verts = gather_rows(edges, edge_idx)
    s = gather_rows(sdf, edge_verts)                                  # (S, 2)
    # The two ends have opposite signs (one < 0, the other >= 0): the denominator is never 0.
    weight = s[:, 0] / (s[:, 0] - s[:, 1])
    x = gather_rows(verts, edge_verts)                                # (S, 2, 3)
    return x[:, 0] + weight.unsqueeze(1) * (x[:, 1] - x[:, 0]), edge_idx, edge_verts, weight


def _tet_faces(verts, surf_verts, inside, edge_idx, grid):
    """(F, 3) outward faces over the surface vertices and (F,) the tet of each face."""
    device = verts.device
    edge_to_surf = torch.full((grid.num_edges,), -1, dtype=torch.int64, device=device)
    edge_to_surf[edge_idx] = torch.arange(edge_idx.shape[0], dtype=torch.int64, device=device)
    # uint8 arithmetic: the code is computed for every tet each step, so keep it narrow.
    corner = gather_rows(inside.to(torch.uint8), grid.tets)           # (T, 4)
    code = corner[:, 0] + 2 * corner[:, 1] + 4 * corner[:, 2] + 8 * corner[:, 3]
    tet_idx = torch.nonzero((code > 0) & (code < 15)).squeeze(1)
    code = code[tet_idx].long()
    table = torch.as_tensor(TRIANGLE_TABLE, device=device)[code]      # (Tv, 2, 3)
    count = torch.as_tensor(TRIANGLE_COUNT, device=device)[code]      # (Tv,)
    local_surf = gather_rows(edge_to_surf, gather_rows(grid.tet_edges, tet_idx))  # (Tv, 6)
    tri = torch.gather(local_surf, 1, table.reshape(-1, 6)).reshape(-1, 2, 3)
    present = torch.arange(2, device=device).unsqueeze(0) < count.unsqueeze(1)
    face_local = torch.arange(tet_idx.shape[0], device=device).unsqueeze(1).expand(-1, 2)[present]
    out_dir = _outward_directions(verts, gather_rows(grid.tets, tet_idx), corner[tet_idx])
    faces = _orient(tri[present], surf_verts, gather_rows(out_dir, face_local))
    return faces, tet_idx[face_local]


def _outward_directions(verts: torch.Tensor, tets: torch.Tensor, corner_inside: torch.Tensor
                        ) -> torch.Tensor:
    """(Tv, 3) vector from the inside corners' centroid to the outside corners' centroid.

    Inside a tetrahedron the piecewise-linear sdf is linear, its faces lie in the zero plane,
    and this vector has a positive component along the sdf gradient (the sdf is larger at the
    outside centroid), so it decides the winding even for deformed or inverted tets.
    """
    inside = corner_inside.to(verts.dtype)                            # (Tv, 4)
    n_in = inside.sum(1, keepdim=True)
    w = (1 - inside) / (4 - n_in) - inside / n_in
    return (gather_rows(verts, tets) * w.unsqueeze(2)).sum(1)


def _orient(faces: torch.Tensor, surf_verts: torch.Tensor, out_dir: torch.Tensor) -> torch.Tensor:
    """Swap two corners of the faces whose right-hand normal opposes `out_dir` (F, 3)."""
    p = gather_rows(surf_verts, faces)
    normal = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=1)
    flip = ((normal * out_dir).sum(1) < 0).unsqueeze(1)
    return torch.where(flip, faces[:, [0, 2, 1]], faces)


def _check_inputs(verts: torch.Tensor, sdf: torch.Tensor, grid: TetGrid) -> None:
    if not isinstance(verts, torch.Tensor) or not isinstance(sdf, torch.Tensor):
        raise InputError("marching_tets expects torch tensors for verts and sdf")
    if verts.shape != (grid.num_verts, 3):
        raise InputError(f"marching_tets verts must have shape ({grid.num_verts}, 3) for this "
                         f"grid, got {tuple(verts.shape)}")
    if sdf.shape != (grid.num_verts,):
        raise InputError(f"marching_tets sdf must have shape ({grid.num_verts},) for this grid, "
                         f"got {tuple(sdf.shape)}")
    if verts.device != grid.edges.device or sdf.device != grid.edges.device:
        raise InputError(f"marching_tets verts ({verts.device}), sdf ({sdf.device}) and grid "
                         f"({grid.edges.device}) must be on one device; use grid.to(device)")
