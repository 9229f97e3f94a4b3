"""Read a sequence folder (DESIGN.md section 3) lazily, one frame at a time.

    seq = load_sequence("SEQ")          # validates first; InputError lists every problem
    frame = seq[0]                      # Frame: image, mask, normals, K, world_to_camera
    seq.motion["pose"]                  # body-model parameters, loaded on first use

Torch is imported only by `Frame.to_torch`, so this module stays light.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import layout as L
from .cameras import parse_camera_json
from .checks import validate
from .motion import scalar_string
from .pixels import decode_normals, normalize_normals, to_rgb8
from .report import Problem, ValidationReport

__all__ = ["Frame", "Sequence", "load_sequence", "fingerprint", "validate", "ValidationReport",
           "Problem"]


@dataclass(frozen=True)
class Frame:
    """One frame of a sequence.

    index: frame number (0-based).
    image: (H, W, 3) uint8 RGB.
    mask: (H, W) uint8 labels, 0 background, 1 body, 2 clothing.
    normals: (H, W, 3) float32 unit camera-space normals (OpenCV axes), zero where the map
        has no normal; None when the sequence has no normals/.
    K: (3, 3) float64 intrinsics, pixels. world_to_camera: (4, 4) float64, metres.
    """

    index: int
    image: np.ndarray
    mask: np.ndarray
    normals: np.ndarray | None
    K: np.ndarray
    world_to_camera: np.ndarray

    def to_torch(self, device="cpu") -> dict:
        """The frame as torch tensors on `device`.

        Returns a dict: image (H, W, 3) float32 in [0, 1]; mask (H, W) uint8; normals
        (H, W, 3) float32 or None; K (3, 3) and world_to_camera (4, 4) float32.
        """
        import torch  # only here: loading a sequence must not need torch

        def tensor(array, dtype):
            return torch.from_numpy(np.ascontiguousarray(array)).to(device=device, dtype=dtype)

        return {"index": self.index,
                "image": tensor(self.image, torch.float32) / 255.0,
                "mask": tensor(self.mask, torch.uint8),
                "normals": None if self.normals is None else tensor(self.normals, torch.float32),
                "K": tensor(self.K, torch.float32),
                "world_to_camera": tensor(self.world_to_camera, torch.float32)}


UNCHECKED_FRAMES = 100_000  # ~55 min at 30 fps; the cameras of so many frames take ~20 MB


class Sequence:
    """A validated sequence folder with lazy per-frame access.

    Attributes:
        path: the folder. frames: N. width, height: pixels. fps: frames per second.
        body_model: "anny" | "smpl" | "smplx". has_normals: normals/ present.
        meta: the sequence.json object as read (extra keys included).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        meta = L.read_json(self.path / L.SEQUENCE_JSON, "sequence description")
        if not isinstance(meta, dict):
            raise InputError(f"{self.path / L.SEQUENCE_JSON}: must hold a JSON object")
        self.meta = meta
        try:
            self.frames = int(meta["frames"])
            self.width = int(meta["width"])
            self.height = int(meta["height"])
            self.fps = float(meta["fps"])
            self.body_model = str(meta["body_model"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{self.path / L.SEQUENCE_JSON}: bad or missing field ({exc}); "
                             "run `d3human validate`") from None
        if self.frames <= 0 or self.width <= 0 or self.height <= 0:
            raise InputError(f"{self.path / L.SEQUENCE_JSON}: 'frames', 'width' and 'height' "
                             "must be positive; run `d3human validate`")
        self._check_frame_count()
        self.has_normals = (self.path / L.NORMALS).is_dir()
        K, T, static = parse_camera_json(L.read_json(self.path / L.CAMERA_JSON, "camera file"))
        if static:
            K, T = np.repeat(K, self.frames, axis=0), np.repeat(T, self.frames, axis=0)
        if len(K) != self.frames:
            raise InputError(f"{self.path / L.CAMERA_JSON}: {len(K)} cameras for "
                             f"{self.frames} frames")
        self._K, self._world_to_camera = K, T
        self._motion: dict[str, np.ndarray] | None = None

    def _check_frame_count(self) -> None:
        # Arrays are sized from 'frames' (the cameras of a static camera.json, the loaders'
        # targets): a count the images do not back is refused before anything is allocated.
        # A sequence copied without its frames (to build a scene elsewhere) keeps a bound.
        images = self.path / L.IMAGES
        if not images.is_dir():
            if self.frames > UNCHECKED_FRAMES:
                raise InputError(f"{self.path / L.SEQUENCE_JSON}: 'frames' is {self.frames}, "
                                 f"more than {UNCHECKED_FRAMES} with no {L.IMAGES}/ to back it")
            return
        try:
            present = len(L.list_frames(images).frames)
        except OSError as exc:
            raise InputError(f"{images}: cannot list ({exc.strerror or exc})") from None
        if present != self.frames:
            raise InputError(f"{self.path / L.SEQUENCE_JSON}: 'frames' is {self.frames} but "
                             f"{images} holds {present} frame files; run `d3human validate`")

    def __len__(self) -> int:
        return self.frames

    def __getitem__(self, index: int) -> Frame:
        return self.frame(index)

    def __iter__(self):
        return (self.frame(i) for i in range(self.frames))

    def __repr__(self) -> str:
        return (f"Sequence({str(self.path)!r}, frames={self.frames}, "
                f"size={self.width}x{self.height}, body_model={self.body_model!r})")

    def _file(self, folder: str, index: int) -> Path:
        index = int(index)
        if not 0 <= index < self.frames:
            raise IndexError(f"frame {index} out of range 0..{self.frames - 1}")
        return self.path / folder / L.frame_name(index)

    def image(self, index: int) -> np.ndarray:
        """Frame `index` as (H, W, 3) uint8 RGB."""
        path = self._file(L.IMAGES, index)
        image = L.read_image(path, "image")
        try:
            return to_rgb8(image)
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None

    def mask(self, index: int) -> np.ndarray:
        """Label map of frame `index`: (H, W) uint8, 0 background, 1 body, 2 clothing."""
        path = self._file(L.MASKS, index)
        mask = L.read_image(path, "label mask")
        if mask.ndim != 2 or mask.dtype != np.uint8:
            raise InputError(f"{path}: not a single-channel 8-bit label map")
        return mask

    def normals(self, index: int) -> np.ndarray | None:
        """Camera-space unit normals of frame `index`: (H, W, 3) float32 (OpenCV axes),
        zero vectors where the map has none; None when the sequence has no normals."""
        if not self.has_normals:
            return None
        path = self._file(L.NORMALS, index)
        try:
            unit, _ = normalize_normals(decode_normals(L.read_image(path, "normal map")))
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None
        return unit

    def camera(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(K (3, 3), world_to_camera (4, 4)) of frame `index`, float64 copies."""
        self._file(L.IMAGES, index)  # range check
        return self._K[index].copy(), self._world_to_camera[index].copy()

    def cameras(self) -> tuple[np.ndarray, np.ndarray]:
        """All cameras: K (N, 3, 3) and world_to_camera (N, 4, 4), float64 copies."""
        return self._K.copy(), self._world_to_camera.copy()

    @property
    def motion(self) -> dict:
        """motion.npz as a dict: numeric arrays as float32, strings as str, bone_labels as
        a list of str. Loaded on first access."""
        if self._motion is None:
            arrays = L.load_npz(self.path / L.MOTION_NPZ)
            motion = {}
            for key, array in arrays.items():
                if array.dtype.kind in "US":
                    text = scalar_string(array)
                    motion[key] = text if text is not None and array.ndim == 0 else [
                        str(v) for v in array.tolist()]
                elif array.dtype.kind in "fiu":
                    motion[key] = array.astype(np.float32)
                else:
                    motion[key] = array
            self._motion = motion
        return self._motion

    def frame(self, index: int) -> Frame:
        """Everything about frame `index` (reads three or four files)."""
        K, world_to_camera = self.camera(index)
        return Frame(index=int(index), image=self.image(index), mask=self.mask(index),
                     normals=self.normals(index), K=K, world_to_camera=world_to_camera)


def load_sequence(path: str | os.PathLike, check: bool = True) -> Sequence:
    """Open a sequence folder for lazy reading.

    Args:
        path: the sequence folder.
        check: run `validate` first and refuse a folder with any error (the default;
            nothing reaches the optimizer unvalidated).
    Raises:
        InputError: the folder has errors (the message lists all of them).
    """
    if check:
        validate(path).raise_for_errors()
    return Sequence(path)


def fingerprint(path: str | os.PathLike) -> str:
    """A sha256 (hex) of what a reconstruction reads from the sequence folder `path`: the
    bytes of sequence.json, camera.json and motion.npz, and the name and size of every frame
    file in images/, masks/ and normals/ (their pixels are not read: re-imported frames differ
    in size, and the importers record themselves in sequence.json)."""
    root = Path(path)
    digest = hashlib.sha256(b"d3human-sequence-fingerprint 1\n")
    for name in (L.SEQUENCE_JSON, L.CAMERA_JSON, L.MOTION_NPZ):
        digest.update(f"{name}\n".encode())
        try:
            with open(root / name, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    digest.update(block)
        except OSError:
            digest.update(b"<unreadable>")
        digest.update(b"\n")
    for folder in L.FRAME_FOLDERS:
        if not (root / folder).is_dir():
            continue
        try:
            for index, file in sorted(L.list_frames(root / folder).frames.items()):
                digest.update(f"{folder}/{file.name} {file.stat().st_size}\n".encode())
        except OSError as exc:
            raise InputError(f"{root / folder}: cannot list its frames ({exc.strerror or exc})"
                             ) from None
    return digest.hexdigest()
