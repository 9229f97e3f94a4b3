"""Linear blend skinning one point at a time (never used by the package): the test twin of
`core.body.lbs.linear_blend_skinning`."""

from __future__ import annotations

import torch


def lbs_reference(points, weights, transforms, bone_idx=None):
    """x'_bp = sum_k w_pk T_b,j(k) [x_bp, 1] by plain loops over batch, points and bones.

    points (P, 3) or (B, P, 3); weights (P, J) dense or (P, K) with bone_idx (P, K);
    transforms (B, J, 4, 4) or (1, J, 4, 4). Returns (B, P, 3) in the inputs' dtype.
    """
    batch = max(transforms.shape[0], points.shape[0] if points.dim() == 3 else 1)
    out = torch.zeros(batch, points.shape[-2], 3, dtype=points.dtype)
    for b in range(batch):
        pose = transforms[min(b, transforms.shape[0] - 1)]
        for p in range(points.shape[-2]):
            x = points[b, p] if points.dim() == 3 else points[p]
            homo = torch.cat([x, torch.ones(1, dtype=x.dtype)])
            for k in range(weights.shape[1]):
                j = k if bone_idx is None else int(bone_idx[p, k])
                out[b, p] += weights[p, k] * (pose[j] @ homo)[:3]
    return out
