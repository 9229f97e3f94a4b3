"""Triangle-mesh utilities: topology checks, compaction, welding, areas, volume.

Topology functions take numpy arrays or torch tensors and compute in numpy (they are not
differentiable). `remove_unused_vertices`, `face_areas` and `signed_volume` keep the input's
type, and with torch they keep the autograd graph.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
import torch

from ..errors import InputError
from .mesh_graph import unique_edges


def concat_meshes(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """One mesh from several (verts, faces) pieces."""
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return (np.concatenate([v for v, _ in parts]),
            np.concatenate([f + o for (_, f), o in zip(parts, offsets)]))


def faces_to_numpy(faces) -> np.ndarray:
    """(F, 3) int64 numpy copy (or view) of a face array or tensor; InputError if misshapen."""
    if isinstance(faces, torch.Tensor):
        faces = faces.detach().cpu().numpy()
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"faces must have shape (F, 3), got {faces.shape}")
    return faces.astype(np.int64, copy=False)


def face_edges(faces) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges of every face, in face order.

    Args:
        faces: (F, 3) integer array or tensor.
    Returns:
        start, end: (F, 3) int64 each; edge k of face f runs faces[f, k] -> faces[f, (k+1) % 3].
    """
    faces = faces_to_numpy(faces)
    return faces, faces[:, [1, 2, 0]]


def edge_key(a, b, vertex_count: int) -> np.ndarray:
    """int64 key of the undirected edges a - b (arrays of vertex indices below
    `vertex_count`): min * vertex_count + max, the same for a -> b and b -> a."""
    return np.minimum(a, b) * np.int64(vertex_count) + np.maximum(a, b)


def _edge_keys(faces: np.ndarray) -> np.ndarray:
    """(F, 3) int64 key of each undirected face edge (`edge_key`)."""
    return edge_key(*face_edges(faces), faces.max() + 1 if faces.size else 1)


def edge_face_counts(faces) -> np.ndarray:
    """(E,) int64 number of faces using each distinct undirected edge (in the order of
    `mesh_graph.unique_edges`)."""
    return unique_edges(faces_to_numpy(faces))[1]


def face_adjacency(faces) -> np.ndarray:
    """Pairs of faces that share an edge.

    Args:
        faces: (F, 3) integer array or tensor.
    Returns:
        (P, 2) int64 face index pairs; around an edge used by n faces, the faces are chained
        (n - 1 pairs), which is enough for connectivity.
    """
    faces = faces_to_numpy(faces)
    keys = _edge_keys(faces).reshape(-1)
    order = np.argsort(keys, kind="stable")
    same = keys[order[1:]] == keys[order[:-1]]
    face_of = order // 3
    return np.stack([face_of[:-1][same], face_of[1:][same]], axis=1)


def is_watertight(faces) -> bool:
    """True when the mesh is non-empty and every undirected edge is used by exactly 2 faces."""
    counts = edge_face_counts(faces)
    return bool(counts.size) and bool((counts == 2).all())


def is_consistently_oriented(faces) -> bool:
    """True when no directed edge occurs twice (neighbouring faces wound the same way)."""
    a, b = face_edges(faces)
    n = np.int64(max(int(a.max(initial=0)), int(b.max(initial=0))) + 1)
    keys = (a * n + b).reshape(-1)
    return np.unique(keys).size == keys.size


def is_manifold(faces, allow_boundary: bool = False) -> bool:
    """Edge- and vertex-manifold test.

    Edge-manifold: every edge is used by exactly 2 faces (1 or 2 with `allow_boundary`).
    Vertex-manifold: the faces around each vertex form a single fan, connected through the
    edges at that vertex (no two cones touching at a tip).

    Args:
        faces: (F, 3) integer array or tensor.
        allow_boundary: accept open meshes (edges with one face).
    Returns:
        bool (False for an empty mesh).
    """
    faces = faces_to_numpy(faces)
    counts = edge_face_counts(faces)
    if counts.size == 0 or counts.max() > 2 or (not allow_boundary and counts.min() < 2):
        return False
    if np.any(faces[:, 0] == faces[:, 1]) or np.any(faces[:, 1] == faces[:, 2]) \
            or np.any(faces[:, 2] == faces[:, 0]):
        return False
    return bool((_vertex_fan_counts(faces) == 1).all())


def _vertex_fan_counts(faces: np.ndarray) -> np.ndarray:
    """(V_used,) number of face fans around each referenced vertex.

    Nodes are face corners (f, k); two corners of one vertex are joined when their faces
    share an edge that ends at that vertex.
    """
    keys = _edge_keys(faces).reshape(-1)
    a, b = face_edges(faces)
    k = np.arange(faces.size) % 3
    f = np.arange(faces.size) // 3
    corner_a = f * 3 + k
    corner_b = f * 3 + (k + 1) % 3
    swap = (a > b).reshape(-1)
    corner_lo = np.where(swap, corner_b, corner_a)
    corner_hi = np.where(swap, corner_a, corner_b)
    order = np.argsort(keys, kind="stable")
    same = keys[order[1:]] == keys[order[:-1]]
    i, j = order[:-1][same], order[1:][same]
    rows = np.concatenate([corner_lo[i], corner_hi[i]])
    cols = np.concatenate([corner_lo[j], corner_hi[j]])
    n = faces.size
    graph = scipy.sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, comp = scipy.sparse.csgraph.connected_components(graph, directed=False)
    vert = faces.reshape(-1)
    pairs = np.unique(vert * np.int64(n) + comp)
    return np.unique(pairs // n, return_counts=True)[1]


def remove_unused_vertices(verts, faces):
    """Drop vertices no face uses and renumber the faces.

    Args:
        verts: (V, 3) float array or tensor.
        faces: (F, 3) integer array or tensor of the same kind (and device).
    Returns:
        verts: (V', 3) the used vertices in their original order (torch keeps the graph).
        faces: (F, 3) int64 renumbered.
        vert_idx: (V',) int64 index of each kept vertex in the input.
    """
    if isinstance(verts, torch.Tensor):
        used = torch.zeros(verts.shape[0], dtype=torch.bool, device=verts.device)
        used[faces.reshape(-1)] = True
        remap = torch.cumsum(used.long(), 0) - 1
        return verts[used], remap[faces.long()], torch.nonzero(used).squeeze(1)
    faces = faces_to_numpy(faces)
    used = np.zeros(len(verts), dtype=bool)
    used[faces.reshape(-1)] = True
    remap = np.cumsum(used, dtype=np.int64) - 1
    return np.asarray(verts)[used], remap[faces], np.nonzero(used)[0]


def _corners(verts, faces):
    if isinstance(verts, torch.Tensor):
        faces = torch.as_tensor(faces, device=verts.device).long()
        p = verts[faces]
        return p[:, 0], p[:, 1], p[:, 2], True
    p = np.asarray(verts)[faces_to_numpy(faces)]
    return p[:, 0], p[:, 1], p[:, 2], False


def face_areas(verts, faces):
    """(F,) area of each face (units of verts squared); torch in -> torch out (differentiable)."""
    a, b, c, is_torch = _corners(verts, faces)
    if is_torch:
        return 0.5 * torch.linalg.cross(b - a, c - a, dim=1).norm(dim=1)
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def signed_volume(verts, faces):
    """Signed volume enclosed by a closed mesh; positive when faces wind outward.

    Returns:
        scalar (0-d tensor for torch input, float for numpy), units of verts cubed.
    """
    a, b, c, is_torch = _corners(verts, faces)
    if is_torch:
        return (a * torch.linalg.cross(b, c, dim=1)).sum() / 6.0
    return float((a * np.cross(b, c)).sum() / 6.0)
