"""Skinning weights for any canonical mesh (a garment, a completed body) from the body model.

Computed once, in canonical space (the authors' release copies the nearest body vertex's
weights at every step, which flips weights on loose garments):
1. each target vertex takes the weights at its nearest point on the body *surface*
   (exact closest point, barycentric interpolation of the three corner weights);
2. the weights are then smoothed over the *target* surface by one sparse solve,
       (C + s L) X = C W0,   C = diag(trust * exp(-(d / falloff)^2) + floor),
   L the uniform graph Laplacian of the target's edges (or of a k-NN graph without faces),
   d the distance to the body. Vertices near the body keep their transferred weights
   (those whose data weight dwarfs their Laplacian row are fixed, and only the others are
   solved for), far ones (a skirt between the legs) are filled in smoothly from them.
   C + s L is an M-matrix, so X stays non-negative and its rows keep summing to 1.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import InputError
from ..geometry.mesh_graph import edge_laplacian, uniform_laplacian
from ..geometry.proximity import TriangleProximity


def _as_numpy(x, name: str, shape_tail: tuple, dtype=np.float64) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    if x.ndim != 1 + len(shape_tail) or any(w is not None and s != w
                                            for s, w in zip(x.shape[1:], shape_tail)):
        raise InputError(f"transfer_skin_weights: {name} must be (N, "
                         f"{', '.join(str(w or '?') for w in shape_tail)}), got {x.shape}")
    return x.astype(dtype, copy=False)


def _laplacian(n: int, faces: np.ndarray | None, verts: np.ndarray, knn: int):
    """(n, n) uniform graph Laplacian of the faces' edges, or of a symmetric k-NN graph
    without faces."""
    if faces is not None and len(faces):
        return uniform_laplacian(faces, n)
    from scipy.spatial import cKDTree

    k = min(knn + 1, n)
    _, idx = cKDTree(verts).query(verts, k)
    return edge_laplacian(np.stack([np.repeat(np.arange(n), k - 1), idx[:, 1:].reshape(-1)],
                                   1), n)


def _smooth(w0, distance, lap, falloff, trust, smoothing, floor):
    """Solve (C + s L) X = C W0. Vertices whose data weight dwarfs their Laplacian row
    (C_i >= 1e3 s deg_i) are fixed to W0 (a change below 1e-3 of their neighbours' weight
    differences); the rest are solved for, with the fixed ones as boundary values."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import splu

    conf = trust * np.exp(-(distance / falloff) ** 2) + floor
    free = conf < 1e3 * smoothing * lap.diagonal()
    if not free.any():
        return w0
    rows = lap.tocsr()[free]
    rhs = conf[free, None] * w0[free] - smoothing * (rows[:, ~free] @ w0[~free])
    active = np.nonzero(np.abs(rhs).max(0) > 0)[0]
    system = (sp.diags(conf[free]) + smoothing * rows[:, free]).tocsc()
    solved = splu(system, permc_spec="MMD_AT_PLUS_A").solve(np.ascontiguousarray(rhs[:, active]))
    w = w0
    w[free] = 0.0
    w[np.ix_(np.flatnonzero(free), active)] = np.clip(solved, 0.0, None)
    return w


def transfer_skin_weights(target_verts, target_faces, body_verts, body_faces, body_weights, *,
                          falloff: float = 0.01, trust: float = 1e5, smoothing: float = 1.0,
                          floor: float = 1e-3, top_k: int | None = None,
                          knn: int = 8) -> torch.Tensor:
    """Skinning weights for a target mesh from the body's, in canonical space.

    Args:
        target_verts: (P, 3) float, metres, canonical space (tensor or array).
        target_faces: (G, 3) int triangles of the target, or None for a point cloud
            (then a symmetric `knn`-nearest-neighbour graph smooths the weights).
        body_verts: (V, 3) float, metres, canonical space (the body model's canonical verts).
        body_faces: (F, 3) int; pass the outer shell (`BodyModel.shell_faces()`) so inner
            parts (eyeballs, teeth) are never the nearest surface.
        body_weights: (V, J) float, rows summing to 1.
        falloff: metres; trust in the transferred weights decays as exp(-(d / falloff)^2).
        trust: data weight at the body surface (relative to one Laplacian edge).
        smoothing: Laplacian weight s.
        floor: data weight far from the body (keeps every component solvable).
        top_k: keep only the k largest weights per vertex (renormalized), None for all.
    Returns:
        (P, J) float32 tensor (device of `body_weights` if it is a tensor), non-negative,
        rows summing to 1.
    """
    tv = _as_numpy(target_verts, "target_verts", (3,))
    bv = _as_numpy(body_verts, "body_verts", (3,))
    bf = _as_numpy(body_faces, "body_faces", (3,), np.int64)
    bw = _as_numpy(body_weights, "body_weights", (None,))
    tf = None if target_faces is None else _as_numpy(target_faces, "target_faces", (3,), np.int64)
    if len(bw) != len(bv):
        raise InputError(f"transfer_skin_weights: body_weights has {len(bw)} rows for "
                         f"{len(bv)} body vertices")
    if tf is not None and len(tf) and (tf.min() < 0 or tf.max() >= len(tv)):
        raise InputError("transfer_skin_weights: target_faces index outside target_verts")
    device = body_weights.device if isinstance(body_weights, torch.Tensor) else "cpu"
    n, n_bones = len(tv), bw.shape[1]
    if n == 0:
        return torch.zeros(0, n_bones, device=device)

    import scipy.sparse as sp

    near = TriangleProximity(bv, bf).query(tv)
    # Barycentric interpolation as a sparse (P, V) matrix: no (P, 3, J) temporary.
    interp = sp.csr_matrix((near.bary.ravel(), bf[near.face].ravel(),
                            np.arange(0, 3 * n + 1, 3)), shape=(n, len(bv)))
    w0 = np.clip(np.asarray(interp @ bw), 0.0, None)
    w0 /= np.clip(w0.sum(1, keepdims=True), 1e-12, None)

    w = w0
    if smoothing > 0 and n > 1:
        w = _smooth(w0, near.distance, _laplacian(n, tf, tv, knn), falloff, trust,
                    smoothing, floor)
    if top_k is not None and top_k < n_bones:
        drop = np.argpartition(-w, top_k, axis=1)[:, top_k:]
        np.put_along_axis(w, drop, 0.0, axis=1)
    w /= np.clip(w.sum(1, keepdims=True), 1e-12, None)
    return torch.as_tensor(w, dtype=torch.float32, device=device)
