"""A UV atlas for baking a mesh's texture: xatlas charts, small charts merged into their
neighbours, badly shaped charts cut for packing, then packed again by xatlas.

xatlas alone, on a reconstructed mesh, makes hundreds of one-to-three-face charts (marching
tetrahedra leave slivers that its parametrization rejects), drops every face under
FLT_EPSILON of area (in metres: under 0.12 mm^2, so those faces get no texels), and packs long
bent limb charts loosely. Here the mesh is scaled up first, charts of up to
`MERGE_MAX_FACES` faces are unfolded onto a neighbouring chart where that overlaps nothing,
and charts far from their bounding rectangle (a torso with both legs, a bent arm) or longer
than 0.4 of the atlas side are cut before the final packing (kept whole where that packs
tighter). Measured in bench/uv_layout.py.

Loaded by file path in the child processes of `core.render.texture.unwrap_in_subprocesses`,
so it imports nothing from the package (numpy, scipy, xatlas only).
"""

from __future__ import annotations

from collections import deque

import numpy as np

SCALE_DIAGONAL = 1e4      # the mesh's bounding-box diagonal handed to xatlas
MERGE_MAX_FACES = 60      # charts this small are unfolded onto a neighbour
SPLIT_GAIN = 0.7          # cut a chart when its pieces' rectangles take under 70% of its own
SPLIT_MAX_LENGTH = 0.4    # ... or when it is longer than 0.4 of the side of the atlas
_UV_UNITS = 16.0          # atlas texels -> units of the repacking input (above FLT_EPSILON)


def layout(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F*3, 2) float32 per-corner UVs in [0, 1], face order kept.

    Args:
        verts: (V, 3) float, any unit; faces: (F, 3) int.
    Faces of zero area in 3D get zero-area UVs inside a neighbour's island.
    """
    verts = np.asarray(verts, np.float64)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    extent = float(np.linalg.norm(np.ptp(verts, axis=0))) if len(verts) else 0.0
    scaled = (verts - verts.mean(axis=0)) * (SCALE_DIAGONAL / extent if extent > 0 else 1.0)
    if not len(faces):
        return np.zeros((0, 2), np.float32)
    idx, uv = _charts(scaled, faces)
    degenerate = ~(np.abs(_signed_areas(uv[idx])) > 0)   # xatlas left them out (or NaN)
    if degenerate.all():
        return np.zeros((3 * len(faces), 2), np.float32)
    idx, uv = _merge_small_charts(scaled, faces, idx, uv, degenerate)
    charts = _components(idx, len(uv), ~degenerate)
    pieces = _split_for_packing(idx, uv, degenerate)
    # Cutting does not always pack tighter (a garment of few broad charts): keep the better
    # (the whole charts packed the quick way: a thorough search is slow on a few big ones).
    tries = [_pack(idx, uv, pieces, degenerate, thorough=True)]
    if pieces.max() > charts.max():
        tries.append(_pack(idx, uv, charts, degenerate, thorough=False))
    loop, packed = max(tries, key=lambda got: np.abs(_signed_areas(got[0][got[1]])).sum())
    return _fill_unplaced(loop, faces, packed).reshape(-1, 2).astype(np.float32)


def _charts(verts: np.ndarray, faces: np.ndarray):
    """xatlas's charts: (F, 3) chart-vertex ids and (U, 2) float64 UVs in atlas texels."""
    import xatlas

    chart_options = xatlas.ChartOptions()
    chart_options.fix_winding = True
    atlas = xatlas.Atlas()
    atlas.add_mesh(verts.astype(np.float32), faces.astype(np.uint32))
    atlas.generate(chart_options, xatlas.PackOptions())
    vmapping, indices, uvs = atlas[0]
    if not np.array_equal(vmapping[indices], faces):
        raise RuntimeError("xatlas reordered the faces; per-corner UVs would be wrong")
    return indices.astype(np.int64), uvs.astype(np.float64) * (atlas.width, atlas.height)


def _signed_areas(tris: np.ndarray) -> np.ndarray:
    """(T, 3, 2) -> (T,) signed areas, counter-clockwise positive."""
    d1, d2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def _components(idx: np.ndarray, count: int, keep: np.ndarray | None = None) -> np.ndarray:
    """(F,) island label of each face (faces sharing a UV vertex); -1 where not `keep`."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    keep = np.ones(len(idx), bool) if keep is None else keep
    rows = np.repeat(np.nonzero(keep)[0], 3)
    incidence = coo_matrix((np.ones(len(rows)), (rows, idx[keep].ravel())),
                           shape=(len(idx), count)).tocsr()
    _, labels = connected_components(incidence @ incidence.T, directed=False)
    _, labels = np.unique(np.where(keep, labels, -1), return_inverse=True)
    return labels - (0 if keep.all() else 1)


def _edge_neighbours(faces: np.ndarray) -> list[list[int]]:
    """For each face, the faces it shares an edge with."""
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    keys = edges[:, 0] * (faces.max() + 1) + edges[:, 1]
    order = np.argsort(keys, kind="stable")
    same = keys[order][1:] == keys[order][:-1]
    neighbours: list[list[int]] = [[] for _ in range(len(faces))]
    for a, b in zip((order[:-1][same] // 3).tolist(), (order[1:][same] // 3).tolist()):
        neighbours[a].append(b)
        neighbours[b].append(a)
    return neighbours


def _merge_small_charts(verts, faces, idx, uv, degenerate):
    """Unfold every chart of at most `MERGE_MAX_FACES` faces onto the neighbouring chart it
    shares most edges with (or the next one) where the unfolded faces overlap nothing."""
    merger = _Merger(verts, faces, idx, uv, degenerate)
    members: dict[int, list[int]] = {}
    for f, c in enumerate(merger.chart.tolist()):
        if c >= 0:
            members.setdefault(c, []).append(f)
    for c in sorted(members, key=lambda c: len(members[c])):
        small = members[c]
        if not small or len(small) > MERGE_MAX_FACES:
            continue
        shared: dict[int, int] = {}
        for g in (g for f in small for g in merger.neighbours[f]):
            t = int(merger.chart[g])
            if t != c and t >= 0:
                shared[t] = shared.get(t, 0) + 1
        for target in sorted(shared, key=lambda t: -shared[t]):
            if merger.try_merge(small, target):
                members[target] += small
                members[c] = []
                break
    return merger.idx, merger.uv


class _Merger:
    """The charts while small ones are unfolded onto others: face -> chart, face -> UV ids,
    the UVs, and lookups (edge neighbours, vertex -> faces, each face's UV box)."""

    def __init__(self, verts, faces, idx, uv, degenerate):
        self.verts, self.faces, self.idx, self.uv = verts, faces, idx.copy(), uv
        self.chart = _components(idx, len(uv), ~degenerate)
        self.neighbours = _edge_neighbours(faces)
        order = np.argsort(faces.ravel(), kind="stable")
        self.vertex_faces = order // 3
        self.vertex_start = np.concatenate(
            [[0], np.cumsum(np.bincount(faces.ravel(), minlength=len(verts)))])
        tris = uv[idx]
        self.box = np.concatenate([tris.min(axis=1), tris.max(axis=1)], axis=1)
        labels = np.maximum(self.chart, 0)
        self.chart_box = np.tile([np.inf, np.inf, -np.inf, -np.inf], (labels.max() + 1, 1))
        np.minimum.at(self.chart_box[:, :2], labels, self.box[:, :2])
        np.maximum.at(self.chart_box[:, 2:], labels, self.box[:, 2:])

    def try_merge(self, small: list[int], target: int) -> bool:
        got = self._unfold(small, target)
        if got is None:
            return False
        placed, extra = got
        self.uv = np.concatenate([self.uv, extra])
        self.idx[small] = [placed[f] for f in small]
        self.chart[small] = target
        tris = self.uv[self.idx[small]]
        self.box[small] = np.concatenate([tris.min(axis=1), tris.max(axis=1)], axis=1)
        self.chart_box[target] = _joined_box(self.chart_box[target], self.box[small])
        return True

    def _corners_in(self, small: list[int], target: int) -> dict[int, int]:
        """mesh vertex -> its UV id in `target`, for the vertices of `small`."""
        out = {}
        for v in set(self.faces[small].ravel().tolist()):
            for g in self.vertex_faces[self.vertex_start[v]:self.vertex_start[v + 1]]:
                if self.chart[g] == target:
                    out[v] = int(self.idx[g][list(self.faces[g]).index(v)])
                    break
        return out

    def _unfold(self, small: list[int], target: int):
        """{face: (3,) UV ids} and (N, 2) new UVs placing `small` in chart `target`, each
        face laid flat across an edge it shares with a face already placed, or None where
        that folds a face over or overlaps the chart or itself."""
        chart, uv, base = self.chart, self.uv, len(self.uv)
        queue = deque((f, g) for f in small for g in self.neighbours[f] if chart[g] == target)
        if not queue:
            return None
        sign = np.sign(_signed_areas(uv[self.idx[queue[0][1]]][None])[0])
        corner_of = self._corners_in(small, target)
        extra: list[np.ndarray] = []
        inside, placed = set(small), {}
        while queue:
            f, g = queue.popleft()
            if f in placed:
                continue
            ids = _unfold_face(self.verts, self.faces[f].tolist(), self.faces[g].tolist(),
                               placed[g] if g in placed else self.idx[g].tolist(),
                               lambda i: uv[i] if i < base else extra[i - base], sign,
                               corner_of, extra, base)
            if ids is None:
                return None
            placed[f] = ids
            queue.extend((h, f) for h in self.neighbours[f] if h in inside and h not in placed)
        if len(placed) != len(small):
            return None
        extra_uv = np.array(extra).reshape(-1, 2)
        new = np.concatenate([uv, extra_uv])[np.array([placed[f] for f in small])]
        # Faces unfolded far out of the chart (a tube's long sides onto its cap) would
        # leave a spiky chart that packs loosely.
        own = self.chart_box[target]
        grown = _joined_box(own, np.concatenate([new.min(axis=1), new.max(axis=1)], axis=1))
        if _box_area(grown) > 1.1 * _box_area(own) + 4 * np.abs(_signed_areas(new)).sum():
            return None
        lo, hi = new.min(axis=(0, 1)), new.max(axis=(0, 1))
        near = np.nonzero((chart == target) & (self.box[:, 0] < hi[0]) & (self.box[:, 2] > lo[0])
                          & (self.box[:, 1] < hi[1]) & (self.box[:, 3] > lo[1]))[0]
        if _overlap(new, uv[self.idx[near]]) or _overlap_among(new):
            return None
        return placed, extra_uv


def _joined_box(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(4,) [min u, min v, max u, max v] around `box` (4,) and `boxes` (N, 4)."""
    return np.concatenate([np.minimum(box[:2], boxes[:, :2].min(axis=0)),
                           np.maximum(box[2:], boxes[:, 2:].max(axis=0))])


def _box_area(box: np.ndarray) -> float:
    return float((box[2] - box[0]) * (box[3] - box[1]))


def _unfold_face(verts, fv, gv, g_ids, at, sign, corner_of, extra, base):
    """UV ids of face `fv` laid flat across its edge with face `gv` (UV ids `g_ids`): its
    third corner reuses the chart's UV for that vertex if that keeps the face within 4x of
    its own area, else gets a new UV (appended to `extra`)."""
    common = [v for v in fv if v in gv]
    if len(common) != 2:
        return None
    ids = [g_ids[gv.index(v)] if v in common else None for v in fv]
    k = ids.index(None)
    a, b = (k + 1) % 3, (k + 2) % 3   # (a, b, k) keeps the face's winding
    pa, pb, pc = verts[fv[a]], verts[fv[b]], verts[fv[k]]
    edge = pb - pa
    length2 = float(edge @ edge)
    if length2 <= 0:
        return None
    along = float((pc - pa) @ edge) / length2
    across = float(np.linalg.norm(np.cross(pc - pa, edge))) / length2
    ua, ub = at(ids[a]), at(ids[b])
    e = ub - ua
    flat_area = 0.5 * across * float(e @ e)
    reuse = corner_of.get(fv[k])
    if reuse is not None:
        area = sign * _signed_areas(np.array([[ua, ub, at(reuse)]]))[0]
        if 0.25 * flat_area < area < 4 * flat_area:
            ids[k] = reuse
            return ids
    extra.append(ua + along * e + sign * across * np.array([-e[1], e[0]]))
    ids[k] = corner_of[fv[k]] = base + len(extra) - 1
    return ids if flat_area > 0 else None


def _overlap(new: np.ndarray, old: np.ndarray, eps: float = 1e-5) -> bool:
    """Whether any triangle of `new` (N, 3, 2) overlaps one of `old` (M, 3, 2) in more than
    an edge or a corner (separating axes)."""
    if not len(new) or not len(old):
        return False
    lo = np.maximum(new.min(1)[:, None], old.min(1)[None])
    hi = np.minimum(new.max(1)[:, None], old.max(1)[None])
    i, j = np.nonzero((hi - lo > eps).all(-1))
    if not len(i):
        return False
    first, second = new[i], old[j]
    apart = np.zeros(len(i), bool)
    for tri in (first, second):
        for k in range(3):
            e = tri[:, (k + 1) % 3] - tri[:, k]
            axis = np.stack([-e[:, 1], e[:, 0]], 1)
            axis /= np.linalg.norm(axis, axis=1, keepdims=True).clip(1e-12)
            p = np.einsum("tkd,td->tk", first, axis)
            q = np.einsum("tkd,td->tk", second, axis)
            apart |= (p.max(1) <= q.min(1) + eps) | (q.max(1) <= p.min(1) + eps)
    return bool((~apart).any())


def _overlap_among(tris: np.ndarray) -> bool:
    return any(_overlap(tris[k:k + 1], tris[k + 1:]) for k in range(len(tris) - 1))


_ANGLES = np.radians(np.arange(0.0, 90.0, 3.0))


def _rectangle(points: np.ndarray) -> tuple[float, float, float]:
    """Smallest-area bounding rectangle of (P, 2) points over rotations in 3-degree steps:
    its area and the unit direction (cos, sin) of one side."""
    c, s = np.cos(_ANGLES), np.sin(_ANGLES)
    x = points[:, :1] * c - points[:, 1:] * s
    y = points[:, :1] * s + points[:, 1:] * c
    area = np.ptp(x, axis=0) * np.ptp(y, axis=0)
    k = int(np.argmin(area))
    return float(area[k]), float(c[k]), float(s[k])


def _split_for_packing(idx, uv, degenerate) -> np.ndarray:
    """(F,) piece of each face (-1 for `degenerate`): charts cut in two, again and again,
    where that shrinks their bounding rectangles to under `SPLIT_GAIN` or while they are
    longer than `SPLIT_MAX_LENGTH` of the atlas side. Pieces under 0.5% of the area are
    left whole (they fill the gaps)."""
    chart = _components(idx, len(uv), ~degenerate)
    areas = np.abs(_signed_areas(uv[idx]))
    total = float(areas[~degenerate].sum())
    max_length = SPLIT_MAX_LENGTH * np.sqrt(total / 0.75)
    todo = [np.nonzero(chart == c)[0] for c in range(chart.max() + 1)]
    done = []
    while todo:
        part = todo.pop()
        tris = uv[idx[part]]
        small = areas[part].sum() < 0.005 * total and \
            np.ptp(tris.reshape(-1, 2), axis=0).max() < 0.7 * max_length
        halves = None if small or len(part) < 8 else _best_cut(tris, max_length)
        pieces = [] if halves is None else _connected_parts(idx, part[halves]) + \
            _connected_parts(idx, part[~halves])
        # Faces longer than the cut is wide (a cylinder of long thin triangles) would
        # shred the chart: keep it whole.
        if len(pieces) in (2, 3) and min(map(len, pieces)) >= 0.1 * len(part):
            todo += pieces
        else:
            done.append(part)
    pieces = np.full(len(idx), -1)
    for k, part in enumerate(done):
        pieces[part] = k
    return pieces


def _connected_parts(idx: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """`faces` (indices into idx) grouped by shared UV vertices."""
    labels = _components(np.unique(idx[faces], return_inverse=True)[1].reshape(-1, 3),
                         3 * len(faces))
    return [faces[labels == k] for k in range(labels.max() + 1)]


def _best_cut(tris: np.ndarray, max_length: float) -> np.ndarray | None:
    """(T,) bool side of a cut: across the middle of a piece longer than `max_length`, else
    the cut across the rectangle's axes that leaves the two smallest rectangles (of the
    face centres, to be quick) if that gains enough; None where no cut is worth it."""
    centre = tris.mean(axis=1)
    area, c, s = _rectangle(centre)
    axes = [centre @ (c, -s), centre @ (s, c)]
    points = tris.reshape(-1, 2)
    lengths = [np.ptp(points @ (c, -s)), np.ptp(points @ (s, c))]
    if max(lengths) > max_length:
        along = axes[int(np.argmax(lengths))]
        return along <= np.median(along)
    best = None
    for along in axes:
        for q in np.linspace(0.15, 0.85, 11):
            side = along <= np.quantile(along, q)
            if side.all() or not side.any():
                continue
            cost = _rectangle(centre[side])[0] + _rectangle(centre[~side])[0]
            if best is None or cost < best[0]:
                best = (cost, side)
    if best is None:
        return None
    # Checked on the corners: the centres of long thin faces can line up in rows.
    side = best[1]
    cost = _rectangle(tris[side].reshape(-1, 2))[0] + _rectangle(tris[~side].reshape(-1, 2))[0]
    return side if cost < SPLIT_GAIN * _rectangle(points)[0] else None


def _pack(idx, uv, pieces, degenerate, thorough: bool):
    """xatlas packs the pieces (laid apart on a grid so that none touches another, since it
    joins charts by UV position), trying every position on a 4-texel grid when `thorough`
    (tighter than its random tries, and still fast on many small pieces); (F, 3, 2) UVs in
    [0, 1] and (F,) whether packed."""
    import xatlas

    keep = np.nonzero(~degenerate)[0]
    key = pieces[keep, None] * len(uv) + idx[keep]
    ids, inverse = np.unique(key.ravel(), return_inverse=True)
    piece, coords = ids // len(uv), uv[ids % len(uv)] * _UV_UNITS
    low = np.full((piece.max() + 1, 2), np.inf)
    np.minimum.at(low, piece, coords)
    coords -= low[piece]
    cell = coords.max() + 64 * _UV_UNITS
    columns = int(np.ceil(np.sqrt(piece.max() + 1)))
    coords += np.stack([piece % columns, piece // columns], axis=1) * cell
    pack_options = xatlas.PackOptions()
    pack_options.bruteForce = pack_options.blockAlign = thorough
    atlas = xatlas.Atlas()
    atlas.add_uv_mesh(coords.astype(np.float32), inverse.reshape(-1, 3).astype(np.uint32))
    atlas.generate(xatlas.ChartOptions(), pack_options)
    vmapping, indices, packed_uv = atlas[0]
    if not np.array_equal(vmapping[indices], inverse.reshape(-1, 3)):
        raise RuntimeError("xatlas reordered the faces while packing")
    loop = np.zeros((len(idx), 3, 2))
    loop[keep] = packed_uv[indices]
    packed = np.zeros(len(idx), bool)
    # xatlas passes faces it ignores (too small) through unchanged: outside [0, 1].
    packed[keep] = ((loop[keep] >= 0) & (loop[keep] <= 1)).all(axis=(1, 2))
    return loop, packed


def _fill_unplaced(loop, faces, packed):
    """Corners of faces not packed (zero area) take the UV of the same vertex in a packed
    face, or of the first packed corner: a zero-area triangle inside an island."""
    if packed.all() or not packed.any():
        return loop
    lookup = np.zeros((faces.max() + 1, 2))
    have = np.zeros(faces.max() + 1, bool)
    lookup[faces[packed].ravel()] = loop[packed].reshape(-1, 2)
    have[faces[packed].ravel()] = True
    fill = np.where(have[faces[~packed]][..., None], lookup[faces[~packed]],
                    loop[packed][0, 0])
    loop[~packed] = fill
    return loop
