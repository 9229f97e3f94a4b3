"""Optical flow between consecutive input frames, the evidence of where a surface moves inside
its silhouette (a skirt that lags a turn moves along the view ray at its silhouette's edges,
so the masks do not show it; its pattern's motion does: docs/detail.md, "Model"), and the
loss of a rendered surface's image motion against it (both stages' `weights.flow`).

Farneback's dense flow (OpenCV, already a dependency) on the stage's working images; a flow
field is computed when a frame first needs it and kept while the whole clip's fields fit in
`CACHE_BYTES`.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

CACHE_BYTES = 256 * 2 ** 20
# pyramid scale, levels, window, iterations, polynomial neighbourhood and sigma, flags:
# OpenCV's documented defaults but for a 9 px window (the person is ~100 px wide at 256 px)
FARNEBACK = (0.5, 3, 9, 5, 5, 1.1, 0)


def _gray(image: np.ndarray) -> np.ndarray:
    rgb = np.clip(np.asarray(image, np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def farneback(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Image motion from `first` to `second` ((H, W, 3) float RGB in [0, 1]): (H, W, 2)
    float32 pixels (u right, v down), the pixel of `first` at x being at x + flow in
    `second`."""
    return cv2.calcOpticalFlowFarneback(_gray(first), _gray(second), None, *FARNEBACK)


class FlowTargets:
    """The flow from each frame to the next, of a stage's targets (`SequenceInput.image`)."""

    def __init__(self, images, frames: int, device: torch.device):
        self.images, self.frames, self.device = images, frames, device
        self.cache: dict[int, torch.Tensor] = {}

    def following(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each frame's next frame ((B,) int64, the last frame its own) and whether it has
        one ((B,) bool: the clip's last frame has no pair)."""
        last = self.frames - 1
        return (frames + 1).clamp(max=last), frames < last

    def __call__(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 2) float32 flow of frames ((B,) int64) to their next frame; zero for the
        clip's last frame, which has none."""
        out = []
        for f in frames.tolist():
            flow = self.cache.get(f)
            if flow is None:
                if f + 1 < self.frames:
                    pair = self.images(torch.tensor([f, f + 1])).cpu().numpy()
                    flow = torch.from_numpy(farneback(pair[0], pair[1])).to(self.device)
                else:
                    flow = torch.zeros(self.images(torch.tensor([f])).shape[1:3] + (2,),
                                       device=self.device)
                if flow.numel() * flow.element_size() * self.frames <= CACHE_BYTES:
                    self.cache[f] = flow
            out.append(flow)
        return torch.stack(out)


def rendered_motion(frags, camera, frames: torch.Tensor, following: torch.Tensor,
                    points: torch.Tensor, points_next: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 2) pixels: the image motion of the surface each pixel of `frags` shows,
    from `frames` to `following`: its points posed in both ((B, V, 3) each, the vertices
    `frags` rasterized, in the same order), projected with `camera` (indexed by frame) and
    interpolated over this frame's rasterization."""
    here = camera[frames].world_to_pixels(points)
    there = camera[following].world_to_pixels(points_next)
    return frags.rasterizer.interpolate((there - here).contiguous(), frags.rast, frags.faces)


def flow_loss(predicted: torch.Tensor, observed: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over `mask` of the Charbonnier penalty sqrt(|d|^2 + 1) - 1 of d = predicted -
    observed image motion, in pixels: quadratic under a pixel, linear beyond it, so the
    flow's own failures (occlusions, textureless cloth) pull with a bounded force.

    Args:
        predicted, observed: (B, H, W, 2) pixels.  mask: (B, H, W) bool.
    """
    if not bool(mask.any()):
        return predicted.sum() * 0.0
    d = (predicted - observed)[mask]
    return ((d.square().sum(-1) + 1.0).sqrt() - 1.0).mean()
