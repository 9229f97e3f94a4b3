"""Point Cache 2 (.pc2) files: per-frame vertex positions, read by Blender's Mesh Cache.

Layout (little endian): b"POINTCACHE2\\0", int32 version (1), int32 point count,
float32 start frame, float32 sample rate, int32 sample count, then float32 (x, y, z) per
point per sample.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from .atomic import atomic_path

_MAGIC = b"POINTCACHE2\0"
_HEADER = np.dtype([("magic", "S12"), ("version", "<i4"), ("points", "<i4"),
                    ("start", "<f4"), ("rate", "<f4"), ("samples", "<i4")])


def write_pc2(path: str | os.PathLike, frames: np.ndarray, start_frame: float = 0.0,
              sample_rate: float = 1.0) -> None:
    """Write (N, V, 3) float positions (one sample per frame) atomically."""
    frames = np.asarray(frames, dtype="<f4")
    if frames.ndim != 3 or frames.shape[2] != 3:
        raise InputError(f"{path}: PC2 frames must be (N, V, 3), got {frames.shape}")
    header = np.array([(_MAGIC, 1, frames.shape[1], start_frame, sample_rate,
                        frames.shape[0])], dtype=_HEADER)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.tobytes())
        fh.write(np.ascontiguousarray(frames).tobytes())


def read_pc2(path: str | os.PathLike) -> tuple[np.ndarray, float, float]:
    """(N, V, 3) float32 positions, start frame, sample rate."""
    raw = np.fromfile(path, dtype=np.uint8)
    if raw.size < _HEADER.itemsize:
        raise InputError(f"{path}: too short for a PC2 header")
    header = raw[:_HEADER.itemsize].view(_HEADER)[0]
    if header["magic"] != _MAGIC.rstrip(b"\0") or header["version"] != 1:
        raise InputError(f"{path}: not a PC2 version 1 file")
    count = int(header["samples"]) * int(header["points"]) * 3
    body = raw[_HEADER.itemsize:].view("<f4")
    if body.size != count:
        raise InputError(f"{path}: expected {count} floats after the header, found "
                         f"{body.size}")
    frames = body.reshape(int(header["samples"]), int(header["points"]), 3)
    return frames.astype(np.float32), float(header["start"]), float(header["rate"])
