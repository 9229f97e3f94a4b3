"""The sequence of a run, opened once and shared by its stages: its frames as tensors at the
working resolution (read once per resolution, held compact) and its body model.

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

NORMAL_SCALE = 127  # `encode_normals`: int8 = round(127 n)


def encode_person(cover: np.ndarray) -> np.ndarray:
    """(H, W) float coverage in [0, 1] -> uint8 k = round(255 * cover), halves rounded down,
    so that k / 255 > 0.5 exactly where cover > 0.5."""
    scaled = np.asarray(cover, np.float64) * 255.0
    return np.clip(np.ceil(scaled - 0.5), 0, 255).astype(np.uint8)


def encode_normals(unit: np.ndarray) -> np.ndarray:
    """(H, W, 3) float unit normals (zero where invalid) -> int8 round(127 n)."""
    scaled = np.rint(np.asarray(unit, np.float32) * NORMAL_SCALE)
    return np.clip(scaled, -NORMAL_SCALE, NORMAL_SCALE).astype(np.int8)


@dataclass(frozen=True, eq=False)
class FrameTargets:
    """Every frame's supervision, (N, H, W, ...) on one device, OpenCV row order, held
    compact and decoded per request: the decoded float forms of a long clip outgrow the
    memory (28 bytes per pixel and frame), so only the frames a step or a pass asks for
    are decoded. `batch`, `image`, `person`, `person_mask`, `labels`, `normals`,
    `normal_valid` take `frames` ((B,) int64, or an int for one frame without the B axis)
    and return only those frames in the decoded forms:

        image: (B, H, W, 3) float32 RGB in [0, 1] (exactly k / 255).
        person: (B, H, W) float32 in [0, 1], area coverage of label > 0 (to 1/255).
        person_mask: (B, H, W) bool, person > 0.5 (exactly), without decoding the coverage.
        labels: (B, H, W) int64, 0 background, 1 body, 2 clothing (nearest-resampled).
        normals: (B, H, W, 3) float32 unit camera-space normals (OpenCV axes), zero where
            invalid (to about 0.4 degrees), or None.
        normal_valid: (B, H, W) bool, or None.

    `person_union()`: (H, W) bool, the pixels any frame's person covers at all.

    Attributes:
        image_rgb8: (N, H, W, 3) uint8 RGB.
        person_u8: (N, H, W) uint8, coverage * 255 (`encode_person`).
        labels_u8: (N, H, W) uint8 labels.
        normals_i8: (N, H, W, 3) int8, normals * 127 (`encode_normals`), or None.
        valid: (N, H, W) bool normal validity, or None.
        camera: Camera stack of N cameras at (H, W).
        scale: resize factor from the sequence's images to these.
    9 bytes per pixel and frame with normals, 5 without (240 frames at 256 px: 142 MB).
    """

    image_rgb8: torch.Tensor
    person_u8: torch.Tensor
    labels_u8: torch.Tensor
    normals_i8: torch.Tensor | None
    valid: torch.Tensor | None
    camera: Camera
    scale: float

    @property
    def frames(self) -> int:
        return int(self.image_rgb8.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) pixels."""
        return tuple(self.image_rgb8.shape[1:3])

    @property
    def has_normals(self) -> bool:
        return self.normals_i8 is not None

    def image(self, frames) -> torch.Tensor:
        return self.image_rgb8[frames].float() / 255.0

    def person(self, frames) -> torch.Tensor:
        return self.person_u8[frames].float() / 255.0

    def person_mask(self, frames) -> torch.Tensor:
        """person(frames) > 0.5 (bool), without decoding the coverage."""
        return self.person_u8[frames] > 127

    def person_union(self) -> torch.Tensor:
        """(H, W) bool: the pixels any frame's person covers at all."""
        return self.person_u8.amax(0) > 0

    def labels(self, frames) -> torch.Tensor:
        return self.labels_u8[frames].long()

    def normals(self, frames) -> torch.Tensor | None:
        if self.normals_i8 is None:
            return None
        n = self.normals_i8[frames].float()
        # Renormalized: the rounding leaves lengths off 1 by up to 0.7 %.
        return n / n.norm(dim=-1, keepdim=True).clamp_min(0.5)

    def normal_valid(self, frames) -> torch.Tensor | None:
        return None if self.valid is None else self.valid[frames]

    def batch(self, frames: torch.Tensor) -> dict:
        """The targets of `frames` ((B,) int64) as a dict of their decoded image, person,
        labels, normals and normal_valid (above)."""
        return {"image": self.image(frames), "person": self.person(frames),
                "labels": self.labels(frames), "normals": self.normals(frames),
                "normal_valid": self.normal_valid(frames)}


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
    W, H = size
    # Encoded frame by frame into the compact arrays: the loading peak stays one frame's
    # float forms above the stored size.
    images = np.empty((seq.frames, H, W, 3), np.uint8)
    person = np.empty((seq.frames, H, W), np.uint8)
    labels = np.empty((seq.frames, H, W), np.uint8)
    normals = np.empty((seq.frames, H, W, 3), np.int8) if seq.has_normals else None
    valid = np.empty((seq.frames, H, W), bool) if seq.has_normals else None
    for index in range(seq.frames):
        image, mask = seq.image(index), seq.mask(index)
        images[index] = resize_rgb(image, size)
        cover = (mask != LABEL_BACKGROUND).astype(np.float32)
        if (mask.shape[1], mask.shape[0]) != size:
            cover = cv2.resize(cover, size, interpolation=cv2.INTER_AREA)
        person[index] = encode_person(cover)
        labels[index] = resize_labels(mask, size)
        if normals is not None:
            unit = seq.normals(index)
            ok = np.linalg.norm(unit, axis=2) > 0.5
            unit, valid[index] = resize_normals(unit, ok, size)
            normals[index] = encode_normals(unit)
    K, w2c = seq.cameras()
    K = scale_intrinsics(K, (seq.width, seq.height), size)

    def t(array):
        return None if array is None else torch.from_numpy(array).to(device)

    camera = Camera(torch.from_numpy(K).float(), torch.from_numpy(w2c).float(), W, H).to(device)
    return FrameTargets(image_rgb8=t(images), person_u8=t(person), labels_u8=t(labels),
                        normals_i8=t(normals), valid=t(valid), camera=camera,
                        scale=W / seq.width)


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
