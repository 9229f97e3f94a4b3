"""`validate`: check a sequence folder completely before any long work starts.

Every check runs even after earlier ones fail, so one run lists all problems. Nothing
here raises on bad input: each problem becomes a line of the report naming its file.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import layout as L
from .cameras import camera_entries, check_intrinsics, check_rigid
from .motion import check_motion
from .pixels import decode_normals
from .report import ValidationReport

# Normals: a pixel inside the person counts as off when its decoded length is off 1 by
# more than NORMAL_UNIT_TOLERANCE (8-bit quantization alone stays under 0.01); a map
# fails when more than NORMAL_BAD_FRACTION of the person's pixels are off (a few may be
# blended along the silhouette by resizing).
NORMAL_UNIT_TOLERANCE = 0.1
NORMAL_BAD_FRACTION = 0.05
# camera.json with many bad entries: list this many of its problems, then count the rest.
MAX_CAMERA_PROBLEMS = 50


def _reason(exc: Exception, path: Path) -> str:
    """The message of a reader's InputError without its leading "<path>: "."""
    text, prefix = str(exc), f"{path}: "
    return text[len(prefix):] if text.startswith(prefix) else text


def _positive_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def check_sequence_json(report: ValidationReport, root: Path) -> dict:
    """Check sequence.json; fill report.frames/width/height/body_model from valid fields."""
    name = L.SEQUENCE_JSON
    try:
        meta = L.read_json(root / name, "sequence description")
    except InputError as exc:
        report.error(name, _reason(exc, root / name))
        return {}
    if not isinstance(meta, dict):
        report.error(name, "must hold a JSON object")
        return {}
    if meta.get("format") != L.FORMAT:
        report.error(name, f"'format' must be {L.FORMAT!r}, got {meta.get('format')!r}")
    if meta.get("version") != L.VERSION or isinstance(meta.get("version"), bool):
        report.error(name, f"'version' must be {L.VERSION}, got {meta.get('version')!r}")
    fps = meta.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (
            math.isfinite(fps) and fps > 0):
        report.error(name, f"'fps' must be a positive number, got {fps!r}")
    for key in ("width", "height", "frames"):
        if not _positive_int(meta.get(key)):
            report.error(name, f"{key!r} must be a positive integer, got {meta.get(key)!r}")
        else:
            setattr(report, key, meta[key])
    if meta.get("body_model") in L.BODY_MODELS:
        report.body_model = meta["body_model"]
    else:
        report.error(name, f"'body_model' must be one of {', '.join(L.BODY_MODELS)}, "
                           f"got {meta.get('body_model')!r}")
    return meta


def _check_numbering(report: ValidationReport, root: Path, folder: str,
                     required: bool) -> dict[int, Path | None] | None:
    """Frame files of one folder; reports a missing folder, strays, gaps and count.

    Returns frame index -> path; None for an entry named like a frame that is not a
    regular file (reported here, and never opened).
    """
    path = root / folder
    if not path.exists():
        if required:
            report.error(folder + "/", "folder missing")
        return None
    if not path.is_dir():
        report.error(folder, "must be a folder")
        return None
    try:
        listing = L.list_frames(path)
    except OSError as exc:
        report.error(folder + "/", f"cannot list ({exc.strerror or exc})")
        return None
    for stray in listing.strays:
        report.warning(f"{folder}/{stray.name}", "ignored: not a frame file (NNNNNN.png)")
    frames: dict[int, Path | None] = dict(listing.frames)
    for index, entry in listing.irregular.items():
        report.error(f"{folder}/{entry.name}",
                     f"is {L.non_regular_kind(entry) or 'not a regular file'}, not an "
                     "image file; frames must be regular files")
        frames[index] = None
    if not frames:
        report.error(folder + "/", "holds no frame files (000000.png, 000001.png, ...)")
        return frames
    # One problem per run of missing numbers, so a stray 999999.png is one line, not a million.
    present = sorted(frames)
    expected_next = 0
    for index in present:
        if index > expected_next:
            last = index - 1
            more = (f" (and the {last - expected_next} after it, up to "
                    f"{L.frame_name(last)})" if last > expected_next else "")
            report.error(f"{folder}/{L.frame_name(expected_next)}",
                         f"missing: the frame numbering has a gap here{more}")
        expected_next = index + 1
    return frames


def _check_count(report: ValidationReport, folder: str, frames: dict[int, Path] | None,
                 expected: int, source: str) -> None:
    if not frames or len(frames) == expected:
        return
    extra = sorted(i for i in frames if i >= expected)
    detail = (f"; frames {L.frame_name(extra[0])}..{L.frame_name(extra[-1])} lie beyond it"
              if extra else "")
    report.error(folder + "/", f"holds {len(frames)} frames but {source} has "
                               f"{expected}{detail}")


def _size_problem(image: np.ndarray, report: ValidationReport) -> str | None:
    if report.width is None or report.height is None:
        return None
    height, width = image.shape[:2]
    if (width, height) != (report.width, report.height):
        return f"is {width}x{height} but {report.size_source} {report.width}x{report.height}"
    return None


def _check_image(report: ValidationReport, name: str, path: Path) -> None:
    try:
        image = L.read_image(path, "image")
    except InputError as exc:
        report.error(name, _reason(exc, path))
        return
    problem = _size_problem(image, report)
    if problem:
        report.error(name, problem)
    channels = 1 if image.ndim == 2 else image.shape[2]
    if channels not in (1, 3, 4):
        report.error(name, f"has {channels} channels; RGB expected")
    elif channels != 3:
        report.warning(name, f"has {channels} channel(s); converted to RGB on load")
    if image.dtype != np.uint8:
        report.warning(name, f"is {image.dtype}; converted to 8-bit on load")


def _check_mask(report: ValidationReport, name: str, path: Path) -> np.ndarray | None:
    """Returns the person region (H, W) bool when the mask is usable, else None."""
    try:
        mask = L.read_image(path, "label mask")
    except InputError as exc:
        report.error(name, _reason(exc, path))
        return None
    if mask.ndim != 2 or mask.dtype != np.uint8:
        channels = 1 if mask.ndim == 2 else mask.shape[2]
        report.error(name, f"must be a single-channel 8-bit label map, got {channels} "
                           f"channel(s) of {mask.dtype}")
        return None
    usable = True
    problem = _size_problem(mask, report)
    if problem:
        report.error(name, problem)
        usable = False
    counts = np.bincount(mask.ravel(), minlength=256)
    bad = [int(v) for v in np.flatnonzero(counts) if v not in L.LABELS]
    if bad:
        hint = (" (looks like a binary mask: import SAM2-style masks with "
                "`d3human import --kind masks`)" if bad == [255] else "")
        shown = ", ".join(map(str, bad[:8])) + (", ..." if len(bad) > 8 else "")
        report.error(name, f"holds label values {shown}; allowed are 0 background, "
                           f"1 body, 2 clothing{hint}")
        usable = False
    elif counts[L.LABEL_BODY] + counts[L.LABEL_CLOTH] == 0:
        report.error(name, "has no person pixels (label 1 or 2): the person mask is empty")
        usable = False
    return mask > 0 if usable else None


def _check_normals(report: ValidationReport, name: str, path: Path,
                   person: np.ndarray | None) -> None:
    try:
        image = L.read_image(path, "normal map")
        vectors = decode_normals(image)
    except InputError as exc:
        report.error(name, _reason(exc, path))
        return
    except ValueError as exc:
        report.error(name, str(exc))
        return
    problem = _size_problem(image, report)
    if problem:
        report.error(name, problem)
        return
    if person is None or person.shape != image.shape[:2]:
        person = None  # no usable mask of this size: judge the non-black pixels
    region = person if person is not None else np.any(image[:, :, :3] > 0, axis=2)
    if not region.any():
        return
    length = np.linalg.norm(vectors[region], axis=1)
    off = float(np.mean(np.abs(length - 1.0) > NORMAL_UNIT_TOLERANCE))
    if off > NORMAL_BAD_FRACTION:
        report.error(name, f"{off:.0%} of the person's pixels do not decode to unit normals "
                           f"(|n| off 1 by more than {NORMAL_UNIT_TOLERANCE}); expected "
                           "RGB = (n + 1) / 2")


def _check_camera(report: ValidationReport, root: Path) -> None:
    name = L.CAMERA_JSON
    try:
        obj = L.read_json(root / name, "camera file")
    except InputError as exc:
        report.error(name, _reason(exc, root / name))
        return
    Ks, Ts, static, problems = camera_entries(obj)
    if not static and Ks and report.frames is not None and len(Ks) != report.frames:
        problems.insert(0, f"has {len(Ks)} cameras in 'frames' but the sequence has "
                           f"{report.frames} frames")
    for index, (K, T) in enumerate(zip(Ks, Ts)):
        where = "" if static else f"frames[{index}]: "
        if K is not None:
            problems += [where + p for p in check_intrinsics(K, report.width, report.height)]
        if T is not None:
            problems += [where + p for p in check_rigid(T)]
    for problem in problems[:MAX_CAMERA_PROBLEMS]:
        report.error(name, problem)
    if len(problems) > MAX_CAMERA_PROBLEMS:
        report.error(name, f"... and {len(problems) - MAX_CAMERA_PROBLEMS} more problem(s) "
                           "like these")


def _check_motion(report: ValidationReport, root: Path) -> None:
    name = L.MOTION_NPZ
    path = root / name
    if not path.exists():
        report.error(name, "file missing (body-model parameters per frame)")
        return
    try:
        arrays = L.load_npz(path)
    except InputError as exc:
        report.error(name, _reason(exc, path))
        return
    errors, warnings = check_motion(arrays, report.frames, report.body_model)
    for message in errors:
        report.error(name, message)
    for message in warnings:
        report.warning(name, message)


def validate(path: str | os.PathLike) -> ValidationReport:
    """Check a sequence folder (DESIGN.md section 3) and list every problem found.

    Checks: sequence.json fields; images/, masks/ (and normals/ when present) numbered
    000000.png.. without gaps, as many as sequence.json's `frames`; every file decodes at
    sequence.json's size; masks hold only labels 0/1/2 and a non-empty person; normals
    decode to unit vectors inside the person; camera.json K plausible and world_to_camera
    rigid; motion.npz has the keys and shapes its body model needs for every frame.

    Returns:
        ValidationReport (never raises for a bad folder; `report.ok` says if it passed).
    """
    root = Path(path)
    report = ValidationReport(path=root)
    if not root.is_dir():
        report.error("", "not a folder" if root.exists() else "folder not found")
        return report
    check_sequence_json(report, root)
    listings = {folder: _check_numbering(report, root, folder, required=folder != L.NORMALS)
                for folder in L.FRAME_FOLDERS}
    report.has_normals = listings[L.NORMALS] is not None
    if report.frames is not None:
        for folder, frames in listings.items():
            _check_count(report, folder, frames, report.frames, "sequence.json")
    elif listings[L.IMAGES]:
        # Without a readable frame count, the other folders must agree with images/.
        report.frames = len(listings[L.IMAGES])
        for folder in (L.MASKS, L.NORMALS):
            _check_count(report, folder, listings[folder], report.frames, "images/")
    readable = {i: p for i, p in (listings[L.IMAGES] or {}).items() if p is not None}
    if (report.width is None or report.height is None) and readable:
        try:  # measure against the first image when sequence.json gives no size
            first = L.read_image(readable[min(readable)])
            report.height, report.width = first.shape[:2]
            report.size_source = f"{L.IMAGES}/{L.frame_name(min(readable))} is"
        except InputError:
            pass

    indices = sorted(set().union(*(f.keys() for f in listings.values() if f)))
    for index in indices:
        person = None
        frame = L.frame_name(index)
        paths = {folder: (frames or {}).get(index) for folder, frames in listings.items()}
        if paths[L.IMAGES] is not None:
            _check_image(report, f"{L.IMAGES}/{frame}", paths[L.IMAGES])
        if paths[L.MASKS] is not None:
            person = _check_mask(report, f"{L.MASKS}/{frame}", paths[L.MASKS])
        if paths[L.NORMALS] is not None:
            _check_normals(report, f"{L.NORMALS}/{frame}", paths[L.NORMALS], person)
    _check_camera(report, root)
    _check_motion(report, root)
    return report
