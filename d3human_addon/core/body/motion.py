"""motion.npz: body-model parameters per frame (DESIGN.md §3), read and written safely.

Every array is float32 except the strings (`body_model`, `gender`: 0-d numpy unicode;
`bone_labels`: (104,) numpy unicode), which are never stored as object arrays, so the file
loads with `allow_pickle=False`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import save_npz
from ..io.npz import read_npz

BODY_MODELS = ("anny", "smpl", "smplx")
STRING_KEYS = ("body_model", "gender", "bone_labels")

# Per body model: key -> (shape pattern, required). "N" = frames, "B"/"E" = any size, ints fixed.
_LAYOUT: dict[str, dict[str, tuple[tuple, bool]]] = {
    "anny": {"bone_labels": ((104,), True), "phenotype": ((6,), True),
             "pose": (("N", 104, 4, 4), True)},
    "smpl": {"betas": (("B",), True), "poses": (("N", 72), True), "trans": (("N", 3), True)},
    "smplx": {"betas": (("B",), True), "global_orient": (("N", 3), True),
              "body_pose": (("N", 63), True), "transl": (("N", 3), True),
              "jaw_pose": (("N", 3), False), "leye_pose": (("N", 3), False),
              "reye_pose": (("N", 3), False), "left_hand_pose": (("N", 45), False),
              "right_hand_pose": (("N", 45), False), "expression": (("N", "E"), False)},
}


def _text(value) -> str:
    arr = np.asarray(value)
    if arr.dtype.kind not in "US" or arr.ndim != 0:
        raise TypeError
    return str(arr)


def validate_motion(motion: Mapping[str, np.ndarray], source: str = "motion.npz") -> int:
    """Check keys, shapes and values of a motion dict; return the frame count N.

    Raises InputError naming `source` and the offending key.
    """
    if "body_model" not in motion:
        raise InputError(f"{source}: missing key 'body_model' (one of {list(BODY_MODELS)})")
    try:
        body_model = _text(motion["body_model"])
    except TypeError:
        raise InputError(f"{source}: 'body_model' must be a string") from None
    if body_model not in _LAYOUT:
        raise InputError(f"{source}: body_model {body_model!r} is not one of {list(BODY_MODELS)}")
    frames = None
    for key, (pattern, required) in _LAYOUT[body_model].items():
        if key not in motion:
            if required:
                raise InputError(f"{source}: missing key {key!r} for body_model {body_model!r}")
            continue
        arr = np.asarray(motion[key])
        if key == "bone_labels":
            if arr.dtype.kind != "U" or arr.shape != pattern:
                raise InputError(f"{source}: 'bone_labels' must be a {pattern} unicode array, "
                                 f"got {arr.dtype} {arr.shape}")
            continue
        if arr.dtype.kind not in "fiu" or arr.ndim != len(pattern):
            raise InputError(f"{source}: {key!r} must be a numeric array of shape "
                             f"{pattern}, got {arr.dtype} {arr.shape}")
        for size, want in zip(arr.shape, pattern):
            if want == "N":
                frames = size if frames is None else frames
                if size != frames or size == 0:
                    raise InputError(f"{source}: {key!r} has {size} frames, expected "
                                     f"{frames} (and at least 1)")
            elif isinstance(want, int) and size != want:
                raise InputError(f"{source}: {key!r} must have shape {pattern}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{source}: {key!r} contains NaN or infinite values")
    if body_model == "anny":
        phen = np.asarray(motion["phenotype"])
        if phen.min() < -1e-6 or phen.max() > 1 + 1e-6:
            raise InputError(f"{source}: 'phenotype' values must lie in [0, 1], got "
                             f"[{phen.min():.3g}, {phen.max():.3g}]")
    if "gender" in motion:
        try:
            _text(motion["gender"])
        except TypeError:
            raise InputError(f"{source}: 'gender' must be a string") from None
    return int(frames)


def load_motion(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a motion.npz.

    Returns:
        dict key -> array: strings as numpy unicode arrays, numbers as float32.
    Raises:
        InputError naming the file when it is missing, not an npz (or a damaged, oversized
        one: see `core.io.npz.read_npz`), holds pickled objects, or does not match DESIGN.md §3.
    """
    path = Path(path)
    motion = read_npz(path, what="motion file")
    validate_motion(motion, str(path))
    for key, value in motion.items():  # keys validate_motion does not know are kept too
        if key not in STRING_KEYS and value.dtype.kind not in "biuf":
            raise InputError(f"{path}: {key!r} must be a numeric array, got {value.dtype}")
    return {k: (v if k in STRING_KEYS else v.astype(np.float32)) for k, v in motion.items()}


def save_motion(path: str | os.PathLike, body_model: str, **arrays) -> None:
    """Validate and write a motion.npz atomically.

    Args:
        body_model: "anny" | "smpl" | "smplx".
        arrays: the keys of DESIGN.md §3 for that model (numpy arrays, torch tensors or lists);
            `bone_labels` may be a list of str, `gender` a str.
    """
    out: dict[str, np.ndarray] = {"body_model": np.asarray(str(body_model), dtype=np.str_)}
    for key, value in arrays.items():
        if hasattr(value, "detach"):
            value = value.detach().cpu().numpy()
        if key in STRING_KEYS:
            out[key] = np.asarray([str(v) for v in value] if key == "bone_labels" else str(value),
                                  dtype=np.str_)
        else:
            out[key] = np.asarray(value, dtype=np.float32)
    validate_motion(out, str(path))
    save_npz(path, **out)
