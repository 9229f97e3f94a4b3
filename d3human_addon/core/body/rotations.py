"""Rotation conversions the body backends share (batched torch, any float dtype).

Conventions: rotation matrices act on column vectors (x' = R @ x); axis-angle vectors are
(..., 3) radians, direction = axis, norm = angle; Euler angles follow Blender's modes, so
"XYZ" rotates about world X first, then Y, then Z (R = Rz @ Ry @ Rx).
"""

from __future__ import annotations

import torch


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrices: (..., 3) -> (..., 3, 3), skew(a) @ b == cross(a, b)."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v.unbind(-1)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(
        v.shape[:-1] + (3, 3))


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, smooth (finite gradient) at zero angle.

    Args:
        axis_angle: (..., 3) radians.
    Returns:
        (..., 3, 3) rotation matrices, same dtype/device.
    """
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = theta2 < 1e-6
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    safe = safe2.sqrt()
    # R = I + a K + b K^2 with K = skew(axis_angle) (not normalized); Taylor series near 0.
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(safe)) / safe2)
    k = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a * k + b * (k @ k)


def matrix_to_axis_angle(rotation: torch.Tensor) -> torch.Tensor:
    """Inverse of `axis_angle_to_matrix` (angle in [0, pi]); (..., 3, 3) -> (..., 3) radians.

    Goes through unit quaternions, which stays accurate near 0 and pi.
    """
    r = rotation
    trace = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    # Four candidate quaternions (w, x, y, z) scaled by 4*|component|; pick the best conditioned.
    cand = torch.stack([
        torch.stack([1 + trace, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                     r[..., 1, 0] - r[..., 0, 1]], -1),
        torch.stack([r[..., 2, 1] - r[..., 1, 2], 1 + r[..., 0, 0] - r[..., 1, 1] - r[..., 2, 2],
                     r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0]], -1),
        torch.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0],
                     1 - r[..., 0, 0] + r[..., 1, 1] - r[..., 2, 2], r[..., 1, 2] + r[..., 2, 1]], -1),
        torch.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0],
                     r[..., 1, 2] + r[..., 2, 1], 1 - r[..., 0, 0] - r[..., 1, 1] + r[..., 2, 2]], -1),
    ], -2)  # (..., 4, 4)
    diag = torch.stack([1 + trace, 1 + r[..., 0, 0] - r[..., 1, 1] - r[..., 2, 2],
                        1 - r[..., 0, 0] + r[..., 1, 1] - r[..., 2, 2],
                        1 - r[..., 0, 0] - r[..., 1, 1] + r[..., 2, 2]], -1)
    best = diag.argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)  # w >= 0 -> angle in [0, pi]
    sin_half = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(sin_half, q[..., :1])
    small = sin_half < 1e-7
    scale = torch.where(small, 2.0 / q[..., :1].clamp_min(1e-12),
                        angle / torch.where(small, torch.ones_like(sin_half), sin_half))
    return q[..., 1:] * scale


def euler_to_matrix(angles: torch.Tensor, order: str = "XYZ") -> torch.Tensor:
    """Euler angles -> rotation matrices, Blender's convention.

    Args:
        angles: (..., 3) radians, the angles about X, Y, Z (in that slot order, whatever `order`).
        order: one of Blender's rotation modes ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
            the axes in the order they are applied (extrinsic, world axes).
    Returns:
        (..., 3, 3) rotation matrices.
    """
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order must be a permutation of 'XYZ', got {order!r}")
    eye = torch.eye(3, dtype=angles.dtype, device=angles.device)
    result = eye.expand(angles.shape[:-1] + (3, 3))
    for axis in order:
        i = "XYZ".index(axis)
        v = torch.zeros_like(angles)
        v[..., i] = angles[..., i]
        result = axis_angle_to_matrix(v) @ result
    return result


def rigid(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Homogeneous 4x4 from (..., 3, 3) rotation and (..., 3) translation."""
    top = torch.cat([rotation, translation[..., None]], dim=-1)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def invert_rigid(transform: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid 4x4 transforms (..., 4, 4) by transposition."""
    rt = transform[..., :3, :3].transpose(-1, -2)
    return rigid(rt, -(rt @ transform[..., :3, 3:]).squeeze(-1))
