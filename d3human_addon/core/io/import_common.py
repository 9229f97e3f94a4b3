"""Shared pieces of the importers: frame selection, size matching, atomic writes.

Importers either create a whole sequence folder (video, images, release) inside one
temporary folder that is renamed into place, or add one part (masks/, normals/,
camera.json, motion.npz) to an existing sequence, each part written aside and renamed.
A failed import therefore leaves no partial folder and never damages an existing one.
"""

from __future__ import annotations

import contextlib
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from . import layout as L
from .atomic import atomic_dir, write_json
from .checks import check_sequence_json
from .pixels import decode_normals, encode_normals, normalize_normals, resize_normals, to_rgb8
from .report import ValidationReport

# sequence.json key where importers note where the data came from (other readers ignore it).
IMPORT_KEY = "import"


@dataclass(frozen=True)
class FrameRange:
    """Frames to take from a source, Python-slice style: start, stop (exclusive), step."""

    start: int = 0
    stop: int | None = None
    step: int = 1

    @classmethod
    def parse(cls, text: str | None) -> "FrameRange | None":
        """'START:STOP[:STEP]' with any part optional ('0:100:2', ':50', '::3')."""
        if text is None or text == "":
            return None
        # At most 18 digits: int() refuses very long digit strings.
        digits = r"\s*([0-9]{0,18})\s*"
        match = re.fullmatch(digits + f"(?::{digits}(?::{digits})?)?", text)
        if not match or (":" not in text and not match.group(1)):
            raise InputError(f"frame range {text!r} must look like START:STOP:STEP "
                             "(for example 0:100:2)")
        start, stop, step = (int(g) if g else None for g in match.groups())
        if ":" not in text:  # a bare number means just that frame
            stop = start + 1
        if step == 0:
            raise InputError(f"frame range {text!r}: step must be at least 1")
        return cls(start or 0, stop, step or 1)

    def indices(self, available: int) -> list[int]:
        """Selected indices among `available` source frames (stop clipped to it)."""
        return list(range(self.start, min(self.stop, available) if self.stop is not None
                          else available, self.step))

    def as_dict(self, available: int) -> dict:
        stop = min(self.stop, available) if self.stop is not None else available
        return {"start": self.start, "stop": stop, "step": self.step}


def fit_long_side(size: tuple[int, int], resolution: int | None) -> tuple[int, int]:
    """Output (W, H) whose longer side is `resolution` pixels, aspect ratio kept."""
    if resolution is None:
        return size
    if resolution < 1:
        raise InputError(f"resolution {resolution} must be a positive number of pixels")
    scale = resolution / max(size)
    return max(1, round(size[0] * scale)), max(1, round(size[1] * scale))


def check_aspect(src_size: tuple[int, int], dst_size: tuple[int, int], path) -> None:
    """Refuse a resize that would distort: src and dst aspect ratios must agree within 1 px."""
    if src_size == dst_size:
        return
    expected_h = src_size[1] * dst_size[0] / src_size[0]
    expected_w = src_size[0] * dst_size[1] / src_size[1]
    if abs(expected_h - dst_size[1]) > 1.0 and abs(expected_w - dst_size[0]) > 1.0:
        raise InputError(f"{path}: is {src_size[0]}x{src_size[1]}, which does not have the "
                         f"aspect ratio of the sequence ({dst_size[0]}x{dst_size[1]}); "
                         "crop it to the same framing first")


def open_existing(seq: Path) -> tuple[dict, ValidationReport]:
    """Read an existing sequence's sequence.json, refusing one that is not valid."""
    seq = Path(seq)
    if not (seq / L.SEQUENCE_JSON).is_file():
        raise InputError(f"{seq}: not a sequence folder (no {L.SEQUENCE_JSON}); import "
                         "images or a video into it first")
    report = ValidationReport(path=seq)
    meta = check_sequence_json(report, seq)
    report.raise_for_errors()
    return meta, report


def pick_sources(items: list, meta: dict, frames: FrameRange | None, what: str,
                 where) -> list:
    """Choose which of a source's per-frame items belong to the sequence's frames.

    An explicit range wins. Otherwise a source with exactly the sequence's frame count is
    taken whole, and a longer one gets the range the images were imported with (so the
    masks of a whole video match a `--frames 0:100:2` import).
    Raises InputError naming `where` when the counts cannot be matched.
    """
    n_frames = meta["frames"]
    if frames is not None:
        chosen = [items[i] for i in frames.indices(len(items))]
    elif len(items) == n_frames:
        return list(items)
    else:
        src = (meta.get(IMPORT_KEY) or {}).get("source_frames")
        chosen = []
        if isinstance(src, dict) and all(isinstance(src.get(k), int) for k in
                                         ("start", "stop", "step")) and src["step"] > 0:
            if len(items) >= src["stop"]:
                chosen = [items[i] for i in range(src["start"], src["stop"], src["step"])]
    if len(chosen) != n_frames:
        hint = "" if frames is not None else "; pass --frames START:STOP:STEP to pick them"
        raise InputError(f"{where}: {len(items)} {what} for a sequence of {n_frames} frames"
                         f"{f' ({len(chosen)} selected)' if frames is not None else ''}{hint}")
    return chosen


def new_sequence(out: Path, overwrite: bool):
    """atomic_dir for a whole new sequence folder, with an InputError for an existing one."""
    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError(f"{out}: already exists; pass --overwrite to replace it")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    return atomic_dir(out, overwrite=overwrite)


@contextlib.contextmanager
def replace_part(seq: Path, name: str, overwrite: bool, replaceable: bool = False):
    """Yield a temporary folder that becomes SEQ/name (a frame folder) on success."""
    target = Path(seq) / name
    if target.exists() and not (overwrite or replaceable):
        raise InputError(f"{target}: already exists; pass --overwrite to replace it")
    with atomic_dir(target, overwrite=True) as tmp:
        yield tmp


def refuse_existing_file(path: Path, overwrite: bool, replaceable: bool = False) -> None:
    if path.exists() and not (overwrite or replaceable):
        raise InputError(f"{path}: already exists; pass --overwrite to replace it")


def sequence_meta(fps: float, size: tuple[int, int], frames: int, body_model: str,
                  provenance: dict) -> dict:
    """A sequence.json object (DESIGN.md section 3) plus the importer's provenance note."""
    return {"format": L.FORMAT, "version": L.VERSION, "fps": fps, "width": size[0],
            "height": size[1], "frames": frames, "body_model": body_model,
            IMPORT_KEY: provenance}


def note_provenance(seq: Path, meta: dict, part: str, info, **fields) -> None:
    """Record where a part came from in sequence.json (atomic rewrite), plus field updates."""
    meta = dict(meta)
    meta.update(fields)
    record = dict(meta.get(IMPORT_KEY) or {}) if isinstance(meta.get(IMPORT_KEY), dict) else {}
    record[part] = info
    meta[IMPORT_KEY] = record
    write_json(Path(seq) / L.SEQUENCE_JSON, meta)


def read_rgb(path: Path) -> np.ndarray:
    """Read a source image as (H, W, 3) uint8 RGB; InputError for unsupported pixel types."""
    try:
        return to_rgb8(L.read_image(path))
    except ValueError as exc:  # float or 32-bit images (e.g. HDR TIFF)
        raise InputError(f"{path}: {exc}; 8- or 16-bit images are supported") from None


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 RGB image as PNG."""
    L.write_png(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def write_normal_frames(folder: Path, files: list[Path], rotations: np.ndarray,
                        size: tuple[int, int]) -> None:
    """Convert normal maps into `folder` as camera-space OpenCV-axes normals.

    Args:
        files: one normal map per frame (RGB = (n + 1) / 2, 8 or 16 bit).
        rotations: (N, 3, 3) taking each map's vectors into OpenCV camera axes.
        size: output (W, H); maps are resized (aspect ratio must agree) and renormalized.
    """
    for index, path in enumerate(files):
        try:
            vectors = decode_normals(L.read_image(path, "normal map"))
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None
        check_aspect((vectors.shape[1], vectors.shape[0]), size, path)
        unit, valid = normalize_normals(vectors)
        rotation = np.asarray(rotations[index], np.float32)
        unit = (unit.reshape(-1, 3) @ rotation.T).reshape(unit.shape)
        unit, valid = resize_normals(unit, valid, size)
        L.write_png(folder / L.frame_name(index), encode_normals(unit, valid))
