"""How near a garment of one fixed canonical shape can come to a garment that moves freely.

Stage 1 reconstructs the clothing as one canonical template posed by linear blend skinning,
so a simulated skirt that swings, flares and lags differently in each frame is out of its
reach even with the exact motion. This module measures that limit on a synthetic sequence's
ground truth: the true garment's per-frame meshes against two garments of fixed shape, both
posed with the exact motion and the garment's own skinning weights:

- `rest`: the garment's canonical (rest) shape, as the generator made it;
- `static`: the fixed canonical shape nearest to every frame at once in the least-squares
  sense (per vertex, the x minimising sum_t |A_t x + b_t - y_t|^2, with A_t, b_t the
  vertex's blended skinning transform of frame t and y_t its true position).

`static` is the best fixed shape by vertex correspondence, so its Chamfer distance bounds
from above the best that any fixed shape could reach. What a reconstruction loses beyond it
is the template's fault; what it would need to gain below it must come from a per-frame
deformation (stage 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.lbs import linear_blend_skinning
from .chamfer import DEFAULT_SAMPLES, ChamferResult, Surface, chamfer


def blended_transforms(weights: np.ndarray, bone_transforms: np.ndarray) -> np.ndarray:
    """Per-vertex skinning transforms: (N, P, 3, 4) from weights (P, J) and (N, J, 4, 4)."""
    if (weights.ndim != 2 or bone_transforms.ndim != 4
            or weights.shape[1] != bone_transforms.shape[1]):
        raise ValueError(f"weights (P, J) and transforms (N, J, 4, 4) must share J, got "
                         f"{weights.shape} and {bone_transforms.shape}")
    return np.einsum("pj,njab->npab", weights, bone_transforms[:, :, :3, :])


def least_squares_static_shape(frames: np.ndarray, weights: np.ndarray,
                               bone_transforms: np.ndarray) -> np.ndarray:
    """The fixed canonical shape whose skinned frames are nearest to `frames`, vertex by vertex.

    Args:
        frames: (N, P, 3) true positions of the garment's vertices per frame.
        weights: (P, J) skinning weights, rows summing to 1.
        bone_transforms: (N, J, 4, 4) canonical -> posed transforms of the N frames.
    Returns:
        (P, 3) float64 canonical positions.
    """
    blended = blended_transforms(weights, bone_transforms)
    linear, offset = blended[..., :3], blended[..., 3]
    normal = np.einsum("npki,npkj->pij", linear, linear)
    target = np.einsum("npki,npk->pi", linear, frames - offset)
    return np.linalg.solve(normal, target[..., None])[..., 0]


def pose(shape: np.ndarray, weights: np.ndarray, bone_transforms: np.ndarray) -> np.ndarray:
    """(P, 3) canonical positions posed in every frame: (N, P, 3) float64."""
    shape, weights, bone_transforms = (torch.as_tensor(np.asarray(a, np.float64))
                                       for a in (shape, weights, bone_transforms))
    return linear_blend_skinning(shape, weights, bone_transforms).numpy()


@dataclass(frozen=True)
class FrameFloor:
    """One frame: the true garment against the two fixed shapes, posed (Chamfer, mm)."""

    frame: int
    rest: ChamferResult
    static: ChamferResult


def static_floor(rest_shape: np.ndarray, faces: np.ndarray, weights: np.ndarray,
                 bone_transforms: np.ndarray, frames: np.ndarray,
                 scored: list[int] | None = None,
                 samples: int = DEFAULT_SAMPLES) -> list[FrameFloor]:
    """Chamfer of the true frames against the rest and the least-squares fixed shape.

    Args:
        rest_shape: (P, 3) the garment's canonical shape.  faces: (F, 3) its triangles.
        weights, bone_transforms, frames: as in `least_squares_static_shape` (every frame
            takes part in the fit).
        scored: the frames to score (default all).
        samples: surface samples per mesh and direction.
    """
    if frames.shape[1:] != rest_shape.shape or len(frames) != len(bone_transforms):
        raise ValueError(f"frames {frames.shape} must be (N, P, 3) with P = {len(rest_shape)} "
                         f"and N = {len(bone_transforms)} transforms")
    static = least_squares_static_shape(frames, weights, bone_transforms)
    posed = {"rest": pose(rest_shape, weights, bone_transforms),
             "static": pose(static, weights, bone_transforms)}
    out = []
    for t in range(len(frames)) if scored is None else scored:
        truth = Surface.of(frames[t].astype(np.float32), faces)
        scores = {name: chamfer(Surface.of(p[t].astype(np.float32), faces), truth, samples)
                  for name, p in posed.items()}
        out.append(FrameFloor(t, **scores))
    return out
