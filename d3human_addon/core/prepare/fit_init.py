"""Closed-form starting point of the body fit: root orientation and placement per frame.

Orientation: MediaPipe's world landmarks are in camera-aligned axes, so the hips' and
shoulders' left-right axis and the hips-to-shoulders up axis give the body's frame in the
camera, hence in the world. Placement: the world landmarks, scaled by f / depth, should
land on the 2D landmarks; a least-squares fit of that scale and an image offset gives the
depth of the hips and, with the pixel of the hip midpoint, their 3D position.
"""

from __future__ import annotations

import numpy as np

from . import landmarks as LM


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def body_frames(world_cam: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    """Rotation (N, 3, 3) taking anny's canonical axes (x = the person's left, z = up,
    facing -y) to the world, from world landmarks (N, L, 3) in camera axes."""
    i = LM.index
    left = (world_cam[:, i("left_hip")] - world_cam[:, i("right_hip")]
            + world_cam[:, i("left_shoulder")] - world_cam[:, i("right_shoulder")])
    up = (world_cam[:, i("left_shoulder")] + world_cam[:, i("right_shoulder")]
          - world_cam[:, i("left_hip")] - world_cam[:, i("right_hip")])
    left, up = left @ camera_to_world.T, up @ camera_to_world.T
    z = _normalize(up)
    x = _normalize(left - (left * z).sum(-1, keepdims=True) * z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def yaw_tilt(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split R = Rz(yaw) @ T into a heading (N,) radians, unwrapped over frames, and the
    remaining tilt T (N, 3, 3)."""
    yaw = np.unwrap(np.arctan2(rotation[:, 1, 0], rotation[:, 0, 0]))
    c, s = np.cos(-yaw), np.sin(-yaw)
    rz_inv = np.zeros_like(rotation)
    rz_inv[:, 0, 0], rz_inv[:, 0, 1], rz_inv[:, 1, 0], rz_inv[:, 1, 1] = c, -s, s, c
    rz_inv[:, 2, 2] = 1.0
    return yaw, rz_inv @ rotation


def hip_positions(uv: np.ndarray, weight: np.ndarray, world_cam: np.ndarray, K: np.ndarray,
                  world_to_camera: np.ndarray) -> np.ndarray:
    """World position (N, 3) of the hip midpoint from 2D (N, L, 2) px and world landmarks.

    Weak perspective per frame: uv ~ s * world_xy + o; depth = f / s.
    """
    f = 0.5 * (K[0, 0] + K[1, 1])
    out = np.zeros((len(uv), 3))
    i = LM.index
    for n in range(len(uv)):
        w = (weight[n] > 0.5).astype(np.float64)
        if w.sum() < 4:
            w = np.ones_like(w)
        X, Y = world_cam[n, :, :2], uv[n]
        Xm, Ym = (X * w[:, None]).sum(0) / w.sum(), (Y * w[:, None]).sum(0) / w.sum()
        num = (w[:, None] * (X - Xm) * (Y - Ym)).sum()
        den = (w[:, None] * (X - Xm) ** 2).sum()
        scale = num / den if den > 1e-12 and num > 0 else f / 3.0
        depth = f / scale
        hip_px = 0.5 * (uv[n, i("left_hip")] + uv[n, i("right_hip")])
        hip_z = depth + 0.5 * (world_cam[n, i("left_hip"), 2] + world_cam[n, i("right_hip"), 2])
        cam = np.array([(hip_px[0] - K[0, 2]) * hip_z / K[0, 0],
                        (hip_px[1] - K[1, 2]) * hip_z / K[1, 1], hip_z])
        R, t = world_to_camera[:3, :3], world_to_camera[:3, 3]
        out[n] = R.T @ (cam - t)
    return out


def fill_missing(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation over frames (axis 0) where `valid` (N,) is False."""
    if valid.all() or not valid.any():
        return values
    idx = np.arange(len(values))
    flat = values.reshape(len(values), -1).copy()
    for k in range(flat.shape[1]):
        flat[~valid, k] = np.interp(idx[~valid], idx[valid], flat[valid, k])
    return flat.reshape(values.shape)


def lift_directions(uv: np.ndarray, world_cam: np.ndarray, depth: np.ndarray, K: np.ndarray,
                    pairs: list[tuple[int, int]], lengths: np.ndarray) -> np.ndarray:
    """Camera-space unit directions of limb segments from 2D and MediaPipe's depth.

    The image gives each segment's extent across the view (weak perspective at the hip
    depth), MediaPipe's world landmarks its extent along the view (as a fraction of their
    own segment length, scaled to ours); the known rest length caps the latter, since a
    segment seen foreshortened by only a little cannot point far into the depth.
    Args:
        uv: (N, L, 2) px; world_cam: (N, L, 3) metres (camera axes); depth: (N,) metres;
        pairs: [(a, b)] landmark indices; lengths: (P,) metres, rest lengths of a -> b.
    Returns:
        (N, P, 3) unit vectors, camera axes.
    """
    f = 0.5 * (K[0, 0] + K[1, 1])
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    across = (uv[:, b] - uv[:, a]) * (depth[:, None, None] / f)            # (N, P, 2) m
    cap = np.sqrt(np.maximum(lengths[None] ** 2 - (across ** 2).sum(-1), 0.0))
    mp = world_cam[:, b] - world_cam[:, a]
    along = mp[..., 2] / np.maximum(np.linalg.norm(mp, axis=-1), 1e-6) * lengths[None]
    vec = np.concatenate([across, np.clip(along, -cap, cap)[..., None]], axis=-1)
    return _normalize(vec)


def minimal_rotation(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations turning unit vectors src (N, 3) onto dst (N, 3) the shortest way."""
    src, dst = _normalize(src), _normalize(dst)
    axis = np.cross(src, dst)
    s = np.linalg.norm(axis, axis=-1)
    c = (src * dst).sum(-1)
    angle = np.arctan2(s, c)
    # Opposite vectors: any perpendicular axis.
    fallback = np.cross(src, np.where(np.abs(src[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    axis = np.where((s < 1e-8)[:, None], fallback, axis)
    return axis_angle_matrix(_normalize(axis) * angle[:, None])


def hinge_angle(src: np.ndarray, dst: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """(N,) angle about `axis` (3,) turning src (N, 3) closest to dst (N, 3), radians."""
    n = _normalize(axis)
    s = src - (src @ n)[:, None] * n
    t = dst - (dst @ n)[:, None] * n
    return np.arctan2((np.cross(s, t) @ n), (s * t).sum(-1))


def axis_angle_matrix(v: np.ndarray) -> np.ndarray:
    """Rodrigues: (N, 3) radians -> (N, 3, 3)."""
    theta = np.linalg.norm(v, axis=-1)[:, None, None]
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k = k - k.transpose(0, 2, 1)
    safe = np.maximum(theta, 1e-12)
    return (np.eye(3)[None] + np.sin(safe) / safe * k
            + (1 - np.cos(safe)) / safe ** 2 * (k @ k))
