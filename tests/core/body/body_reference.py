"""Slow, readable reference implementations for the body tests (never used by the package)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]


def make_smpl_arrays(parents=(-1, 0, 1, 1), n_verts: int = 30, n_shape: int = 5,
                     seed: int = 0) -> dict[str, np.ndarray]:
    """A tiny model in the SMPL file layout (uint32 root parent, as the official files)."""
    rng = np.random.default_rng(seed)
    n_joints = len(parents)
    v_template = rng.normal(size=(n_verts, 3)) * 0.3
    logits = rng.normal(size=(n_verts, n_joints)) * 2
    weights = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    regressor = np.zeros((n_joints, n_verts))
    for j in range(n_joints):
        regressor[j, rng.choice(n_verts, 5, replace=False)] = 0.2
    kintree = np.stack([np.array([2**32 - 1] + list(parents[1:]), dtype=np.int64),
                        np.arange(n_joints)]).astype(np.uint32)
    return {
        "v_template": v_template,
        "shapedirs": rng.normal(size=(n_verts, 3, n_shape)) * 0.01,
        "posedirs": rng.normal(size=(n_verts, 3, 9 * (n_joints - 1))) * 0.01,
        "J_regressor": regressor,
        "weights": weights,
        "kintree_table": kintree,
        "f": rng.integers(0, n_verts, size=(40, 3)).astype(np.uint32),
    }


def smpl_reference(arrays, betas, pose, trans=None):
    """SMPL forward, one joint at a time, float64, scipy rotations. pose: (J, 3) axis-angle."""
    parents = [-1] + [int(p) for p in arrays["kintree_table"][0, 1:]]
    v = arrays["v_template"] + arrays["shapedirs"][:, :, :len(betas)] @ np.asarray(betas)
    joints = arrays["J_regressor"] @ v
    rots = Rotation.from_rotvec(np.asarray(pose, float)).as_matrix()
    feature = np.concatenate([(r - np.eye(3)).ravel() for r in rots[1:]])
    v_posed = v + arrays["posedirs"] @ feature
    world = []
    for j, p in enumerate(parents):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        local[:3, 3] = joints[j] - (joints[p] if p >= 0 else 0)
        world.append(local if p < 0 else world[p] @ local)
    out = np.zeros_like(v)
    for j, g in enumerate(world):
        a = g.copy()
        a[:3, 3] -= g[:3, :3] @ joints[j]
        out += arrays["weights"][:, j:j + 1] * (v_posed @ a[:3, :3].T + a[:3, 3])
    return out + (0 if trans is None else np.asarray(trans))
