"""The edge graph of a triangle mesh: its undirected edges, vertex adjacency, uniform
Laplacian, and harmonic interpolation over it.

Numpy + scipy, no torch: the Blender side (cloth pins) and the garment generator use it
without loading torch.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def unique_edges(faces) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges of a triangle mesh and how many faces use each.

    Args:
        faces: (F, 3) int.
    Returns:
        edges: (E, 2) int64, each row sorted (a <= b), rows in increasing order;
        face_count: (E,) int64.
    """
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    pairs = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n = np.int64(faces.max() + 1) if faces.size else np.int64(1)
    keys, counts = np.unique(pairs.min(axis=1) * n + pairs.max(axis=1), return_counts=True)
    return np.stack([keys // n, keys % n], axis=1), counts


def edge_adjacency(edges, count: int) -> sp.csr_matrix:
    """(count, count) symmetric 0/1 adjacency of the undirected `edges` (E, 2) int between
    `count` vertices; repeated edges count once, loops (a, a) not at all."""
    edges = np.sort(np.asarray(edges, np.int64).reshape(-1, 2), axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]
    keys = np.unique(edges[:, 0] * np.int64(count) + edges[:, 1])
    i, j = keys // count, keys % count
    return sp.coo_matrix((np.ones(2 * len(keys)), (np.r_[i, j], np.r_[j, i])),
                         shape=(count, count)).tocsr()


def vertex_adjacency(faces, count: int) -> sp.csr_matrix:
    """(count, count) symmetric 0/1 adjacency of the mesh's vertices (`edge_adjacency` of
    its `unique_edges`)."""
    return edge_adjacency(unique_edges(faces)[0], count)


def edge_laplacian(edges, count: int) -> sp.csr_matrix:
    """(count, count) uniform graph Laplacian of the undirected `edges` (E, 2): each
    vertex's number of neighbours on the diagonal, -1 per neighbour (`edge_adjacency`)."""
    adjacency = edge_adjacency(edges, count)
    return (sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency).tocsr()


def uniform_laplacian(faces, count: int) -> sp.csr_matrix:
    """(count, count) uniform Laplacian of the mesh's edge graph (`edge_laplacian` of its
    `unique_edges`); faces (F, 3) int over `count` vertices."""
    return edge_laplacian(unique_edges(faces)[0], count)


def harmonic_fill(values: np.ndarray, known: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-vertex values with the unknown ones solved for as a harmonic function on the
    mesh's edge graph (each the mean of its neighbours) that keeps the known ones.

    Args:
        values: (V, C) float, read only where `known` (V,) bool is true.
        faces: (F, 3) int triangles over the V vertices.
    Returns:
        (V, C) float64. A connected part with no known vertex gets the mean known value
        (all zeros when nothing is known).
    """
    from scipy.sparse.linalg import spsolve

    known = np.asarray(known, bool)
    values = np.asarray(values, np.float64).reshape(len(known), -1)
    out = values.copy()
    if known.all() or not known.any():
        return out if known.all() else np.zeros_like(out)
    unknown = ~known
    laplacian = uniform_laplacian(faces, len(known))
    # A small pull to the mean keeps parts with no known vertex solvable (they get the
    # mean) and moves the others by a negligible amount.
    eps, mean = 1e-8, values[known].mean(axis=0)
    system = laplacian[unknown][:, unknown] + eps * sp.identity(int(unknown.sum()))
    rhs = eps * mean - laplacian[unknown][:, known] @ values[known]
    solved = spsolve(system.tocsc(), rhs)
    out[unknown] = np.asarray(solved).reshape(-1, values.shape[1])
    return out
