"""The sequence of a run, opened once and shared by its stages: its frames as tensors at the
working resolution (decoded once per resolution) and its body model.

Images are resized so the longer side is at most `resolution` (never enlarged); intrinsics
follow cv2.resize's pixel-centre mapping (`io.cameras.scale_intrinsics`), so a vertex
projects onto the same image content at every resolution.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ...io.cameras import scale_intrinsics
from ...io.layout import LABEL_BACKGROUND, MOTION_NPZ
from ...io.pixels import resize_labels, resize_normals, resize_rgb
from ...io.sequence import Sequence
from ...render.camera import Camera


@dataclass(frozen=True, eq=False)
class FrameTargets:
    """Every frame's supervision, (N, H, W, ...) on one device, OpenCV row order.

    Attributes:
        image: (N, H, W, 3) float32 RGB in [0, 1].
        person: (N, H, W) float32 in [0, 1], area coverage of label > 0.
        labels: (N, H, W) int64, 0 background, 1 body, 2 clothing (nearest-resampled).
        normals: (N, H, W, 3) float32 unit camera-space normals (OpenCV axes), zero where
            invalid, or None.
        normal_valid: (N, H, W) bool, or None.
        camera: Camera stack of N cameras at (H, W).
        scale: resize factor from the sequence's images to these.
    About 28 bytes per pixel and frame (24 frames at 256 px: 44 MB).
    """

    image: torch.Tensor
    person: torch.Tensor
    labels: torch.Tensor
    normals: torch.Tensor | None
    normal_valid: torch.Tensor | None
    camera: Camera
    scale: float

    @property
    def frames(self) -> int:
        return int(self.image.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) pixels."""
        return tuple(self.image.shape[1:3])

    def batch(self, frames: torch.Tensor) -> dict:
        """The targets of `frames` ((B,) int64) as a dict of the attributes above (B first)."""
        def pick(x):
            return None if x is None else x[frames]

        return {"image": self.image[frames], "person": self.person[frames],
                "labels": self.labels[frames], "normals": pick(self.normals),
                "normal_valid": pick(self.normal_valid)}


def working_size(width: int, height: int, resolution: int) -> tuple[int, int]:
    """(W', H') with the longer side at most `resolution`, aspect kept."""
    scale = min(1.0, resolution / max(width, height))
    return max(1, round(width * scale)), max(1, round(height * scale))


def load_targets(seq: Sequence, resolution: int,
                 device: str | torch.device = "cpu") -> FrameTargets:
    """Read every frame of `seq` (normals too, when it has them) and resize it for
    rendering at `resolution`.

    Args:
        seq: a loaded (validated) Sequence.
        resolution: longest image side in pixels after resizing (never enlarged).
        device: where the tensors live.
    """
    size = working_size(seq.width, seq.height, resolution)
    images, person, labels, normals, valid = [], [], [], [], []
    for index in range(seq.frames):
        image, mask = seq.image(index), seq.mask(index)
        images.append(resize_rgb(image, size))
        cover = (mask != LABEL_BACKGROUND).astype(np.float32)
        if (mask.shape[1], mask.shape[0]) != size:
            cover = cv2.resize(cover, size, interpolation=cv2.INTER_AREA)
        person.append(cover)
        labels.append(resize_labels(mask, size))
        if seq.has_normals:
            unit = seq.normals(index)
            ok = np.linalg.norm(unit, axis=2) > 0.5
            unit, ok = resize_normals(unit, ok, size)
            normals.append(unit)
            valid.append(ok)
    K, w2c = seq.cameras()
    K = scale_intrinsics(K, (seq.width, seq.height), size)

    def t(arrays, dtype):
        return torch.from_numpy(np.stack(arrays)).to(device=device, dtype=dtype)

    camera = Camera(torch.from_numpy(K).float(), torch.from_numpy(w2c).float(), size[0],
                    size[1]).to(device)
    return FrameTargets(
        image=t(images, torch.float32) / 255.0, person=t(person, torch.float32),
        labels=t(labels, torch.int64),
        normals=t(normals, torch.float32) if normals else None,
        normal_valid=t(valid, torch.bool) if valid else None,
        camera=camera, scale=size[0] / seq.width)


class SequenceInput:
    """A validated sequence as both stages use it: its frames (decoded once per resolution),
    its motion.npz (read once) and its body model.

    Args:
        seq: the Sequence, validated by the caller.
        device: torch device of the targets and the body model.
        body_model_path: SMPL/SMPL-X model file or folder (None for anny).
    """

    def __init__(self, seq: Sequence, device: torch.device,
                 body_model_path: str | os.PathLike | None = None):
        from ...body.motion import load_motion

        self.seq = seq
        self.device = torch.device(device)
        self.body_model_path = body_model_path
        self.motion_path = seq.path / MOTION_NPZ
        self.motion = load_motion(self.motion_path)
        self._targets: tuple[int, FrameTargets] | None = None

    def targets(self, resolution: int) -> FrameTargets:
        """Every frame's targets at `resolution` (with normals when the sequence has them);
        decoded on first use and kept for the next stage, one resolution at a time."""
        if self._targets is None or self._targets[0] != resolution:
            self._targets = None  # free the previous resolution's frames first
            self._targets = (resolution, load_targets(self.seq, resolution, self.device))
        return self._targets[1]

    def body(self):
        """The motion's body model on the run's device (shared through the registry; an
        SMPL-family motion's gender picks the file in a folder of models)."""
        from ...body.registry import load_motion_body

        return load_motion_body(self.motion, self.body_model_path, self.device)
