"""Import label maps: from three binary mask folders (SAM2 style) or ready-made labels.

The overlap rule that turns full / clothing / body masks into one label map is
`pixels.labels_from_binary` (documented in docs/sequence_folder.md).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import layout as L
from .import_common import (FrameRange, check_aspect, note_provenance, open_existing,
                            pick_sources, replace_part)
from .pixels import labels_from_binary, resize_binary, resize_labels, to_binary

# Sub-folder names recognised under a masks source folder, first match wins.
# DESIGN.md names first, then the authors' release names, then plain ones.
MASK_FOLDER_NAMES = {
    "full": ("masks_full", "all", "full", "person"),
    "cloth": ("masks_cloth", "all_cloth_mask", "cloth", "clothing"),
    "body": ("masks_body", "all_body_mask", "body"),
}


def find_mask_folders(src: str | os.PathLike) -> dict[str, Path | None]:
    """Locate the full / cloth / body mask folders under `src` by their usual names.

    Returns {"full": path or None, "cloth": path, "body": path}.
    Raises InputError when the clothing or body folder is missing.
    """
    src = Path(src)
    if not src.is_dir():
        raise InputError(f"{src}: masks source folder not found")
    found: dict[str, Path | None] = {}
    for part, names in MASK_FOLDER_NAMES.items():
        found[part] = next((src / n for n in names if (src / n).is_dir()), None)
    missing = [p for p in ("cloth", "body") if found[p] is None]
    if missing:
        raise InputError(f"{src}: no {' or '.join(missing)} mask folder (looked for "
                         + "; ".join(", ".join(MASK_FOLDER_NAMES[p]) for p in missing) + ")")
    return found


def _binary(path: Path, size: tuple[int, int]) -> np.ndarray:
    mask = to_binary(L.read_image(path, "mask"))
    check_aspect((mask.shape[1], mask.shape[0]), size, path)
    return resize_binary(mask, size)


def write_label_frames(folder: Path, full: list[Path] | None, cloth: list[Path],
                       body: list[Path], size: tuple[int, int]) -> None:
    """Write one label map per frame into `folder` from lists of binary mask files.

    Masks are thresholded at half range, resized to size = (W, H) by area coverage when
    their aspect ratio agrees, and combined by the overlap rule. A frame whose person
    mask comes out empty is refused (the validator would reject it anyway).
    """
    for index in range(len(cloth)):
        person = _binary(full[index], size) if full is not None else None
        labels = labels_from_binary(person, _binary(cloth[index], size),
                                    _binary(body[index], size))
        if not labels.any():
            where = full[index] if full is not None else f"{cloth[index]} + {body[index]}"
            raise InputError(f"{where}: the person mask of frame {index} is empty")
        L.write_png(folder / L.frame_name(index), labels)


def import_masks(seq: str | os.PathLike, *, cloth: str | os.PathLike,
                 body: str | os.PathLike, full: str | os.PathLike | None = None,
                 frames: FrameRange | None = None, overwrite: bool = False) -> Path:
    """Add masks/ to a sequence from binary clothing, body and (optional) full-person masks.

    Args:
        seq: an existing sequence folder (sequence.json valid).
        cloth, body, full: folders of binary masks (0/255 PNG or JPEG; natural name order).
            Without `full`, the person is the union of clothing and body.
        frames: which source files to take (default: as many as the sequence has frames,
            or the range its images were imported with).
    Returns SEQ/masks.
    """
    seq = Path(seq)
    meta, _ = open_existing(seq)
    lists = {}
    for part, folder in (("full", full), ("cloth", cloth), ("body", body)):
        if folder is not None:
            files = L.list_source_images(Path(folder), f"{part} masks")
            lists[part] = pick_sources(files, meta, frames, f"{part} masks", folder)
    with replace_part(seq, L.MASKS, overwrite) as tmp:
        write_label_frames(tmp, lists.get("full"), lists["cloth"], lists["body"],
                           (meta["width"], meta["height"]))
    note_provenance(seq, meta, "masks", {"kind": "binary", "rule": "full-cloth-wins-nearest",
                                         **{k: Path(v).name for k, v in
                                            (("full", full), ("cloth", cloth), ("body", body))
                                            if v is not None}})
    return seq / L.MASKS


def import_labels(seq: str | os.PathLike, src: str | os.PathLike, *,
                  frames: FrameRange | None = None, overwrite: bool = False) -> Path:
    """Add masks/ from label maps that already use 0 background, 1 body, 2 clothing.

    Single-channel 8-bit images (or grey images stored as RGB); resized with nearest
    neighbour when their aspect ratio agrees with the sequence's.
    """
    seq = Path(seq)
    meta, _ = open_existing(seq)
    files = pick_sources(L.list_source_images(Path(src), "label maps"), meta, frames,
                         "label maps", src)
    size = (meta["width"], meta["height"])
    with replace_part(seq, L.MASKS, overwrite) as tmp:
        for index, path in enumerate(files):
            labels = L.read_image(path, "label map")
            if labels.ndim == 3 and labels.shape[2] in (3, 4) and np.array_equal(
                    labels[:, :, 0], labels[:, :, 1]) and np.array_equal(
                    labels[:, :, 0], labels[:, :, 2]):
                labels = labels[:, :, 0]
            if labels.ndim != 2 or labels.dtype != np.uint8:
                raise InputError(f"{path}: a label map must be a single-channel 8-bit image")
            values = np.flatnonzero(np.bincount(labels.ravel(), minlength=256))
            if values.max() > max(L.LABELS):
                raise InputError(f"{path}: holds values {values.tolist()[:8]}; labels must be "
                                 "0 background, 1 body, 2 clothing (for binary masks use "
                                 "--kind masks)")
            check_aspect((labels.shape[1], labels.shape[0]), size, path)
            labels = resize_labels(labels, size)
            if not labels.any():
                raise InputError(f"{path}: the person mask is empty")
            L.write_png(tmp / L.frame_name(index), labels)
    note_provenance(seq, meta, "masks", {"kind": "labels", "source": Path(src).name})
    return seq / L.MASKS
