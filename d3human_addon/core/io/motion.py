"""motion.npz: the keys and shapes each body model needs, checked without loading the model.

The anny model is slow to load, so nothing here imports it: bone order is checked on
load by the body backend, this module checks shapes, dtypes and values.
"""

from __future__ import annotations

import numpy as np

from .layout import BODY_MODELS

ANNY_BONES = 104
ANNY_PHENOTYPE = 6
GENDERS = ("neutral", "male", "female")
RIGID_TOLERANCE = 1e-3  # float32 pose matrices, composed by other tools

# Per body model: key -> shape, where "N" is the frame count and "*" any positive size
# (the same "*" is not required to agree between keys).
SPECS: dict[str, dict[str, tuple]] = {
    "anny": {"bone_labels": (ANNY_BONES,), "phenotype": (ANNY_PHENOTYPE,),
             "pose": ("N", ANNY_BONES, 4, 4)},
    "smpl": {"betas": ("*",), "poses": ("N", 72), "trans": ("N", 3)},
    "smplx": {"betas": ("*",), "global_orient": ("N", 3), "body_pose": ("N", 63),
              "jaw_pose": ("N", 3), "leye_pose": ("N", 3), "reye_pose": ("N", 3),
              "left_hand_pose": ("N", 45), "right_hand_pose": ("N", 45),
              "expression": ("N", "*"), "transl": ("N", 3)},
}
STRING_KEYS = {"bone_labels"}


def _shape_text(spec: tuple, n_frames: int | None) -> str:
    return "(" + ", ".join(str(n_frames) if d == "N" and n_frames is not None else
                           ("E" if d == "*" else str(d)) for d in spec) + ")"


def _shape_ok(shape: tuple, spec: tuple, n_frames: int | None) -> bool:
    if len(shape) != len(spec):
        return False
    for size, want in zip(shape, spec):
        if want == "N":
            if size < 1 or (n_frames is not None and size != n_frames):
                return False
        elif want == "*":
            if size < 1:
                return False
        elif size != want:
            return False
    return True


def scalar_string(array: np.ndarray) -> str | None:
    """The value of a 0-d (or 1-element) string array, else None."""
    if array.dtype.kind not in "US" or array.size != 1:
        return None
    value = array.reshape(()).item()
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def check_motion(arrays: dict[str, np.ndarray], n_frames: int | None,
                 body_model: str | None = None) -> tuple[list[str], list[str]]:
    """Check motion.npz arrays against the body model's needs.

    Args:
        arrays: key -> array as loaded (allow_pickle=False).
        n_frames: frame count of the sequence, or None when unknown.
        body_model: the sequence's body model, which motion.npz must agree with (or None).
    Returns:
        (errors, warnings): lists of messages, each naming the key.
    """
    errors: list[str] = []
    warnings: list[str] = []
    if "body_model" not in arrays:
        return [f"missing key 'body_model' (one of {', '.join(BODY_MODELS)})"], warnings
    model = scalar_string(arrays["body_model"])
    if model not in BODY_MODELS:
        return [f"'body_model' must be one of {', '.join(BODY_MODELS)}, "
                f"got {model if model is not None else arrays['body_model'].dtype}"], warnings
    if body_model is not None and model != body_model:
        errors.append(f"'body_model' is {model!r} but sequence.json says {body_model!r}")
    if "gender" in arrays:
        gender = scalar_string(arrays["gender"])
        if model == "anny":
            warnings.append("'gender' is ignored by anny (its phenotype carries gender)")
        elif gender not in GENDERS:
            errors.append(f"'gender' must be one of {', '.join(GENDERS)}, got {gender!r}")

    for key, spec in SPECS[model].items():
        if key not in arrays:
            errors.append(f"missing key {key!r} {_shape_text(spec, n_frames)} for {model}")
            continue
        array = arrays[key]
        if not _shape_ok(array.shape, spec, n_frames):
            errors.append(f"{key!r} has shape {array.shape}, expected "
                          f"{_shape_text(spec, n_frames)}")
            continue
        if key in STRING_KEYS:
            if array.dtype.kind not in "US":
                errors.append(f"{key!r} must hold strings, got {array.dtype}")
            elif len(set(array.tolist())) != array.size:
                errors.append(f"{key!r} has repeated names")
            continue
        if array.dtype.kind not in "fiu":
            errors.append(f"{key!r} must be numeric, got {array.dtype}")
            continue
        if array.dtype != np.float32:
            warnings.append(f"{key!r} is {array.dtype}; float32 expected (converted on load)")
        if not np.all(np.isfinite(array)):
            errors.append(f"{key!r} has non-finite values (NaN or inf)")
            continue
        errors.extend(_value_problems(model, key, array))
    return errors, warnings


def _value_problems(model: str, key: str, array: np.ndarray) -> list[str]:
    if model == "anny" and key == "phenotype":
        if array.min() < 0.0 or array.max() > 1.0:
            return ["'phenotype' values must lie in [0, 1]"]
    if model == "anny" and key == "pose":
        return _pose_problems(array.astype(np.float64))
    return []


def _pose_problems(pose: np.ndarray) -> list[str]:
    """Each (4, 4) of anny's pose must be rigid: last row 0001, orthonormal rotation."""
    problems = []
    bottom = np.abs(pose[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    bad_rows = np.argwhere(bottom > RIGID_TOLERANCE)
    if len(bad_rows):
        f, b = bad_rows[0]
        problems.append(f"'pose' has {len(bad_rows)} matrices whose last row is not "
                        f"[0, 0, 0, 1] (first: frame {f}, bone {b})")
    R = pose[..., :3, :3]
    error = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(R)
    bad = np.argwhere((error > RIGID_TOLERANCE) | (det < 0))
    if len(bad):
        f, b = bad[0]
        problems.append(f"'pose' has {len(bad)} matrices that are not rotations + translation "
                        f"(first: frame {f}, bone {b}, max |R^T R - I| = {error[f, b]:.3g}, "
                        f"det = {det[f, b]:.3g})")
    return problems
