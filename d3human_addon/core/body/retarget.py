"""Drive our skeleton with the motion of another one (a BVH, another rig).

For every mapped pair (source bone s, target bone j) the target bone turns in the world by
the rotation the source bone made away from ITS rest pose, after the two rest poses are
aligned bone by bone (a T-posed BVH driving an A-posed body must lift the arms first):

    R_j(t) = D_s(t) A_j,   D_s(t) = S_s(t) S_s(rest)^-1,   A_j: our rest -> source rest

Unmapped target bones turn with their parent. Heads stay attached to their parents, so
the output is the canonical -> posed transform of every bone, ready for LBS or an action.
The root follows the source root's displacement, scaled by the ratio of leg lengths.
"""

from __future__ import annotations

import numpy as np

# BVH joint names (CMU / Mixamo style; a "mixamorig:" prefix is ignored) -> anny bones.
ANNY_BONE_MAP = {
    "Hips": "root", "Spine": "spine05", "Spine1": "spine03", "Spine2": "spine01",
    "Neck": "neck01", "Head": "head",
    "LeftShoulder": "clavicle.L", "LeftArm": "upperarm01.L", "LeftForeArm": "lowerarm01.L",
    "LeftHand": "wrist.L", "RightShoulder": "clavicle.R", "RightArm": "upperarm01.R",
    "RightForeArm": "lowerarm01.R", "RightHand": "wrist.R",
    "LeftUpLeg": "upperleg01.L", "LeftLeg": "lowerleg01.L", "LeftFoot": "foot.L",
    "RightUpLeg": "upperleg01.R", "RightLeg": "lowerleg01.R", "RightFoot": "foot.R",
}


def normalized_bvh_name(name: str) -> str:
    return name.split(":")[-1]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True).clip(1e-12)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking direction a to direction b."""
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perpendicular = _unit(np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0]))
        return 2 * np.outer(perpendicular, perpendicular) - np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def frame_from(up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """(3, 3) orthonormal frame (columns left, forward, up) from two rough directions."""
    up = _unit(up)
    left = _unit(left - np.dot(left, up) * up)
    return np.stack([left, np.cross(up, left), up], axis=1)


def retarget(source_world: np.ndarray, source_rest: np.ndarray, source_root: int,
             target_heads: np.ndarray, target_dirs: np.ndarray, parents: np.ndarray,
             mapping: dict[int, int], root_frames: tuple[np.ndarray, np.ndarray],
             scale: float) -> np.ndarray:
    """Canonical -> posed transforms of the target skeleton.

    Args:
        source_world: (N, S, 4, 4) source bones' world matrices per frame.
        source_rest: (S, 4, 4) the same at rest; bone direction is each matrix's Y axis.
        source_root: index of the source root (its head displacement moves ours).
        target_heads: (J, 3) rest heads; target_dirs (J, 3) rest bone directions.
        parents: (J,) target parents, parents before children, -1 for the root.
        mapping: target bone index -> source bone index; must contain the root (0).
        root_frames: (source rest frame, target rest frame), (3, 3) each, from
            `frame_from`: aligns facing as well as up for the root.
        scale: target / source size, applied to the root displacement.
    Returns:
        (N, J, 4, 4) float64.
    """
    frames, joints = len(source_world), len(parents)
    R = np.zeros((frames, joints, 3, 3))
    T = np.tile(np.eye(4), (frames, joints, 1, 1))
    # A[j]: the world rotation that carries bone j from our rest pose to the source's rest
    # pose; each bone first goes along with its parent (facing, twist), then the smallest
    # extra turn lines it up with its source bone.
    A = np.zeros((joints, 3, 3))
    for j in range(joints):
        s, p = mapping.get(j), parents[j]
        if p < 0:
            A[j] = root_frames[0] @ root_frames[1].T
        elif s is None:
            A[j] = A[p]
        else:
            A[j] = rotation_between(A[p] @ target_dirs[j], source_rest[s, :3, 1]) @ A[p]
        if s is None:
            R[:, j] = R[:, p] @ A[p].T @ A[j] if p >= 0 else A[j]
        else:
            delta = source_world[:, s, :3, :3] @ np.linalg.inv(source_rest[s, :3, :3])
            R[:, j] = delta @ A[j]
    for j in range(joints):
        T[:, j, :3, :3] = R[:, j]
        if parents[j] < 0:
            shift = source_world[:, source_root, :3, 3] - source_rest[source_root, :3, 3]
            head = target_heads[j] + scale * shift
        else:
            parent = T[:, parents[j]]
            head = np.einsum("nrc,c->nr", parent[:, :3, :3], target_heads[j]) + parent[:, :3, 3]
        T[:, j, :3, 3] = head - np.einsum("nrc,c->nr", R[:, j], target_heads[j])
    return T
