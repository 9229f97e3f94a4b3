"""Where a garment is held on the body: the pin weights of its cloth simulation.

A garment hangs from a few places and swings everywhere else: a skirt from its waistband,
trousers from the waistband (and tight cuffs), a top from its neckline and shoulders. A
vertex is pinned when it hugs the body (its distance to the body surface is within `hug`)
*and* lies on a support of its piece (connected component):
- within `width` metres along the garment (its edge graph) of the piece's top boundary
  loop (highest mean height), or of any other boundary loop that hugs the body all around
  (a tight cuff or hem); loops shorter than `MIN_LOOP_LENGTH` are holes and hold nothing;
- or on the shoulders: a hugging vertex facing up or down (|normal . up| above
  `SHOULDER_COS`) within `width` metres, vertically, of the piece's highest hugging point.
Pinned vertices weigh 1; the weight fades smoothly to 0 over one more `width` along the
garment, so the free cloth does not hinge on one row of edges. A piece that hugs the body
nowhere near a support hangs from its top loop (or, closed, from its highest band) rather
than falling off the body.

Numpy + scipy, no torch: the Blender side calls it on rest (canonical) positions.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from ..errors import InputError
from .mesh_graph import unique_edges
from .normals import vertex_normals
from .proximity import MeshProximity

# A boundary loop with this share of its vertices hugging the body holds the piece.
TIGHT_LOOP_SHARE = 0.9
# Shorter boundary loops are holes, not openings (a wrist is about 15 cm round).
MIN_LOOP_LENGTH = 0.1
# Shoulder vertices face within ~45 degrees of the vertical (either winding).
SHOULDER_COS = 0.7


def _check(name: str, verts, faces) -> tuple[np.ndarray, np.ndarray]:
    verts = np.asarray(verts, np.float64)
    faces = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise InputError(f"{name} vertices must have shape (V, 3), got {verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise InputError(f"{name} faces must have shape (F, 3) with F >= 1, got {faces.shape}")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise InputError(f"{name} faces index vertices outside [0, {len(verts)})")
    return verts, faces.astype(np.int64)


def boundary_loops(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which boundary loop each vertex lies on, and how long each loop is.

    Boundary edges (used by one face) are joined where they share a vertex; loops touching
    at a vertex count as one.
    Args:
        verts: (V, 3) float, metres.  faces: (F, 3) int.
    Returns:
        labels: (V,) int64 loop id in [0, L), -1 off the boundary; lengths: (L,) float64,
        metres.
    """
    edges, count = unique_edges(faces)
    rim = edges[count == 1]
    labels = np.full(len(verts), -1, np.int64)
    if len(rim) == 0:
        return labels, np.zeros(0)
    ids, inverse = np.unique(rim, return_inverse=True)
    inverse = inverse.reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(rim)), (inverse[:, 0], inverse[:, 1])),
                          shape=(len(ids), len(ids)))
    loops, labels[ids] = connected_components(graph, directed=False)
    length = np.linalg.norm(verts[rim[:, 0]] - verts[rim[:, 1]], axis=1)
    return labels, np.bincount(labels[rim[:, 0]], weights=length, minlength=loops)


def _edge_graph(verts: np.ndarray, edges: np.ndarray) -> sp.csr_matrix:
    length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
    # Coincident vertices would make a zero entry, which csgraph reads as "no edge".
    length = np.maximum(length, 1e-12)
    n = len(verts)
    return sp.coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()


def _distance_from(graph: sp.csr_matrix, sources: np.ndarray, limit: float) -> np.ndarray:
    """(V,) float64 distance along the edges from the nearest source; inf beyond `limit`."""
    if len(sources) == 0:
        return np.full(graph.shape[0], np.inf)
    return dijkstra(graph, directed=False, indices=np.unique(sources), min_only=True,
                    limit=limit)


def _support_loops(loops: np.ndarray, lengths: np.ndarray, piece: np.ndarray,
                   height: np.ndarray, hugs: np.ndarray, pieces: int) -> np.ndarray:
    """Vertices of the loops a piece hangs from: its top loop and every tight loop. Loops
    shorter than MIN_LOOP_LENGTH (holes left by the reconstruction) hold nothing, unless a
    piece has no other."""
    on_loop = np.flatnonzero(loops >= 0)
    if len(on_loop) == 0:
        return on_loop
    label = loops[on_loop]
    size = np.bincount(label, minlength=len(lengths))
    mean_height = np.bincount(label, weights=height[on_loop], minlength=len(lengths)) / size
    hug_share = np.bincount(label, weights=hugs[on_loop], minlength=len(lengths)) / size
    loop_piece = np.zeros(len(lengths), np.int64)
    loop_piece[label] = piece[on_loop]
    long = lengths >= MIN_LOOP_LENGTH
    has_long = np.zeros(pieces, bool)
    has_long[loop_piece[long]] = True
    eligible = long | ~has_long[loop_piece]
    top = np.full(pieces, -np.inf)
    np.maximum.at(top, loop_piece[eligible], mean_height[eligible])
    keep = eligible & (mean_height >= top[loop_piece])
    keep |= long & (hug_share >= TIGHT_LOOP_SHARE)
    return on_loop[keep[label]]


def _band_below_top(height: np.ndarray, piece: np.ndarray, mask: np.ndarray, pieces: int,
                    width: float) -> np.ndarray:
    """(V,) bool: vertices of `mask` within `width` below the highest `mask` vertex of
    their piece."""
    top = np.full(pieces, -np.inf)
    np.maximum.at(top, piece[mask], height[mask])
    return mask & (height >= top[piece] - width)


def pin_weights(garment_verts, garment_faces, body_verts, body_faces, hug: float,
                width: float, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Pin weight of every garment vertex, from where the garment is held (module doc).

    Args:
        garment_verts: (G, 3) float, metres, rest pose, same space as the body.
        garment_faces: (Fg, 3) int; one object may hold several pieces.
        body_verts: (B, 3) float, metres.  body_faces: (Fb, 3) int.
        hug: a garment vertex within this distance of the body surface hugs it, metres.
        width: the pinned band's reach from a support, and the falloff after it, metres.
        up: (3,) the vertical direction.
    Returns:
        (G,) float64 in [0, 1]: 1 pinned, 0 free.
    """
    verts, faces = _check("garment", garment_verts, garment_faces)
    body_v, body_f = _check("body", body_verts, body_faces)
    if not hug >= 0 or not width > 0:
        raise InputError(f"pin band: hug distance must be >= 0 and width > 0, got "
                         f"hug={hug}, width={width}")
    up = np.asarray(up, np.float64)
    up = up / np.linalg.norm(up)
    hugs = MeshProximity(body_v, body_f).query(verts).distance <= hug
    height = verts @ up
    edges, _ = unique_edges(faces)
    graph = _edge_graph(verts, edges)
    pieces, piece = connected_components(graph, directed=False)

    loops, lengths = boundary_loops(verts, faces)
    supports = _support_loops(loops, lengths, piece, height, hugs, pieces)
    near_loop = _distance_from(graph, supports, width) <= width
    facing = np.abs(vertex_normals(verts, faces) @ up) >= SHOULDER_COS
    pinned = hugs & near_loop
    pinned |= _band_below_top(height, piece, hugs, pieces, width) & facing

    # A piece held nowhere hangs from its top loop's band, or from its highest band.
    unheld = ~np.isin(piece, piece[pinned])
    has_loop = np.isin(piece, piece[loops >= 0])
    pinned |= unheld & has_loop & near_loop
    pinned |= _band_below_top(height, piece, unheld & ~has_loop, pieces, width)

    t = np.clip(1.0 - _distance_from(graph, np.flatnonzero(pinned), width) / width, 0.0, 1.0)
    weights = t * t * (3.0 - 2.0 * t)
    weights[pinned] = 1.0
    return weights
