"""Split a watertight surface into clothing and body along the zero level of the hmSDF.

The hmSDF (the paper's human manifold signed distance field) is positive on clothing and
negative on visible body. It lives on the tet grid vertices, is carried onto the marching-tets
surface with the marching weights, and each surface triangle is then cut where its linear
interpolation is zero, GShell-style: new vertices on the crossing surface edges, differentiable
in the positions and in the hmSDF, shared by the two triangles of each edge.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import InputError
from .marching_tets import SurfaceEdges, gather_rows
from .mesh import remove_unused_vertices

# Face labels, the same numbers as the sequence masks (0 background, 1 body, 2 clothing).
BODY = 1
CLOTH = 2

# Cuts closer than this fraction of an edge to a vertex snap to the vertex, which keeps the
# pieces away from slivers (and exactly-zero hmSDF values need no special case).
DEFAULT_SNAP = 1e-4


def interpolate_on_surface(field: torch.Tensor, edge_info: SurfaceEdges) -> torch.Tensor:
    """Carry a per-grid-vertex field onto the marching-tets vertices with the marching weights.

    Args:
        field: (Vt,) or (Vt, C) float tensor on the grid vertices (any unit).
        edge_info: SurfaceEdges returned by `marching_tets` for the same grid.
    Returns:
        (S,) or (S, C) tensor, same dtype/device; differentiable in `field` and, through the
        weights, in the sdf.
    """
    f = gather_rows(field, edge_info.edge_verts)                      # (S, 2, ...)
    w = edge_info.weight.to(field.dtype)
    if field.ndim == 2:
        w = w.unsqueeze(1)
    return f[:, 0] + w * (f[:, 1] - f[:, 0])


def _split_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pieces of a triangle for each of the 27 sign patterns of its corners.

    Pattern code = sum_i (s_i + 1) * 3**i with s_i in {-1, 0, +1}. Slots 0-2 are the corners,
    slots 3, 4, 5 the cut points on edges (0,1), (1,2), (2,0) (present when the two corners
    have opposite nonzero signs). Walking the triangle's boundary in its own order and keeping
    the points on one side gives each piece as a convex polygon with the triangle's winding;
    a fan triangulates it. A triangle with every corner at zero is clothing (hm >= 0).

    Returns:
        slots: (27, 3, 3) int64 slot indices per output triangle (unused rows zero).
        labels: (27, 3) int64 BODY or CLOTH per output triangle.
        count: (27,) int64 output triangles (1 to 3).
    """
    slots = np.zeros((27, 3, 3), dtype=np.int64)
    labels = np.zeros((27, 3), dtype=np.int64)
    count = np.zeros(27, dtype=np.int64)
    for signs in itertools.product((-1, 0, 1), repeat=3):
        code = sum((s + 1) * 3 ** i for i, s in enumerate(signs))
        boundary = []                                    # (slot, sign) around the triangle
        for i in range(3):
            j = (i + 1) % 3
            boundary.append((i, signs[i]))
            if signs[i] * signs[j] < 0:
                boundary.append((3 + i, 0))
        sides = [(CLOTH, 1)] if not any(signs) else [(CLOTH, 1), (BODY, -1)]
        n = 0
        for label, side in sides:
            piece = [slot for slot, s in boundary if s * side >= 0]
            signed = any(s * side > 0 for _, s in boundary)
            if len(piece) < 3 or (any(signs) and not signed):
                continue
            for k in range(1, len(piece) - 1):
                slots[code, n] = [piece[0], piece[k], piece[k + 1]]
                labels[code, n] = label
                n += 1
        count[code] = n
    return slots, labels, count


SPLIT_SLOTS, SPLIT_LABELS, SPLIT_COUNT = _split_table()


@dataclass(frozen=True, eq=False)
class SplitSurface:
    """A surface cut along hm = 0: one vertex array, faces labelled clothing or body.

    Attributes:
        verts: (S + C, 3) float tensor, metres: the S input vertices, then C cut vertices;
            differentiable in the input positions and (cut vertices) in hm.
        faces: (F', 3) int64 indices into verts, wound like the input faces.
        face_labels: (F',) int64, CLOTH (2) where hm >= 0, BODY (1) where hm <= 0.
        face_parent: (F',) int64 index of the input face each face was cut from.
        vert_hm: (S + C,) float tensor, the input hm, then 0 at the cut vertices (input
            vertices snapped onto the cut keep their tiny value).
        cut_edges: (C, 2) int64 input vertex pairs (a < b) of the cut vertices.
        cut_weight: (C,) float, cut vertex = (1 - w) * v_a + w * v_b, w = hm_a / (hm_a - hm_b).
    The two parts share the cut vertices (and input vertices snapped onto the cut), so their
    boundaries coincide exactly.
    """

    verts: torch.Tensor
    faces: torch.Tensor
    face_labels: torch.Tensor
    face_parent: torch.Tensor
    vert_hm: torch.Tensor
    cut_edges: torch.Tensor
    cut_weight: torch.Tensor

    def part(self, label: int, face_labels: torch.Tensor | None = None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The faces of one label as a compact mesh.

        Args:
            label: CLOTH or BODY.
            face_labels: optional (F',) labels to use instead of `self.face_labels`
                (for example after `aggregate_regions`).
        Returns:
            verts: (V_p, 3) float tensor, metres, differentiable (indexing keeps the graph).
            faces: (F_p, 3) int64 indices into the part's verts.
            vert_idx: (V_p,) int64 indices of the part's verts in `self.verts`.
        """
        labels = self.face_labels if face_labels is None else \
            torch.as_tensor(face_labels, device=self.faces.device)
        if labels.shape != self.face_labels.shape:
            raise InputError(f"face_labels must have shape {tuple(self.face_labels.shape)}, "
                             f"got {tuple(labels.shape)}")
        return remove_unused_vertices(self.verts, self.faces[labels == label])

    def cloth(self, face_labels: torch.Tensor | None = None):
        """`part(CLOTH, face_labels)`."""
        return self.part(CLOTH, face_labels)

    def body(self, face_labels: torch.Tensor | None = None):
        """`part(BODY, face_labels)`."""
        return self.part(BODY, face_labels)


def _mixed(face_sign: torch.Tensor) -> torch.Tensor:
    """(F,) bool: the face has a positive and a negative corner (it must be cut)."""
    return (face_sign.max(1).values > 0) & (face_sign.min(1).values < 0)


def _signs(hm: torch.Tensor, faces: torch.Tensor, snap: float) -> torch.Tensor:
    """(S,) int64 sign of hm per vertex, 0 for vertices on the cut.

    A vertex is on the cut when hm is exactly 0 or when a crossing edge would be cut within
    `snap` (fraction of the edge) of it. Snapping removes crossing edges and never creates
    new ones, so one pass leaves every remaining cut strictly inside [snap, 1 - snap].
    """
    h = hm.detach()
    sign = torch.sign(h).long()
    mixed = faces[_mixed(gather_rows(sign, faces))]
    a, b = mixed, mixed[:, [1, 2, 0]]
    cross = sign[a] * sign[b] < 0
    a, b = a[cross], b[cross]
    t = h[a] / (h[a] - h[b])
    sign[a[t < snap]] = 0
    sign[b[t > 1 - snap]] = 0
    return sign


def split_by_hmsdf(surf_verts: torch.Tensor, faces: torch.Tensor, hm: torch.Tensor,
                   snap: float = DEFAULT_SNAP) -> SplitSurface:
    """Cut every triangle along hm = 0 and label the pieces clothing (hm > 0) or body (hm < 0).

    A triangle with corners of both signs becomes a triangle and a quad (3 triangles), or,
    when the cut passes through a corner, 2 triangles. Cut vertices are shared by the two
    triangles of their edge; no degenerate triangle is made (see `snap`).

    Args:
        surf_verts: (S, 3) float tensor, metres (for instance from `marching_tets`).
        faces: (F, 3) int64 tensor, indices into surf_verts.
        hm: (S,) float tensor, hmSDF per surface vertex (see `interpolate_on_surface`).
        snap: cuts closer than this fraction of an edge length to a vertex move onto the
            vertex (which then belongs to both parts); in [0, 0.5).
    Returns:
        SplitSurface; its faces are the uncut input faces in input order, then the pieces of
        the cut ones.
    """
    _check_split_inputs(surf_verts, faces, hm, snap)
    sign = _signs(hm, faces, snap)
    face_sign = gather_rows(sign, faces)
    mixed = _mixed(face_sign)
    # Uncut faces keep their corners; hm >= 0 everywhere (all-zero included) is clothing.
    whole = torch.nonzero(~mixed).squeeze(1)
    whole_labels = torch.where(face_sign[whole].min(1).values >= 0, CLOTH, BODY)
    cut_idx = torch.nonzero(mixed).squeeze(1)
    cut_edges, cut_weight, cut_verts, pieces, piece_labels, piece_parent = _cut_faces(
        surf_verts, faces[cut_idx], hm, sign)
    vert_hm = torch.cat([hm, torch.zeros_like(cut_weight, dtype=hm.dtype)])
    return SplitSurface(verts=torch.cat([surf_verts, cut_verts]),
                        faces=torch.cat([faces[whole], pieces]),
                        face_labels=torch.cat([whole_labels, piece_labels]),
                        face_parent=torch.cat([whole, cut_idx[piece_parent]]),
                        vert_hm=vert_hm, cut_edges=cut_edges, cut_weight=cut_weight)


def _cut_faces(surf_verts, faces, hm, sign):
    """Cut the (M, 3) mixed faces: new vertices on crossing edges, then the table's pieces.

    Returns:
        cut_edges (C, 2), cut_weight (C,), cut_verts (C, 3), pieces (P, 3) (cut vertex ids
        start at S), piece_labels (P,), piece_parent (P,) index into `faces`.
    """
    device, n_verts = surf_verts.device, surf_verts.shape[0]
    a, b = faces, faces[:, [1, 2, 0]]                                 # edge k: corner k -> k+1
    cross = sign[a] * sign[b] < 0                                     # (M, 3)
    lo, hi = torch.minimum(a[cross], b[cross]), torch.maximum(a[cross], b[cross])
    # Few faces are cut, so this unique runs over a boundary's worth of edges only.
    keys, cut_of_edge = torch.unique(lo * n_verts + hi, return_inverse=True)
    cut_edges = torch.stack([keys // n_verts, keys % n_verts], dim=1)
    h_lo, h_hi = hm[cut_edges[:, 0]], hm[cut_edges[:, 1]]
    cut_weight = h_lo / (h_lo - h_hi)
    v_lo, v_hi = surf_verts[cut_edges[:, 0]], surf_verts[cut_edges[:, 1]]
    cut_verts = v_lo + cut_weight.unsqueeze(1).to(v_lo.dtype) * (v_hi - v_lo)

    cut_ids = torch.full_like(faces, -1)
    cut_ids[cross] = n_verts + cut_of_edge          # same row-major order as a[cross]
    slot_vert = torch.cat([faces, cut_ids], dim=1)                    # (M, 6)
    code = ((sign[faces] + 1) * torch.tensor([1, 3, 9], device=device)).sum(1)
    table = torch.as_tensor(SPLIT_SLOTS, device=device)[code]         # (M, 3, 3)
    out = torch.gather(slot_vert, 1, table.reshape(-1, 9)).reshape(-1, 3, 3)
    present = (torch.arange(3, device=device).unsqueeze(0)
               < torch.as_tensor(SPLIT_COUNT, device=device)[code].unsqueeze(1))
    labels = torch.as_tensor(SPLIT_LABELS, device=device)[code]
    parent = torch.arange(faces.shape[0], device=device).unsqueeze(1).expand(-1, 3)
    return cut_edges, cut_weight, cut_verts, out[present], labels[present], parent[present]


def _check_split_inputs(surf_verts, faces, hm, snap) -> None:
    if not all(isinstance(x, torch.Tensor) for x in (surf_verts, faces, hm)):
        raise InputError("split_by_hmsdf expects torch tensors for surf_verts, faces and hm")
    if surf_verts.ndim != 2 or surf_verts.shape[1] != 3:
        raise InputError(f"split_by_hmsdf surf_verts must be (S, 3), got {tuple(surf_verts.shape)}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype != torch.int64:
        raise InputError(f"split_by_hmsdf faces must be (F, 3) int64, got "
                         f"{tuple(faces.shape)} {faces.dtype}")
    if hm.shape != (surf_verts.shape[0],):
        raise InputError(f"split_by_hmsdf hm must be ({surf_verts.shape[0]},), got "
                         f"{tuple(hm.shape)}")
    if not 0 <= snap < 0.5:
        raise InputError(f"split_by_hmsdf snap must be in [0, 0.5), got {snap}")
    if faces.numel() and (faces.min() < 0 or faces.max() >= surf_verts.shape[0]):
        raise InputError("split_by_hmsdf faces index outside surf_verts")
