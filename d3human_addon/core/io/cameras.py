"""camera.json: parsing, plausibility checks, the no-calibration default and resize scaling.

Conventions (DESIGN.md section 6): OpenCV camera axes (x right, y down, z forward), `K` in
pixels with pixel (0, 0) centred at (0, 0) so the image spans -0.5 .. W - 0.5;
`world_to_camera` is a 4x4 rigid transform from the world (Z up, metres) to the camera.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError

# Assumed field of view of an uncalibrated (phone) video, across the longer image side.
# A phone's main camera covers about 65-70 degrees on the long side for stills; video modes
# crop for stabilization, so 60 degrees (about a 31 mm full-frame equivalent) is the
# better guess. Override with `--fov`.
DEFAULT_FOV_DEG = 60.0

# World -> camera rotation of the default camera: level, looking along world +Y
# (the body models face -Y, so the person faces this camera), world Z up = camera -y.
LEVEL_CAMERA_ROTATION = np.array([[1.0, 0.0, 0.0],
                                  [0.0, 0.0, -1.0],
                                  [0.0, 1.0, 0.0]])

RIGID_TOLERANCE = 1e-4


def intrinsics_from_fov(width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG) -> np.ndarray:
    """K for a pinhole camera whose field of view across the longer side is `fov_deg`.

    Square pixels, principal point at the image centre ((W - 1) / 2, (H - 1) / 2).
    Returns (3, 3) float64, pixels.
    """
    if not (0.0 < fov_deg < 180.0) or not math.isfinite(fov_deg):
        raise InputError(f"field of view {fov_deg} must be between 0 and 180 degrees")
    focal = 0.5 * max(width, height) / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[focal, 0.0, (width - 1) / 2.0],
                     [0.0, focal, (height - 1) / 2.0],
                     [0.0, 0.0, 1.0]])


def default_world_to_camera() -> np.ndarray:
    """The level camera at the world origin looking along +Y: (4, 4) float64."""
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = LEVEL_CAMERA_ROTATION
    return world_to_camera


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int],
                     dst_size: tuple[int, int]) -> np.ndarray:
    """K for an image resized from src_size = (W, H) to dst_size = (W', H').

    Matches cv2.resize, which maps pixel centres: u' + 0.5 = (u + 0.5) * W' / W.
    So f' = f * s and c' = (c + 0.5) * s - 0.5 per axis (the half pixel matters).
    Args:
        K: (..., 3, 3) float, pixels.
    Returns:
        (..., 3, 3) float64.
    """
    sx = dst_size[0] / src_size[0]
    sy = dst_size[1] / src_size[1]
    out = np.array(K, dtype=np.float64, copy=True)
    out[..., 0, 0] *= sx
    out[..., 0, 1] *= sx
    out[..., 1, 1] *= sy
    out[..., 0, 2] = (out[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 2] = (out[..., 1, 2] + 0.5) * sy - 0.5
    return out


def as_matrix(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    """Convert a JSON value to a float64 array of `shape`; InputError naming `name` if not."""
    try:
        array = np.array(value, dtype=np.float64)
    except (ValueError, TypeError, OverflowError):
        raise InputError(f"{name} must be a {'x'.join(map(str, shape))} array of numbers") from None
    if array.shape != shape:
        raise InputError(f"{name} has shape {array.shape}, expected {shape}")
    return array


def check_intrinsics(K: np.ndarray, width: int | None, height: int | None) -> list[str]:
    """Problems with a (3, 3) K: non-finite, focal <= 0, bad last row, centre off-image."""
    if not np.all(np.isfinite(K)):
        return ["K has non-finite entries"]
    problems = []
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        problems.append(f"K focal lengths must be positive (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        problems.append("K must have the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if width is not None and height is not None:
        cx, cy = K[0, 2], K[1, 2]
        if not (-0.5 <= cx <= width - 0.5 and -0.5 <= cy <= height - 0.5):
            problems.append(f"K principal point ({cx:g}, {cy:g}) lies outside the "
                            f"{width}x{height} image")
    return problems


def check_rigid(T: np.ndarray, name: str = "world_to_camera") -> list[str]:
    """Problems with a (4, 4) transform that should be rigid (rotation + translation)."""
    if not np.all(np.isfinite(T)):
        return [f"{name} has non-finite entries"]
    problems = []
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=RIGID_TOLERANCE):
        problems.append(f"{name} last row must be [0, 0, 0, 1], got {np.round(T[3], 6).tolist()}")
    R = T[:3, :3]
    error = float(np.abs(R.T @ R - np.eye(3)).max())
    if error > RIGID_TOLERANCE:
        problems.append(f"{name} rotation is not orthonormal (max |R^T R - I| = {error:.3g}; "
                        "scale or shear is not allowed)")
    elif np.linalg.det(R) < 0:
        problems.append(f"{name} rotation is a reflection (det < 0)")
    return problems


def _parse_entry(entry, fallback: dict, where: str) -> tuple[np.ndarray | None,
                                                             np.ndarray | None, list[str]]:
    """K and world_to_camera of one entry (None where missing or malformed), and every
    problem found: a bad K does not hide a bad world_to_camera."""
    if not isinstance(entry, dict):
        return None, None, [f"{where} must be an object with K and world_to_camera"]
    matrices, problems = [], []
    for key, shape in (("K", (3, 3)), ("world_to_camera", (4, 4))):
        value = entry.get(key, fallback.get(key))
        matrix = None
        if value is None:
            problems.append(f"{where} has no {key}")
        else:
            try:
                matrix = as_matrix(value, shape, f"{where}.{key}")
            except InputError as exc:
                problems.append(str(exc))
        matrices.append(matrix)
    return matrices[0], matrices[1], problems


def camera_entries(obj) -> tuple[list[np.ndarray | None], list[np.ndarray | None], bool,
                                 list[str]]:
    """Every entry of a camera.json structure, parsed without stopping at the first problem.

    Returns:
        K: per entry (3, 3) float64 or None where it did not parse; world_to_camera: the
        same with (4, 4); static: bool (a single top-level camera); problems: each message
        names its entry ("frames[3].K has shape ...").
    """
    if not isinstance(obj, dict):
        return [], [], True, ["camera.json must hold a JSON object"]
    if "frames" not in obj:
        K, T, problems = _parse_entry(obj, {}, "camera")
        return [K], [T], True, problems
    frames = obj["frames"]
    if not isinstance(frames, list) or not frames:
        return [], [], False, ["camera.json 'frames' must be a non-empty list"]
    Ks, Ts, problems = [], [], []
    for i, entry in enumerate(frames):
        K, T, found = _parse_entry(entry, obj, f"frames[{i}]")
        Ks.append(K)
        Ts.append(T)
        problems += found
    return Ks, Ts, False, problems


def parse_camera_json(obj) -> tuple[np.ndarray, np.ndarray, bool]:
    """Structure of camera.json -> arrays (values are checked by check_intrinsics/check_rigid).

    Accepts {"K", "world_to_camera"} (static) or {"frames": [{...}, ...]} where each frame
    may omit a key that the top level gives.
    Returns:
        K: (F, 3, 3) float64, world_to_camera: (F, 4, 4) float64, static: bool (F == 1).
    Raises:
        InputError: the structure is wrong (message names the first bad entry and counts
            the others).
    """
    Ks, Ts, static, problems = camera_entries(obj)
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise InputError(problems[0] + more)
    return np.stack(Ks), np.stack(Ts), static


def camera_json(K: np.ndarray, world_to_camera: np.ndarray) -> dict:
    """camera.json object for per-frame K (N, 3, 3) and world_to_camera (N, 4, 4).

    Written static when every frame has the same camera, per frame otherwise.
    """
    K = np.asarray(K, np.float64).reshape(-1, 3, 3)
    T = np.asarray(world_to_camera, np.float64).reshape(-1, 4, 4)
    if len(K) == 1 and len(T) > 1:
        K = np.repeat(K, len(T), axis=0)
    if len(T) == 1 and len(K) > 1:
        T = np.repeat(T, len(K), axis=0)
    if np.all(K == K[0]) and np.all(T == T[0]):
        return {"K": K[0].tolist(), "world_to_camera": T[0].tolist()}
    return {"frames": [{"K": k.tolist(), "world_to_camera": t.tolist()} for k, t in zip(K, T)]}


# OpenGL/Blender camera axes (x right, y up, z backwards) -> OpenCV (x right, y down, z forward).
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def _generic_entry(entry: dict, top: dict, where: str) -> tuple[np.ndarray, np.ndarray,
                                                                 tuple[int, int] | None]:
    def get(key):
        return entry.get(key, top.get(key))

    if get("K") is not None:
        K = as_matrix(get("K"), (3, 3), f"{where}.K")
    else:
        if get("fx") is None:
            raise InputError(f"{where}: needs 'fx' (and 'fy', 'cx', 'cy') or a 3x3 'K'")
        fx = as_matrix(get("fx"), (), f"{where}.fx")
        fy = as_matrix(get("fy") if get("fy") is not None else get("fx"), (), f"{where}.fy")
        if get("cx") is None or get("cy") is None:
            raise InputError(f"{where}: needs the principal point 'cx' and 'cy' (pixels)")
        cx = as_matrix(get("cx"), (), f"{where}.cx")
        cy = as_matrix(get("cy"), (), f"{where}.cy")
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if get("world_to_camera") is not None:
        T = as_matrix(get("world_to_camera"), (4, 4), f"{where}.world_to_camera")
    elif get("camera_to_world") is not None:
        c2w = as_matrix(get("camera_to_world"), (4, 4), f"{where}.camera_to_world")
        problems = check_rigid(c2w, f"{where}.camera_to_world")
        if problems:
            raise InputError("; ".join(problems))
        T = np.linalg.inv(c2w)
    elif get("R") is not None or get("t") is not None:
        T = np.eye(4)
        T[:3, :3] = as_matrix(get("R"), (3, 3), f"{where}.R")
        T[:3, 3] = as_matrix(get("t"), (3,), f"{where}.t")
    else:
        T = default_world_to_camera()
    axes = get("axes") or "opencv"
    if axes not in ("opencv", "opengl"):
        raise InputError(f"{where}.axes must be 'opencv' or 'opengl', got {axes!r}")
    if axes == "opengl":
        T = _GL_TO_CV @ T
    size = None
    if get("width") is not None or get("height") is not None:
        w, h = get("width"), get("height")
        if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (w, h)):
            raise InputError(f"{where}: 'width' and 'height' must both be positive integers")
        size = (w, h)
    return K, T, size


def parse_generic_camera(obj) -> list[tuple[np.ndarray, np.ndarray, tuple[int, int] | None]]:
    """A camera JSON from another tool -> per-entry (K, world_to_camera, intrinsics size).

    Accepted (docs/sequence_folder.md): intrinsics as 'fx', 'fy', 'cx', 'cy' (pixels, OpenCV
    pixel centres) or a 3x3 'K'; optional extrinsics as 'world_to_camera' (4x4),
    'camera_to_world' (4x4) or 'R' (3x3) + 't' (3,), world -> camera; optional 'axes':
    'opencv' (default) or 'opengl' for the camera frame those extrinsics use; optional
    'width'/'height' of the image the intrinsics belong to; optional 'frames': a list of
    per-frame objects whose keys override the top level. Without extrinsics the level
    default camera is used.
    Returns one entry for a static camera, one per frame otherwise.
    """
    if not isinstance(obj, dict):
        raise InputError("camera JSON must hold a JSON object")
    if "frames" in obj:
        frames = obj["frames"]
        if not isinstance(frames, list) or not frames:
            raise InputError("camera JSON 'frames' must be a non-empty list")
        out = []
        for i, entry in enumerate(frames):
            if not isinstance(entry, dict):
                raise InputError(f"frames[{i}] must be a JSON object")
            out.append(_generic_entry(entry, obj, f"frames[{i}]"))
        return out
    return [_generic_entry(obj, {}, "camera")]
