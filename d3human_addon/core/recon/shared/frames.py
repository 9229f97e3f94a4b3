"""Which frames a step draws: balanced epochs over a clip, and a subset of diverse frames
for fitting a template on a long clip."""

from __future__ import annotations

import math

import numpy as np
import torch


def frame_schedule(frames: int, steps: int, per_step: int, seed: int) -> torch.Tensor:
    """(steps, B) int64 frames of every step: consecutive seeded permutations of all frames,
    cut into batches of B = min(per_step, frames), so each frame is used equally often.
    A pure function of its arguments: resuming at step i needs no generator state."""
    per_step = min(per_step, frames)
    if steps <= 0 or per_step <= 0:
        return torch.zeros(0, max(per_step, 0), dtype=torch.int64)
    gen = torch.Generator().manual_seed(int(seed))
    epochs = math.ceil(steps * per_step / frames)
    order = torch.cat([torch.randperm(frames, generator=gen) for _ in range(epochs)])
    return order[:steps * per_step].reshape(steps, per_step)


def pose_view_features(transforms: torch.Tensor, world_to_camera: torch.Tensor,
                       bones: torch.Tensor) -> np.ndarray:
    """(N, F) float64 per-frame features of what a camera sees of the body: the root's
    orientation in camera space (9 numbers, a half turn away is 2.8 apart) and the `bones`'
    positions relative to the root in camera space, in units of the body's extent over the
    clip (a limb moved by half the height is about 0.5 apart).

    Args:
        transforms: (N, J, 4, 4) bone transforms of the frames, world space.
        world_to_camera: (N, 4, 4) cameras of the frames.
        bones: (K,) int64 bones whose positions count (the root is bone 0).
    """
    cam = world_to_camera.to(transforms.dtype)
    posed = cam[:, None] @ transforms[:, bones]                          # (N, K, 4, 4)
    root = cam @ transforms[:, 0]                                        # (N, 4, 4)
    relative = posed[..., :3, 3] - root[:, None, :3, 3]
    extent = float((relative.amax((0, 1)) - relative.amin((0, 1))).max().clamp_min(1e-6))
    features = torch.cat([root[:, :3, :3].reshape(len(root), 9),
                          relative.reshape(len(root), -1) / extent], dim=1)
    return features.detach().double().cpu().numpy()


def diverse_frames(features: np.ndarray, count: int) -> np.ndarray:
    """(k,) int64 sorted frame indices, k = min(count, N): greedy farthest-point sampling of
    the (N, F) `features`, starting from the frame nearest their mean, so every frame is as
    close as possible to a chosen one (poses and views that occur once are kept)."""
    n = len(features)
    if count >= n:
        return np.arange(n, dtype=np.int64)
    if count <= 0:
        return np.zeros(0, np.int64)
    chosen = [int(np.argmin(((features - features.mean(0)) ** 2).sum(1)))]
    nearest = ((features - features[chosen[0]]) ** 2).sum(1)
    for _ in range(count - 1):
        pick = int(np.argmax(nearest))
        chosen.append(pick)
        nearest = np.minimum(nearest, ((features - features[pick]) ** 2).sum(1))
    return np.sort(np.asarray(chosen, np.int64))
