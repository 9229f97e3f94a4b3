"""Linear blend skinning, the one implementation: x' = sum_j w_j T_j [x, 1].

Two weight layouts share the contract:
- dense: (P, J) weights, one column per bone (body models, result templates);
- sparse: (P, K) weights with (P, K) int64 bone indices, the K bones that matter per point
  (the tet-grid field of stage 1, where J weights on every grid vertex would not fit).
Transforms are canonical -> posed world, as `BodyModel.forward` returns them.
"""

from __future__ import annotations

import torch



def linear_blend_skinning(points: torch.Tensor, weights: torch.Tensor,
                          bone_transforms: torch.Tensor,
                          bone_idx: torch.Tensor | None = None) -> torch.Tensor:
    """Pose canonical points by linear blend skinning.

    Args:
        points: (P, 3) or (B, P, 3) float, metres, canonical space.
        weights: dense (P, J) float, rows summing to 1; or, with `bone_idx`, sparse (P, K)
            float, the weight of bone bone_idx[p, k].
        bone_transforms: (B, J, 4, 4) float, canonical -> posed world, or only their
            (B, J, 3, 4) affine rows (the last row is never read); B may be 1 against
            batched points (one pose for every batch entry).
        bone_idx: None for dense weights, else (P, K) int64 bone indices.
    Returns:
        (B, P, 3) posed points, world space, same dtype and device as the inputs;
        differentiable in points, weights and transforms.
    """
    count = points.shape[-2]
    if weights.dim() != 2 or weights.shape[0] != count:
        raise ValueError(f"skinning weights must be (P, J) with P = {count} points, got "
                         f"{tuple(weights.shape)}")
    if bone_idx is not None:
        if bone_idx.shape != weights.shape:
            raise ValueError(f"sparse skinning: bone indices {tuple(bone_idx.shape)} and "
                             f"weights {tuple(weights.shape)} must have the same shape")
        return _skin_sparse(points, weights, bone_idx, bone_transforms)
    if weights.shape[1] != bone_transforms.shape[1]:
        raise ValueError(f"skinning weights have {weights.shape[1]} bones, the transforms "
                         f"{bone_transforms.shape[1]}")
    return _skin_dense(points, weights, bone_transforms)


def _skin_dense(points, weights, bone_transforms):
    if points.dim() == 3 and bone_transforms.shape[0] == 1 < points.shape[0]:
        bone_transforms = bone_transforms.expand(points.shape[0], -1, -1, -1)
    batch, bones = bone_transforms.shape[:2]
    # One (P, J) @ (J, 3B) product per column of the 3x4 transforms, combined with the
    # coordinates: no (B, P, 3, 4) blended tensor, whose slices make backward slow on CPU.
    cols = bone_transforms[:, :, :3, :].permute(3, 1, 0, 2).reshape(4, bones, batch * 3)
    n = weights.shape[0]
    if points.dim() == 2:
        coords = [points[:, c:c + 1] for c in range(3)]  # (P, 1) against (P, 3B)
        out = weights @ cols[3]
    else:
        coords = [points[..., c].transpose(0, 1)[..., None] for c in range(3)]  # (P, B, 1)
        out = (weights @ cols[3]).reshape(n, batch, 3)
    for c in range(3):
        out = torch.addcmul(out, (weights @ cols[c]).reshape(out.shape), coords[c])
    return out.reshape(n, batch, 3).transpose(0, 1)


def _skin_sparse(points, weights, bone_idx, bone_transforms):
    # The blend as one sparse (P, J) @ (J, 12 B) product: gathering K transforms per point
    # would cost a (B, P, K, 3, 4) scatter-add in backward (~1.5x slower on CPU).
    count, k = bone_idx.shape
    batch, bones = bone_transforms.shape[:2]
    rows = torch.arange(count, device=bone_idx.device).repeat_interleave(k)
    blend = torch.sparse_coo_tensor(torch.stack([rows, bone_idx.reshape(-1)]),
                                    weights.reshape(-1), (count, bones))
    cols = bone_transforms[:, :, :3, :].permute(1, 0, 2, 3).reshape(bones, batch * 12)
    blended = torch.sparse.mm(blend, cols.to(weights.dtype)).reshape(
        count, batch, 3, 4).transpose(0, 1)                            # (B, P, 3, 4)
    batched = points if points.dim() == 3 else points[None]
    return (blended[..., :3] @ batched[..., None]).squeeze(-1) + blended[..., 3]


def sparse_skin_weights(dense: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The k largest weights per row, renormalized: the sparse layout of dense weights.

    Args:
        dense: (P, J) float weights, rows sum to 1.
        k: bones kept per row (all J when k >= J).
    Returns:
        bone_idx (P, k) int64, weights (P, k) float rows summing to 1.
    """
    w, idx = torch.topk(dense, min(k, dense.shape[1]), dim=1)
    return idx, w / w.sum(1, keepdim=True).clamp_min(1e-12)
