"""Importers: outside data -> the sequence folder of DESIGN.md section 3.

New sequences: `import_video` (.mp4/.mov/.avi/... via OpenCV), `import_images` (a folder),
`import_release` (the authors' layout, in release.py). Parts added to an existing sequence:
`import_masks` (three SAM2-style binary folders), `import_labels`, `import_normals`,
`import_camera_json`, `import_motion`. Each one is atomic (see import_common) and checks
what it writes against the sequence's frame count and image size.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from . import layout as L
from .atomic import save_npz, write_json
from .cameras import (DEFAULT_FOV_DEG, camera_json, check_intrinsics, check_rigid,
                      default_world_to_camera, intrinsics_from_fov, parse_camera_json,
                      parse_generic_camera, scale_intrinsics)
from .import_common import (IMPORT_KEY, FrameRange, check_aspect, fit_long_side,
                            new_sequence, note_provenance, open_existing, pick_sources,
                            refuse_existing_file, replace_part, sequence_meta,
                            read_rgb, write_normal_frames, write_rgb)
from .masks_import import find_mask_folders, import_labels, import_masks, write_label_frames
from .motion import SPECS, check_motion, scalar_string
from .pixels import OPENGL_TO_OPENCV, resize_rgb
from .release import import_release

__all__ = ["FrameRange", "import_video", "import_images", "import_release", "import_masks",
           "import_labels", "import_normals", "import_camera_json", "import_motion",
           "find_mask_folders", "write_label_frames", "VIDEO_SUFFIXES", "DEFAULT_FOV_DEG"]

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")
DEFAULT_FPS = 30.0


def _assumed_camera(size: tuple[int, int], fov: float) -> tuple[dict, dict]:
    K = intrinsics_from_fov(size[0], size[1], fov)
    return camera_json(K, default_world_to_camera()), {"kind": "assumed-fov", "fov_deg": fov}


def _write_new(out: Path, frames_rgb, size: tuple[int, int], fps: float, fov: float,
               body_model: str, provenance: dict, overwrite: bool) -> Path:
    """Write images/ + camera.json + sequence.json of a new sequence from (H, W, 3) RGB frames."""
    if body_model not in L.BODY_MODELS:
        raise InputError(f"body model {body_model!r} must be one of {', '.join(L.BODY_MODELS)}")
    with new_sequence(out, overwrite) as tmp:
        (tmp / L.IMAGES).mkdir()
        count = 0
        for rgb in frames_rgb:
            write_rgb(tmp / L.IMAGES / L.frame_name(count), resize_rgb(rgb, size))
            count += 1
        if count == 0:
            raise InputError(f"{provenance.get('source')}: no frames selected")
        camera, camera_note = _assumed_camera(size, fov)
        write_json(tmp / L.CAMERA_JSON, camera)
        provenance["camera"] = camera_note
        write_json(tmp / L.SEQUENCE_JSON, sequence_meta(fps, size, count, body_model, provenance))
    return Path(out)


def import_video(src: str | os.PathLike, out: str | os.PathLike, *,
                 frames: FrameRange | None = None, resolution: int | None = None,
                 fps: float | None = None, fov: float = DEFAULT_FOV_DEG,
                 body_model: str = "anny", overwrite: bool = False) -> Path:
    """Decode a video into a new sequence folder: images/, camera.json, sequence.json.

    Args:
        src: video file readable by OpenCV (.mp4, .mov, .avi, ...).
        out: the sequence folder to create (must not exist unless `overwrite`).
        frames: which source frames (default all); fps becomes source fps / step.
        resolution: longer side of the output in pixels (aspect ratio kept); None keeps it.
        fps: override the frame rate read from the file.
        fov: assumed field of view (degrees, longer side) of the uncalibrated camera.
        body_model: recorded in sequence.json until a motion import sets it.
    Returns the sequence folder. Raises InputError; on failure nothing is written.
    """
    src = Path(src)
    kind = L.non_regular_kind(src)
    if kind:  # a FIFO or device would block the decoder
        raise InputError(f"{src}: video file not found" if kind == "missing"
                         else f"{src}: video is {kind}, not a regular file")
    frames = frames or FrameRange()
    capture = cv2.VideoCapture(str(src))
    try:
        if not capture.isOpened():
            raise InputError(f"{src}: OpenCV cannot open this video "
                             f"(supported: {', '.join(VIDEO_SUFFIXES)} with common codecs)")
        width, height = (int(v) if np.isfinite(v) else 0 for v in (
            capture.get(cv2.CAP_PROP_FRAME_WIDTH), capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if width * height > L.MAX_PIXELS:
            raise InputError(f"{src}: video frames of {width}x{height} pixels, more than the "
                             f"{L.MAX_PIXELS >> 20} MP accepted")
        src_fps = capture.get(cv2.CAP_PROP_FPS)
        src_fps = src_fps if np.isfinite(src_fps) and 0 < src_fps < 1000 else DEFAULT_FPS
        ok, first = capture.read()
        if not ok:
            raise InputError(f"{src}: the video holds no readable frame")
        src_size = (first.shape[1], first.shape[0])
        size = fit_long_side(src_size, resolution)
        used: list[int] = []

        def decoded():
            # grab() every frame but decode (retrieve) only the selected ones: exact frame
            # indices without seeking, which is unreliable for many codecs.
            index, frame = 0, first
            while frames.stop is None or index < frames.stop:
                if index >= frames.start and (index - frames.start) % frames.step == 0:
                    if frame is None:
                        ok, frame = capture.retrieve()
                        if not ok:
                            break
                    used.append(index)
                    yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                index, frame = index + 1, None
                if not capture.grab():
                    break
            # Known only now: the range actually decoded (a stop past the end is clipped).
            provenance["source_frames"] = {"start": frames.start, "step": frames.step,
                                           "stop": used[-1] + 1 if used else frames.start}

        provenance = {"source": src.name, "source_size": list(src_size),
                      "source_fps": src_fps}
        return _write_new(Path(out), decoded(), size,
                          fps or src_fps / frames.step, fov, body_model, provenance, overwrite)
    finally:
        capture.release()


def import_images(src: str | os.PathLike, out: str | os.PathLike, *,
                  frames: FrameRange | None = None, resolution: int | None = None,
                  fps: float | None = None, fov: float = DEFAULT_FOV_DEG,
                  body_model: str = "anny", overwrite: bool = False) -> Path:
    """Copy an image folder (any of .png/.jpg/...; natural name order) into a new sequence.

    Same arguments as `import_video`; fps defaults to 30. Every selected image must have
    the size of the first one. Returns the sequence folder.
    """
    src = Path(src)
    files = L.list_source_images(src)
    frames = frames or FrameRange()
    chosen = [files[i] for i in frames.indices(len(files))]
    if not chosen:
        raise InputError(f"{src}: the frame range selects none of its {len(files)} images")
    first = read_rgb(chosen[0])
    src_size = (first.shape[1], first.shape[0])
    size = fit_long_side(src_size, resolution)

    def decoded():
        for path in chosen:
            rgb = read_rgb(path)
            if (rgb.shape[1], rgb.shape[0]) != src_size:
                raise InputError(f"{path}: is {rgb.shape[1]}x{rgb.shape[0]}, the first image "
                                 f"is {src_size[0]}x{src_size[1]}; all frames need one size")
            yield rgb
    provenance = {"source": src.name, "source_size": list(src_size),
                  "source_frames": frames.as_dict(len(files))}
    return _write_new(Path(out), decoded(), size, fps or DEFAULT_FPS, fov, body_model,
                      provenance, overwrite)


def import_normals(seq: str | os.PathLike, src: str | os.PathLike, *, space: str = "camera",
                   axes: str = "opencv", frames: FrameRange | None = None,
                   overwrite: bool = False) -> Path:
    """Add normals/ from a folder of normal maps (RGB = (n + 1) / 2, 8 or 16 bit).

    Args:
        space: "camera" (per-frame camera space) or "world" (rotated into each frame's
            camera with camera.json's world_to_camera, which must be valid).
        axes: camera axes of camera-space maps: "opencv" (x right, y down, z forward) or
            "opengl" (x right, y up, z backwards; converted).
    Maps are resized to the sequence's size (aspect ratio must agree) and renormalized;
    pixels without a usable normal are written black.
    """
    seq = Path(seq)
    meta, _ = open_existing(seq)
    if space not in ("camera", "world") or axes not in ("opencv", "opengl"):
        raise InputError(f"normal space must be camera|world and axes opencv|opengl, "
                         f"got {space!r} / {axes!r}")
    files = pick_sources(L.list_source_images(Path(src), "normals"), meta, frames,
                         "normal maps", src)
    rotations = np.repeat(np.eye(3)[None], meta["frames"], axis=0)
    if space == "world":
        _, T, static = parse_camera_json(L.read_json(seq / L.CAMERA_JSON, "camera file"))
        bad = [p for t in T for p in check_rigid(t)]
        if bad or (not static and len(T) != meta["frames"]):
            raise InputError(f"{seq / L.CAMERA_JSON}: needed to rotate world-space normals "
                             f"but unusable: {'; '.join(bad) or 'wrong number of cameras'}")
        rotations = np.broadcast_to(T[:, :3, :3], (meta["frames"], 3, 3))
    elif axes == "opengl":
        rotations = np.broadcast_to(OPENGL_TO_OPENCV, (meta["frames"], 3, 3))
    with replace_part(seq, L.NORMALS, overwrite) as tmp:
        write_normal_frames(tmp, files, rotations, (meta["width"], meta["height"]))
    note_provenance(seq, meta, "normals", {"source": Path(src).name, "space": space,
                                           "axes": axes})
    return seq / L.NORMALS


def import_camera_json(seq: str | os.PathLike, src: str | os.PathLike, *,
                       frames: FrameRange | None = None, overwrite: bool = False) -> Path:
    """Write camera.json from a generic camera JSON (see cameras.parse_generic_camera).

    Intrinsics given for another image size ('width'/'height' in the JSON) are scaled to
    the sequence's size. An assumed (field-of-view) camera is replaced without `overwrite`.
    """
    seq, src = Path(seq), Path(src)
    meta, _ = open_existing(seq)
    try:
        entries = parse_generic_camera(L.read_json(src, "camera JSON"))
    except InputError as exc:
        raise InputError(f"{src}: {exc}" if not str(exc).startswith(str(src)) else str(exc)) \
            from None
    if len(entries) > 1:
        entries = pick_sources(entries, meta, frames, "cameras", src)
    size = (meta["width"], meta["height"])
    record = meta.get(IMPORT_KEY) if isinstance(meta.get(IMPORT_KEY), dict) else {}
    resized_from = record.get("source_size")
    Ks, Ts = [], []
    for K, T, k_size in entries:
        if k_size is None and isinstance(resized_from, list) and tuple(resized_from) != size:
            raise InputError(f"{src}: has no 'width'/'height' and the sequence was resized "
                             f"from {resized_from[0]}x{resized_from[1]} to {size[0]}x{size[1]} "
                             "on import; add them to say which image size fx, fy, cx, cy "
                             "refer to")
        if k_size is not None and k_size != size:
            check_aspect(k_size, size, src)
            K = scale_intrinsics(K, k_size, size)
        problems = check_intrinsics(K, *size) + check_rigid(T)
        if problems:
            raise InputError(f"{src}: {'; '.join(problems)}")
        Ks.append(K)
        Ts.append(T)
    camera_note = record.get("camera") if isinstance(record.get("camera"), dict) else {}
    refuse_existing_file(seq / L.CAMERA_JSON, overwrite,
                         replaceable=camera_note.get("kind") == "assumed-fov")
    write_json(seq / L.CAMERA_JSON, camera_json(np.stack(Ks), np.stack(Ts)))
    note_provenance(seq, meta, "camera", {"kind": "camera-json", "source": src.name})
    return seq / L.CAMERA_JSON


def import_motion(seq: str | os.PathLike, src: str | os.PathLike, *,
                  frames: FrameRange | None = None, overwrite: bool = False) -> Path:
    """Copy a motion.npz (keys of DESIGN.md section 3) into the sequence after checking it.

    Per-frame arrays longer than the sequence are cut with `frames` (or the range the
    images were imported with); sequence.json's body_model is set to the motion's.
    """
    seq, src = Path(seq), Path(src)
    meta, _ = open_existing(seq)
    arrays = L.load_npz(src)
    errors, _ = check_motion(arrays, None)
    if errors:
        raise InputError(f"{src}: " + "; ".join(errors))
    model = scalar_string(arrays["body_model"])
    per_frame = [k for k, spec in SPECS[model].items() if spec[0] == "N"]
    lengths = {arrays[k].shape[0] for k in per_frame}
    if len(lengths) != 1:
        raise InputError(f"{src}: per-frame arrays disagree on the frame count: "
                         + ", ".join(f"{k} {arrays[k].shape[0]}" for k in per_frame))
    rows = pick_sources(list(range(lengths.pop())), meta, frames, "motion frames", src)
    out = {k: (v[rows] if k in per_frame else v) for k, v in arrays.items()}
    errors, _ = check_motion(out, meta["frames"])
    if errors:
        raise InputError(f"{src}: " + "; ".join(errors))
    refuse_existing_file(seq / L.MOTION_NPZ, overwrite)
    save_npz(seq / L.MOTION_NPZ, **out)
    note_provenance(seq, meta, "motion", {"source": src.name}, body_model=model)
    return seq / L.MOTION_NPZ
