"""A frame subset of a sequence folder, written as a sequence folder of its own.

    subsample_sequence("SEQ", "SEQ_every4", step=4)          # source frames 0, 4, 8, ...
    subsample_sequence("SEQ", "SEQ_three", frames=[0, 10, 20])
    evenly_spaced_frames(240, 96)                            # 96 of 240 frames, from 0

Frame k of the subset is source frame `frames[k]`. What is per frame is sliced and
renumbered from 0, what is per sequence is copied:

- images/, masks/, normals/ and a synthetic sequence's ground_truth/masks/: the chosen
  frame files, bytes unchanged.
- camera.json: a per-frame "frames" list is sliced (its top-level keys kept); a static
  camera is copied.
- motion.npz and ground_truth/motion.npz: the body model's per-frame arrays (those of
  `motion.SPECS` with N first) are sliced; every other key is copied, dtype kept.
- ground_truth/frames/<part>_NNNNNN.ply: renumbered; the other files of ground_truth/
  (canonical meshes, cloth_skin.npz) are copied.
- sequence.json: `frames`, and `fps` divided by the mean spacing of the chosen frames, so
  the subset plays over the source's time. Its `import` record moves under
  `import.subset.source_import`, next to the source folder and the chosen frames: the
  importers and prepare's scoring read source frame numbers from `import`, which would be
  wrong for the renumbered subset.
- synth.json: copied with a `subset` record of the same kind; its recipe and records
  describe the source's render.
- video.mp4 and prepare_report.json are left out (they hold the source video's frames; a
  result's scene then shows images/), and so is anything else the layout does not name;
  the returned record lists them.

The subset is written into a temporary folder beside `out`, validated, and renamed into
place (`atomic.atomic_dir`); on any error nothing is left and an existing `out` is kept.
"""

from __future__ import annotations

import operator
import os
import re
import shutil
from pathlib import Path

from ..errors import InputError
from . import layout as L
from .atomic import save_npz, write_bytes, write_json
from .checks import validate
from .import_common import IMPORT_KEY, new_sequence
from .motion import SPECS, check_motion, scalar_string

GROUND_TRUTH = "ground_truth"
GT_FRAMES = "frames"
SYNTH_JSON = "synth.json"
SUBSET_KEY = "subset"
_GT_MESH_RE = re.compile(r"^([A-Za-z][A-Za-z0-9-]*)_(\d{6})\.ply$")
_MAX_MESH_BYTES = 1 << 30


def evenly_spaced_frames(total: int, count: int) -> list[int]:
    """`count` frame indices spread over `total` frames: index i is floor(i * total / count),
    so the first frame is 0 and, when `count` divides `total`, every (total / count)-th
    frame is taken (240 -> 24: 0, 10, 20, ...).

    Raises:
        InputError: `count` is not between 1 and `total`.
    """
    if not 1 <= count <= total:
        raise InputError(f"cannot take {count} evenly spaced frames of {total}: choose 1 to "
                         f"{total}")
    return [i * total // count for i in range(count)]


def subsample_sequence(source: str | os.PathLike, out: str | os.PathLike, *,
                       step: int | None = None, frames=None, overwrite: bool = False) -> dict:
    """Write frames of the sequence folder `source` as the new sequence folder `out`.

    Args:
        source: a valid sequence folder (validated first).
        out: the folder to write; must not exist unless `overwrite` (then it is replaced
            only once the subset is complete, and only if d3human wrote it).
        step: take every `step`-th frame from frame 0 (an integer >= 1), or
        frames: the source frame indices to take, strictly increasing (exactly one of
            `step` and `frames`).
    Returns:
        the subset record written to sequence.json (`source`, `frames`, `fps`) plus
        `left_out`: the source entries not carried over, relative to `source`.
    Raises:
        InputError naming `source`: invalid source, bad step, a frame index out of range,
            repeated or out of order, ground truth missing for a chosen frame; naming `out`:
            it exists without `overwrite`, is not d3human's to replace, or is (inside) the
            source.
    """
    src, out = Path(source), Path(out)
    validate(src).raise_for_errors()
    meta = L.read_json(src / L.SEQUENCE_JSON, "sequence description")
    chosen = _chosen_frames(src, int(meta["frames"]), step, frames)
    _check_apart(src, out)
    fps = _subset_fps(float(meta["fps"]), chosen)
    record = {"source": str(src.resolve()), "frames": chosen, "fps": fps}
    left_out: list[str] = []
    with new_sequence(out, overwrite) as tmp:
        _write_sequence_json(tmp, meta, record)
        for folder in L.FRAME_FOLDERS:
            if (src / folder).is_dir():
                _copy_frame_files(src / folder, tmp / folder, chosen, "frame file")
        _write_camera(src, tmp, chosen)
        _write_motion(src / L.MOTION_NPZ, tmp / L.MOTION_NPZ, chosen)
        if (src / SYNTH_JSON).is_file():
            synth = L.read_json(src / SYNTH_JSON, "synthetic sequence record")
            if not isinstance(synth, dict):
                raise InputError(f"{src / SYNTH_JSON}: must hold a JSON object")
            write_json(tmp / SYNTH_JSON, {**synth, SUBSET_KEY: record})
        if (src / GROUND_TRUTH).is_dir():
            left_out += _write_ground_truth(src, tmp, chosen)
        left_out += _left_out(src, set(L.FRAME_FOLDERS) | {
            L.SEQUENCE_JSON, L.CAMERA_JSON, L.MOTION_NPZ, SYNTH_JSON, GROUND_TRUTH})
        report = validate(tmp)
        if not report.ok:
            raise InputError(f"{out}: the subset of {src} does not validate: "
                             + "; ".join(f"{p.file}: {p.message}" for p in report.errors))
    return {**record, "left_out": sorted(left_out)}


def _chosen_frames(src: Path, n_frames: int, step, frames) -> list[int]:
    if (step is None) == (frames is None):
        raise InputError(f"{src}: give either a step or a list of frames to keep")
    if step is not None:
        if isinstance(step, bool) or not _is_integer(step) or operator.index(step) < 1:
            raise InputError(f"{src}: step must be a whole number of 1 or more, got {step!r}")
        return list(range(0, n_frames, operator.index(step)))
    chosen = list(frames)
    if not chosen:
        raise InputError(f"{src}: no frames chosen")
    for index in chosen:
        if isinstance(index, bool) or not _is_integer(index):
            raise InputError(f"{src}: frame {index!r} is not a frame index")
        if not 0 <= index < n_frames:
            raise InputError(f"{src}: frame {index} is out of range 0..{n_frames - 1} "
                             f"({n_frames} frames)")
    chosen = [operator.index(i) for i in chosen]
    for a, b in zip(chosen, chosen[1:]):
        if b <= a:
            raise InputError(f"{src}: frames must be strictly increasing ({a} then {b})")
    return chosen


def _is_integer(value) -> bool:
    try:
        operator.index(value)
    except TypeError:
        return False
    return True


def _check_apart(src: Path, out: Path) -> None:
    # atomic_dir with overwrite would move the source aside and delete it.
    a, b = src.resolve(), out.resolve()
    if a == b or a in b.parents or b in a.parents:
        raise InputError(f"{out}: the subset must be written outside the source {src}")


def _subset_fps(fps: float, chosen: list[int]) -> float:
    if len(chosen) < 2:
        return fps
    return round(fps * (len(chosen) - 1) / (chosen[-1] - chosen[0]), 6)


def _write_sequence_json(tmp: Path, meta: dict, record: dict) -> None:
    subset = dict(record)
    if meta.get(IMPORT_KEY) is not None:
        subset["source_import"] = meta[IMPORT_KEY]
    write_json(tmp / L.SEQUENCE_JSON, {**meta, "frames": len(record["frames"]),
                                       "fps": record["fps"], IMPORT_KEY: {SUBSET_KEY: subset}})


def _copy_frame_files(folder: Path, dest: Path, chosen: list[int], what: str) -> None:
    """dest/NNNNNN.png = folder/<chosen[N]>.png, read as regular files only."""
    frames = L.list_frames(folder).frames
    dest.mkdir(parents=True, exist_ok=True)
    for new, old in enumerate(chosen):
        path = frames.get(old, folder / L.frame_name(old))
        data = L.read_regular_file(path, what, L.MAX_IMAGE_BYTES)
        (dest / L.frame_name(new)).write_bytes(data)


def _write_camera(src: Path, tmp: Path, chosen: list[int]) -> None:
    path = src / L.CAMERA_JSON
    camera = L.read_json(path, "camera file")
    if isinstance(camera, dict) and "frames" in camera:
        write_json(tmp / L.CAMERA_JSON, {**camera, "frames": [camera["frames"][i]
                                                              for i in chosen]})
    else:
        write_bytes(tmp / L.CAMERA_JSON, L.read_regular_file(path, "camera file",
                                                             L.MAX_JSON_BYTES))


def _write_motion(path: Path, dest: Path, chosen: list[int]) -> None:
    """The per-frame arrays of the body model's keys sliced, every other key copied."""
    arrays = L.load_npz(path)
    model = scalar_string(arrays["body_model"]) if "body_model" in arrays else None
    n_frames, per_frame = None, []
    if model in SPECS:
        per_frame = [k for k, spec in SPECS[model].items() if spec[0] == "N" and k in arrays]
        n_frames = len(arrays[per_frame[0]]) if per_frame else None
    errors, _ = check_motion(arrays, n_frames)
    if errors:
        raise InputError(f"{path}: {'; '.join(errors)}")
    if chosen[-1] >= n_frames:
        raise InputError(f"{path}: {n_frames} frames of motion, frame {chosen[-1]} chosen")
    save_npz(dest, **{k: a[chosen] if k in per_frame else a for k, a in arrays.items()})


def _write_ground_truth(src: Path, tmp: Path, chosen: list[int]) -> list[str]:
    gt, dest = src / GROUND_TRUTH, tmp / GROUND_TRUTH
    dest.mkdir()
    left_out = []
    for entry in sorted(gt.iterdir(), key=lambda p: p.name):
        if entry.name.startswith("."):
            continue
        if entry.name == L.MASKS and entry.is_dir():
            _copy_frame_files(entry, dest / L.MASKS, chosen, "ground-truth mask")
        elif entry.name == GT_FRAMES and entry.is_dir():
            left_out += _copy_gt_meshes(src, entry, dest / GT_FRAMES, chosen)
        elif entry.name == L.MOTION_NPZ:
            _write_motion(entry, dest / L.MOTION_NPZ, chosen)
        elif entry.is_file():
            shutil.copyfile(entry, dest / entry.name)
        else:
            left_out.append(str(entry.relative_to(src)))
    return left_out


def _copy_gt_meshes(src: Path, folder: Path, dest: Path, chosen: list[int]) -> list[str]:
    """<part>_NNNNNN.ply of every part renumbered; other entries are returned unread."""
    parts, left_out = set(), []
    for entry in sorted(folder.iterdir(), key=lambda p: p.name):
        match = _GT_MESH_RE.match(entry.name)
        if match:
            parts.add(match.group(1))
        elif not entry.name.startswith("."):
            left_out.append(str(entry.relative_to(src)))
    dest.mkdir()
    for part in sorted(parts):
        for new, old in enumerate(chosen):
            data = L.read_regular_file(folder / f"{part}_{old:06d}.ply",
                                       "ground-truth mesh", _MAX_MESH_BYTES)
            (dest / f"{part}_{new:06d}.ply").write_bytes(data)
    return left_out


def _left_out(src: Path, carried: set[str]) -> list[str]:
    return [entry.name for entry in sorted(src.iterdir(), key=lambda p: p.name)
            if not entry.name.startswith(".") and entry.name not in carried]


__all__ = ["evenly_spaced_frames", "subsample_sequence"]
