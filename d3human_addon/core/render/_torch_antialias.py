"""Pure-torch analytic antialiasing in the spirit of nvdiffrast's `antialias`.

For every pair of horizontally or vertically adjacent pixels whose triangle ids differ, take the
triangle in front (smaller z/w; background is farthest) and find the silhouette edge that the
segment between the two pixel centres crosses. If it crosses at fraction t (0 at the front pixel's
centre, 1 at the other's), the front surface covers the other pixel's footprint by t - 1/2 when
t > 1/2, and the other surface covers the front pixel's footprint by 1/2 - t when t < 1/2; either
way one pixel moves toward the other's colour by (t - 1/2) (c_front - c_other). The blend is
continuous in t, and t is a differentiable function of the edge's vertex positions: that is what
gives image losses a gradient at silhouettes. As in nvdiffrast, an edge is only used by the pair
direction across which it is steep (|dy| >= |dx| for horizontal pairs), so no edge blends twice.

An edge is a silhouette edge in a view when it has one adjacent face (open boundary), more than
two (non-manifold), or its two faces fold over it in screen space (their opposite vertices lie on
the same side of it). The test uses positions only, so faces need not be consistently wound.

Unlike nvdiffrast, which only tests the front pixel's own triangle, the search walks across up to
five non-silhouette edges into neighbouring faces (`_WALK_STEPS`). Near a contour the faces that
own the silhouette edge are seen at grazing angles and are often thinner than a pixel, so the
visible triangle at the pixel centre is usually a neighbour of the one with the silhouette edge:
on a 27k-face body at 256 px, the walk blends 3.5x more silhouette pixels than the own-triangle
test (6 steps find 98.7% of what 16 do).
"""
from __future__ import annotations

from typing import NamedTuple

import torch

from ._ops import all3, argmin3, take, where_true

BOUNDARY = -1
NON_MANIFOLD = -2
_WALK_STEPS = 6


class EdgeTopology(NamedTuple):
    """Per face edge slot e (joining faces[f, e] and faces[f, (e + 1) % 3]), all (F, 3) int64.

    opposite: the other face's vertex not on the edge; BOUNDARY (-1) for an edge with one face,
        NON_MANIFOLD (-2) for an edge with more than two.
    face: the other face's index (-1 unless exactly two faces share the edge).
    slot: the edge's slot in that other face (-1 likewise).
    """

    opposite: torch.Tensor
    face: torch.Tensor
    slot: torch.Tensor


def edge_topology(faces: torch.Tensor) -> EdgeTopology:
    """Edge adjacency of a triangle mesh, vectorized (one sort of the 3F edges).

    Args:
        faces: (F, 3) int64 vertex indices.
    Returns:
        EdgeTopology on faces' device.
    """
    F = faces.shape[0]
    if F == 0:
        empty = faces.new_zeros((0, 3))
        return EdgeTopology(empty, empty, empty)
    a, b = faces, faces.roll(-1, 1)
    lo, hi = torch.minimum(a, b).reshape(-1), torch.maximum(a, b).reshape(-1)
    n = int(faces.max()) + 1
    key = lo * n + hi
    if n * n < 2**31:  # int32 keys sort about 3x faster
        key = key.to(torch.int32)
    sk, order = torch.sort(key)
    # Equal keys are adjacent after sorting: compare neighbours instead of computing run lengths.
    same = sk[1:] == sk[:-1]
    no = same.new_zeros(1)
    eq_prev, eq_next = torch.cat([no, same]), torch.cat([same, no])
    eq_prev2, eq_next2 = torch.cat([no, eq_prev[:-1]]), torch.cat([eq_next[1:], no])
    crowded = (eq_prev & eq_next) | (eq_next & eq_next2) | (eq_prev & eq_prev2)  # 3+ faces
    paired = (eq_prev | eq_next) & ~crowded
    pos = torch.arange(3 * F, device=faces.device)
    partner = take(order, torch.where(eq_next, pos + 1, pos - 1).clamp(0, 3 * F - 1))
    own_opposite = faces.roll(-2, 1).reshape(-1)
    opp = torch.where(paired, take(own_opposite, partner), torch.full_like(partner, BOUNDARY))
    opp = torch.where(crowded, torch.full_like(opp, NON_MANIFOLD), opp)
    nbr = torch.where(paired, partner, torch.full_like(partner, -1))
    unsort = torch.empty_like(order).index_copy_(0, order, pos)
    opp, nbr = take(opp, unsort), take(nbr, unsort)
    face = torch.where(nbr >= 0, nbr // 3, nbr)
    slot = torch.where(nbr >= 0, nbr % 3, nbr)
    return EdgeTopology(opp.view(F, 3), face.view(F, 3), slot.view(F, 3))


def _cross2(o, a, b):
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _silhouette_edges(screen, front, faces, topo: EdgeTopology):
    """(B, F, 3) bool: edge slot e of face f is a silhouette edge in view b (faces touching w <= 0
    never are, so they are never blended)."""
    B, F = screen.shape[0], faces.shape[0]
    s = screen.index_select(1, faces.reshape(-1)).view(B, F, 3, 2)
    p, q, r = s, s.roll(-1, 2), s.roll(-2, 2)              # edge (p, q) and the face's own third vertex
    d = screen.index_select(1, topo.opposite.clamp_min(0).reshape(-1)).view(B, F, 3, 2)
    sil = (topo.opposite[None] < 0) | (_cross2(p, q, r) * _cross2(p, q, d) >= 0)
    f = front.index_select(1, faces.reshape(-1)).view(B, F, 3)
    return sil & all3(f)[..., None]


def _crossings(s, start, spacing):
    """Where face edges cross the line through the pixel-centre segments.

    Coordinates are (along, across) the segment: (x, y) for horizontal pairs, (y, x) for vertical.

    Args:
        s: (M, 3, 2) positions (pixel units) of each face's vertices.
        start: (M, 2) front pixel centres; the segment runs one pixel along axis 0.
        spacing: (M,) +1 or -1, the direction toward the other pixel.
    Returns:
        t: (M, 3) crossing per edge slot, as a fraction of the segment (0 front, 1 other pixel).
        meets: (M, 3) bool, the line meets the edge between its end points.
        steep: (M, 3) bool, the edge runs more across the segment than along it.
    """
    p, q = s, s.roll(-1, 1)
    d_across = q[..., 1] - p[..., 1]
    d_along = q[..., 0] - p[..., 0]
    safe = torch.where(d_across == 0, torch.ones_like(d_across), d_across)
    u = (start[:, None, 1] - p[..., 1]) / safe              # position along the edge
    t = (p[..., 0] + u * d_along - start[:, None, 0]) * spacing[:, None]
    meets = (d_across != 0) & (u >= 0) & (u <= 1)
    return t, meets, d_across.abs() >= d_along.abs()


def _find_edges(table, vert_index, faces, topo, sil_flat, b, face, back_face, start, spacing):
    """Walk from each pair's front face to the silhouette edge its segment crosses (no autograd).

    Args:
        table: (2 B V, 2) vertex positions in pixel units, (x, y) rows then (y, x) rows.
        vert_index: (M,) offset of each pair's view (and orientation) into `table`.
        b: (M,) view of each pair.
        face, back_face: (M,) faces visible at the front and back pixel (-1 for background).
        start, spacing: (M, 2) front pixel centre (along, across) and (M,) direction, see _crossings.
    Returns:
        keep: (K,) int64 pairs for which an edge was found (steep for the pair's direction);
        face, slot: (K,) int64, the face and edge slot holding that edge.
    """
    M, F = face.shape[0], faces.shape[0]
    dev = face.device
    # Walk state, compacted to the still-walking pairs after every step:
    # ints = (pair, face, entry slot, table offset, silhouette offset, back face), floats =
    # (start along, start across, spacing, t where the segment entered the face).
    ints = torch.stack([torch.arange(M, device=dev), face, torch.full_like(face, -1), vert_index,
                        b * (3 * F), back_face], 1)
    flts = torch.cat([start, spacing[:, None], torch.zeros_like(spacing)[:, None]], 1)
    slots = torch.arange(3, device=dev)
    found = []
    for _ in range(_WALK_STEPS):
        if ints.shape[0] == 0:
            break
        pair, c, entry, vidx, sbase, back = ints.unbind(1)
        t, meets, steep = _crossings(take(table, take(faces, c) + vidx[:, None]), flts[:, :2], flts[:, 2])
        # Exit edge: the first crossing ahead of where the segment entered the face.
        ahead = meets & (slots != entry[:, None]) & (t >= flts[:, 3:4])
        t_min, slot = argmin3(torch.where(ahead, t, torch.full_like(t, float("inf"))))
        exits = t_min <= 1                      # else the segment ends inside this face
        edge = c * 3 + slot
        is_sil = exits & take(sil_flat, sbase + edge)
        found.append(torch.stack([pair, c, slot, (is_sil & steep.gather(1, slot[:, None])[:, 0]).long()], 1))
        # Entering the back pixel's own face ends the walk: the rest of the segment lies inside
        # that triangle, so it crosses no further edge.
        nbr = take(topo.face.reshape(-1), edge)
        go = where_true(exits & ~is_sil & (nbr >= 0) & (nbr != back))
        ints, flts = take(ints, go), take(flts, go)
        ints[:, 1] = take(nbr, go)
        ints[:, 2] = take(topo.slot.reshape(-1), take(edge, go))
        flts[:, 3] = take(t_min, go)
    if not found:
        empty = face.new_zeros(0)
        return empty, empty, empty
    found = torch.cat(found)
    found = take(found, where_true(found[:, 3] > 0))
    return found[:, 0], found[:, 1], found[:, 2]


def _pairs(ids, zw):
    """Neighbour pairs with different ids: front/back flat pixels, view, vertical flag (no autograd)."""
    B, H, W = ids.shape
    hb, hi, hj = (ids[:, :, :-1] != ids[:, :, 1:]).nonzero(as_tuple=True)
    vb, vi, vj = (ids[:, :-1, :] != ids[:, 1:, :]).nonzero(as_tuple=True)
    p0 = torch.cat([(hb * H + hi) * W + hj, (vb * H + vi) * W + vj])
    vert = torch.cat([torch.zeros_like(hb, dtype=torch.bool), torch.ones_like(vb, dtype=torch.bool)])
    p1 = p0 + torch.where(vert, W, 1)
    first_front = take(zw.reshape(-1), p0) < take(zw.reshape(-1), p1)
    pf, pb = torch.where(first_front, p0, p1), torch.where(first_front, p1, p0)
    return pf, pb, torch.cat([hb, vb]), vert, first_front


def _blend_terms(color, ids, zw, clip, faces, topo, sil, screen):
    """Target pixels and colour deltas of all silhouette blends."""
    B, H, W, C = color.shape
    V = clip.shape[1]
    with torch.no_grad():
        pf, pb, b, vert, first_front = _pairs(ids, zw)
        rem = pf - b * (H * W)
        col, row = rem % W, rem // W
        start = torch.stack([torch.where(vert, row, col), torch.where(vert, col, row)], -1).to(screen.dtype)
        spacing = torch.where(first_front, 1.0, -1.0).to(screen.dtype)
        flat = screen.reshape(-1, 2)
        table = torch.cat([flat, flat.flip(-1)])        # vertical pairs read (y, x)
        vert_index = b * V + vert.long() * (B * V)
        ids_flat, sil_flat = ids.reshape(-1), sil.reshape(-1)
        front_face, back_face = take(ids_flat, pf) - 1, take(ids_flat, pb) - 1
        # Most pairs lie inside one smooth surface: the two faces share a non-silhouette edge and
        # the segment just steps across it. Skip those before walking (this only misses a blend
        # when a third face's silhouette passes within the segment right at the shared vertex).
        nbrs = take(topo.face, front_face)                              # (M, 3)
        shared = nbrs == back_face[:, None]
        smooth = shared & ~take(sil_flat.view(-1, 3), b * faces.shape[0] + front_face)
        walk = where_true(~(smooth[:, 0] | smooth[:, 1] | smooth[:, 2]))
        pf, pb, b, vert, start, spacing, front_face, back_face = (
            take(x, walk) for x in (pf, pb, b, vert, start, spacing, front_face, back_face))
        keep, face, slot = _find_edges(table, take(vert_index, walk), faces, topo, sil_flat, b,
                                       front_face, back_face, start, spacing)
        pf, pb, b, vert, start, spacing = (take(x, keep) for x in (pf, pb, b, vert, start, spacing))
    if pf.numel() == 0:
        return pf, color.new_zeros((0, C))
    # Differentiable crossing of the chosen edge, in pixel units.
    scale = torch.tensor([W / 2.0, H / 2.0], dtype=clip.dtype, device=clip.device)
    fl = faces.reshape(-1)
    ends = torch.stack([take(fl, face * 3 + slot), take(fl, face * 3 + (slot + 1) % 3)], -1)
    verts = take(clip.reshape(B * V, 4), ends + (b * V)[:, None])   # (M, 2, 4)
    s = (verts[..., :2] / verts[..., 3:4] + 1.0) * scale - 0.5     # (M, 2, 2) x, y
    s = torch.where(vert[:, None, None], s.flip(-1), s)             # (along, across)
    u = (start[:, 1] - s[:, 0, 1]) / (s[:, 1, 1] - s[:, 0, 1])
    t = (s[:, 0, 0] + u * (s[:, 1, 0] - s[:, 0, 0]) - start[:, 0]) * spacing
    alpha = (t.clamp(0.0, 1.0) - 0.5).to(color.dtype)[:, None]
    cflat = color.reshape(-1, C)
    delta = alpha * (take(cflat, pf) - take(cflat, pb))
    return torch.where(alpha[:, 0] > 0, pb, pf), delta


def antialias(color: torch.Tensor, rast: torch.Tensor, clip: torch.Tensor, faces: torch.Tensor,
              topology: EdgeTopology | None = None) -> torch.Tensor:
    """Analytic silhouette antialiasing; see `rasterizer.antialias` for the contract.

    Args:
        color: (B, H, W, C) float.
        rast: (B, H, W, 4) from rasterize with the same clip and faces.
        clip: (B, V, 4) float clip coordinates (gradients flow here through edge crossings).
        faces: (F, 3) int64.
        topology: from `edge_topology(faces)`, computed when None.
    Returns:
        (B, H, W, C) color's dtype, differentiable in color and clip.
    """
    B, H, W, C = color.shape
    topo = topology if topology is not None else edge_topology(faces)
    with torch.no_grad():
        ids = rast[..., 3].detach().long()
        zw = torch.where(ids > 0, rast[..., 2].detach(), torch.full_like(rast[..., 2], float("inf")))
        w = clip[..., 3].detach()
        front = w > 0
        ndc = clip[..., :2].detach() / torch.where(front, w, torch.ones_like(w))[..., None]
        scale = torch.tensor([W / 2.0, H / 2.0], dtype=ndc.dtype, device=ndc.device)
        screen = (ndc + 1.0) * scale - 0.5                  # OpenCV pixel units
        sil = _silhouette_edges(screen, front, faces, topo)
    target, delta = _blend_terms(color, ids, zw, clip, faces, topo, sil, screen)
    return color.reshape(B * H * W, C).index_add(0, target, delta).view(B, H, W, C)
