"""Small numpy mesh operations the garment builder needs (cut, smooth, components).

Meshes are (verts (V, 3) float64 metres, faces (F, 3) int64), counter-clockwise seen from
outside.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..geometry.mesh_graph import unique_edges, vertex_adjacency


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """Edges used by exactly one face: (B, 2) int64, sorted vertex pairs."""
    edges, counts = unique_edges(faces)
    return edges[counts == 1]


def smoothing_operator(faces: np.ndarray, count: int) -> sp.csr_matrix:
    """Row-normalized uniform Laplacian averaging operator A: (A @ x)_i = mean of neighbours.

    A boundary vertex averages only its two boundary neighbours, so smoothing relaxes a hem
    along itself instead of pulling the whole hem in towards the interior.
    """
    adj = vertex_adjacency(faces, count).tolil()
    rim = boundary_edges(faces)
    if len(rim):
        on_rim = np.unique(rim)
        rim_adj = sp.coo_matrix((np.ones(2 * len(rim)), (np.r_[rim[:, 0], rim[:, 1]],
                                                          np.r_[rim[:, 1], rim[:, 0]])),
                                shape=(count, count)).tolil()
        adj[on_rim] = rim_adj[on_rim]
    adj = adj.tocsr()
    degree = np.asarray(adj.sum(axis=1)).ravel()
    return sp.diags(1.0 / np.maximum(degree, 1.0)) @ adj


def smooth(values: np.ndarray, operator: sp.csr_matrix, iterations: int,
           strength: float = 0.5, fixed: np.ndarray | None = None) -> np.ndarray:
    """Repeated Laplacian smoothing x <- (1 - s) x + s A x of per-vertex values (V, ...)."""
    out = np.array(values, np.float64, copy=True)
    for _ in range(iterations):
        updated = (1.0 - strength) * out + strength * (operator @ out)
        if fixed is not None:
            updated[fixed] = out[fixed]
        out = updated
    return out


def cut_by_field(verts: np.ndarray, faces: np.ndarray, field: np.ndarray,
                 attributes: dict[str, np.ndarray] | None = None):
    """Keep the part of the surface where `field` >= 0, cutting triangles along field = 0.

    The cut follows the zero level of the piecewise-linear field, so hems are smooth loops
    rather than the jagged edge of a face selection.
    Args:
        verts: (V, 3).  faces: (F, 3).  field: (V,) float, metres (any monotone scale works).
        attributes: per-vertex arrays (V, ...) interpolated onto the new vertices.
    Returns:
        verts (V', 3), faces (F', 3) int64, attributes dict (V', ...), with unused vertices
        removed.
    """
    attributes = attributes or {}
    field = np.asarray(field, np.float64).copy()
    # Vertices on the level set would make zero-area slivers; nudge them inside.
    field[np.abs(field) < 1e-6] = 1e-6
    inside = field >= 0
    count = inside[faces].sum(axis=1)
    keep = faces[count == 3]
    mixed = faces[(count == 1) | (count == 2)]
    mixed_count = inside[mixed].sum(axis=1)

    # Rotate each mixed face (keeping its winding) so its odd vertex comes first.
    odd_is_inside = mixed_count == 1
    odd_corner = np.where(odd_is_inside[:, None], inside[mixed], ~inside[mixed]).argmax(axis=1)
    order = (odd_corner[:, None] + np.arange(3)) % 3
    rotated = np.take_along_axis(mixed, order, axis=1)
    a, b, c = rotated.T

    edges = np.concatenate([np.stack([a, b], 1), np.stack([a, c], 1)])
    keys = np.sort(edges, axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    fa, fb = field[unique[:, 0]], field[unique[:, 1]]
    t = fa / (fa - fb)
    new_ids = len(verts) + np.arange(len(unique))
    ab, ac = new_ids[inverse[:len(a)]], new_ids[inverse[len(a):]]

    def lerp(values):
        values = np.asarray(values)
        shape = (-1,) + (1,) * (values.ndim - 1)
        return (values[unique[:, 0]] * (1.0 - t).reshape(shape)
                + values[unique[:, 1]] * t.reshape(shape))

    all_verts = np.concatenate([verts, lerp(verts)])
    all_attrs = {k: np.concatenate([np.asarray(v, np.float64), lerp(v)])
                 for k, v in attributes.items()}
    one_in = odd_is_inside
    tris = [keep,
            np.stack([a, ab, ac], 1)[one_in],          # the inside corner's triangle
            np.stack([ab, b, c], 1)[~one_in],          # the inside quad (b, c, ac, ab) ...
            np.stack([ab, c, ac], 1)[~one_in]]         # ... as two triangles
    new_faces = np.concatenate(tris).astype(np.int64)
    return compact(all_verts, new_faces, all_attrs)


def compact(verts: np.ndarray, faces: np.ndarray, attributes: dict | None = None):
    """Drop degenerate faces and unused vertices; returns verts, faces, attributes."""
    attributes = attributes or {}
    tri = verts[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    faces = faces[area2 > 1e-12]
    used = np.unique(faces)
    remap = np.full(len(verts), -1, np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces], {k: np.asarray(v)[used] for k, v in attributes.items()}


def face_components(faces: np.ndarray, count: int) -> np.ndarray:
    """Connected-component label per face (connectivity through shared vertices): (F,)."""
    _, labels = connected_components(vertex_adjacency(faces, count), directed=False)
    return labels[faces[:, 0]]


def keep_largest_components(verts, faces, attributes=None, keep: int = 1,
                            min_fraction: float = 0.0):
    """Keep the `keep` components with the most faces (and at least min_fraction of all)."""
    labels = face_components(faces, len(verts))
    sizes = np.bincount(labels)
    ranked = np.argsort(sizes)[::-1][:keep]
    ranked = ranked[sizes[ranked] >= min_fraction * len(faces)]
    return compact(verts, faces[np.isin(labels, ranked)], attributes)


def boundary_loops(faces: np.ndarray) -> int:
    """Number of boundary loops (edges used by one face, joined at shared vertices)."""
    boundary = boundary_edges(faces)
    if len(boundary) == 0:
        return 0
    ids, inverse = np.unique(boundary, return_inverse=True)
    inverse = inverse.reshape(-1, 2)
    graph = sp.coo_matrix((np.ones(len(boundary)), (inverse[:, 0], inverse[:, 1])),
                          shape=(len(ids), len(ids)))
    n, _ = connected_components(graph, directed=False)
    return int(n)

