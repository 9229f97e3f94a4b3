"""Import a subject in the layout of the authors' release (USTC3DV/D3Human-code data):

    SRC/images/*.png                      RGB frames
    SRC/all/, all_cloth_mask/, all_body_mask/   binary full / clothing / body masks (SAM2)
    SRC/normal/*.png                      Sapiens normals (optional)
    SRC/key.list                          optional: first and last frame used (inclusive)
    SRC/smplx/merged_smplx.npz            ExAvatar SMPL-X fit, per frame: root_pose, body_pose,
                                          jaw_pose, leye_pose, reye_pose, lhand_pose, rhand_pose,
                                          expr, trans
    SRC/smplx/smplx_optimized/shape_param.json   betas (1, 100) (or 'betas'/'shape' in the npz)
    SRC/smplx/cameras.npz                 intrinsic (3x3 or 4x4), extrinsic (world -> camera,
                                          OpenCV, 4x4 or 3x4), height, width

Conversion is exact: K stays floating point (their loader floors it to integers) and is
scaled only when our images differ in size from `height`/`width`; world_to_camera is their
extrinsic; the SMPL-X parameters keep their world frame (their camera frame when the
extrinsic is the identity). Their normals are compared against world normals with y and z
negated, i.e. they are stored with OpenGL camera axes; we convert them to OpenCV axes.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import layout as L
from .atomic import save_npz, write_json
from .cameras import camera_json, check_intrinsics, check_rigid, scale_intrinsics
from .import_common import (FrameRange, check_aspect, fit_long_side, new_sequence,
                            sequence_meta, read_rgb, write_normal_frames, write_rgb)
from .masks_import import write_label_frames
from .motion import GENDERS, check_motion
from .pixels import OPENGL_TO_OPENCV, resize_rgb

# their per-frame key -> (our key, values per frame)
SMPLX_KEYS = {"root_pose": ("global_orient", 3), "body_pose": ("body_pose", 63),
              "jaw_pose": ("jaw_pose", 3), "leye_pose": ("leye_pose", 3),
              "reye_pose": ("reye_pose", 3), "lhand_pose": ("left_hand_pose", 45),
              "rhand_pose": ("right_hand_pose", 45), "expr": ("expression", None),
              "trans": ("transl", 3)}
# ExAvatar's per-subject refinements of the SMPL-X template; kept under these names so a
# backend that understands them can use them (the contract's readers ignore extra keys).
EXAVATAR_OFFSETS = ("face_offset", "joint_offset", "locator_offset")
MASK_DIRS = ("all", "all_cloth_mask", "all_body_mask")


def _key_list(src: Path) -> FrameRange | None:
    path = src / "key.list"
    if not path.is_file():
        return None
    try:
        values = [int(line) for line in path.read_text("utf-8").split() if line.strip()]
    except (ValueError, UnicodeDecodeError, OSError):
        raise InputError(f"{path}: must hold two frame numbers, first and last") from None
    if len(values) < 2 or values[0] < 0 or values[1] < values[0]:
        raise InputError(f"{path}: must hold two frame numbers, first <= last")
    return FrameRange(values[0], values[1] + 1, 1)


def _per_frame(arrays: dict, key: str, dim: int | None, path: Path) -> np.ndarray:
    if key not in arrays:
        raise InputError(f"{path}: missing per-frame array {key!r}")
    array = arrays[key]
    if array.dtype.kind not in "fiu" or array.ndim < 1 or array.shape[0] < 1:
        raise InputError(f"{path}: {key!r} must be a numeric per-frame array, "
                         f"got {array.dtype} {array.shape}")
    flat = array.reshape(array.shape[0], -1)  # (N, 21, 3) -> (N, 63)
    if dim is not None and flat.shape[1] != dim:
        raise InputError(f"{path}: {key!r} has {flat.shape[1]} values per frame, "
                         f"expected {dim}")
    return flat.astype(np.float32)


def _betas(src: Path, arrays: dict) -> np.ndarray:
    for key in ("betas", "shape", "shape_param"):
        if key in arrays and arrays[key].dtype.kind in "fiu":
            return arrays[key].reshape(-1).astype(np.float32)
    path = src / "smplx" / "smplx_optimized" / "shape_param.json"
    try:
        betas = np.array(L.read_json(path, "SMPL-X shape parameters"), dtype=np.float32)
    except (ValueError, TypeError, OverflowError):
        raise InputError(f"{path}: must hold a list of numbers") from None
    return betas.reshape(-1)


def _offsets(src: Path) -> dict[str, np.ndarray]:
    out = {}
    for name in EXAVATAR_OFFSETS:
        path = src / "smplx" / "smplx_optimized" / f"{name}.json"
        if path.is_file():
            try:
                out[f"exavatar_{name}"] = np.array(L.read_json(path), dtype=np.float32)
            except (ValueError, TypeError, OverflowError):
                raise InputError(f"{path}: must hold nested lists of numbers") from None
    return out


def _same_count(folder: Path, n_images: int, chosen: list[int], what: str) -> list[Path]:
    files = L.list_source_images(folder, what)
    if len(files) != n_images:
        raise InputError(f"{folder}: {len(files)} {what} for {n_images} images")
    return [files[i] for i in chosen]


def read_release_camera(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """cameras.npz -> K (3, 3) float64, world_to_camera (4, 4) float64, (width, height)."""
    cams = L.load_npz(path)
    for key in ("intrinsic", "extrinsic", "height", "width"):
        if key not in cams or cams[key].dtype.kind not in "fiu":
            raise InputError(f"{path}: missing numeric array {key!r}")
    K = cams["intrinsic"].astype(np.float64)
    if K.shape not in ((3, 3), (4, 4)):
        raise InputError(f"{path}: 'intrinsic' has shape {K.shape}, expected 3x3 or 4x4")
    K = K[:3, :3].copy()
    T = cams["extrinsic"].astype(np.float64)
    if T.shape == (3, 4):
        T = np.vstack([T, [0.0, 0.0, 0.0, 1.0]])
    if T.shape != (4, 4):
        raise InputError(f"{path}: 'extrinsic' has shape {T.shape}, expected 4x4 or 3x4")
    try:
        size = (int(cams["width"].reshape(-1)[0]), int(cams["height"].reshape(-1)[0]))
    except (IndexError, ValueError, OverflowError):
        raise InputError(f"{path}: 'width'/'height' must be numbers") from None
    problems = check_intrinsics(K, *size) + check_rigid(T, "extrinsic")
    if problems:
        raise InputError(f"{path}: {'; '.join(problems)}")
    return K, T, size


def import_release(src: str | os.PathLike, out: str | os.PathLike, *,
                   frames: FrameRange | None = None, resolution: int | None = None,
                   fps: float = 30.0, gender: str | None = None,
                   normal_axes: str = "opengl", overwrite: bool = False) -> Path:
    """Convert one subject of the authors' release into a new sequence folder.

    Args:
        frames: source frames to take; default key.list's range when present, else all.
        resolution: longer side of the output images (K scaled accordingly).
        fps: their data carries no frame rate.
        gender: SMPL-X model gender; default from the folder name as the authors do
            ("female-3-casual" -> female), else neutral.
        normal_axes: camera axes their normal maps use ("opengl" as their loss implies).
    Returns the sequence folder; on any error nothing is written.
    """
    src = Path(src)
    if normal_axes not in ("opencv", "opengl"):
        raise InputError(f"normal axes must be opencv or opengl, got {normal_axes!r}")
    if not (src / "smplx" / "merged_smplx.npz").is_file():
        raise InputError(f"{src}: not the authors' layout (no smplx/merged_smplx.npz)")
    npz_path = src / "smplx" / "merged_smplx.npz"
    arrays = L.load_npz(npz_path)
    motion = {ours: _per_frame(arrays, theirs, dim, npz_path)
              for theirs, (ours, dim) in SMPLX_KEYS.items()}
    lengths = {v.shape[0] for v in motion.values()}
    if len(lengths) != 1:
        raise InputError(f"{npz_path}: per-frame arrays disagree on the frame count")
    images = L.list_source_images(src / "images")
    if lengths != {len(images)}:
        raise InputError(f"{npz_path}: {lengths.pop()} frames of SMPL-X parameters for "
                         f"{len(images)} images in {src / 'images'}")
    chosen = (frames or _key_list(src) or FrameRange()).indices(len(images))
    if not chosen:
        raise InputError(f"{src}: the frame range selects no frames")

    K, T, cam_size = read_release_camera(src / "smplx" / "cameras.npz")
    first = L.read_image(images[chosen[0]])
    src_size = (first.shape[1], first.shape[0])
    check_aspect(cam_size, src_size, src / "smplx" / "cameras.npz")
    size = fit_long_side(src_size, resolution)
    K = scale_intrinsics(K, cam_size, size)

    gender = gender or next((g for g in GENDERS if src.name.lower().startswith(g + "-")),
                            "neutral")
    if gender not in GENDERS:
        raise InputError(f"gender {gender!r} must be one of {', '.join(GENDERS)}")
    motion = {k: v[chosen] for k, v in motion.items()}
    motion.update(body_model=np.array("smplx"), gender=np.array(gender),
                  betas=_betas(src, arrays), **_offsets(src))
    errors, _ = check_motion(motion, len(chosen), "smplx")
    if errors:
        raise InputError(f"{npz_path}: " + "; ".join(errors))

    masks = [src / d for d in MASK_DIRS]
    normals = src / "normal"
    with new_sequence(Path(out), overwrite) as tmp:
        (tmp / L.IMAGES).mkdir()
        for index, i in enumerate(chosen):
            rgb = read_rgb(images[i])
            if (rgb.shape[1], rgb.shape[0]) != src_size:
                raise InputError(f"{images[i]}: is {rgb.shape[1]}x{rgb.shape[0]}, "
                                 f"expected {src_size[0]}x{src_size[1]}")
            write_rgb(tmp / L.IMAGES / L.frame_name(index), resize_rgb(rgb, size))
        if all(d.is_dir() for d in masks):
            full, cloth, body = (_same_count(d, len(images), chosen, "masks") for d in masks)
            (tmp / L.MASKS).mkdir()
            write_label_frames(tmp / L.MASKS, full, cloth, body, size)
        if normals.is_dir():
            files = _same_count(normals, len(images), chosen, "normal maps")
            rotation = OPENGL_TO_OPENCV if normal_axes == "opengl" else np.eye(3)
            (tmp / L.NORMALS).mkdir()
            write_normal_frames(tmp / L.NORMALS, files,
                                np.broadcast_to(rotation, (len(chosen), 3, 3)), size)
        write_json(tmp / L.CAMERA_JSON, camera_json(K, T))
        save_npz(tmp / L.MOTION_NPZ, **motion)
        write_json(tmp / L.SEQUENCE_JSON, sequence_meta(
            fps, size, len(chosen), "smplx",
            {"source": src.name, "kind": "d3human-release", "source_size": list(src_size),
             "source_frames": {"start": chosen[0], "stop": chosen[-1] + 1,
                               "step": chosen[1] - chosen[0] if len(chosen) > 1 else 1},
             "camera": {"kind": "release", "source_size": list(cam_size)},
             "normals": {"axes": normal_axes} if normals.is_dir() else None}))
    return Path(out)
