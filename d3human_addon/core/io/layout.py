"""Names, numbering and safe readers shared by the sequence loader, validator and importers.

Everything here treats its input as coming from a stranger: readers raise `InputError`
naming the file and what is wrong, never a bare exception from numpy, OpenCV or json.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError

FORMAT = "d3human-sequence"
VERSION = 1
BODY_MODELS = ("anny", "smpl", "smplx")

# Label map values (DESIGN.md section 3).
LABEL_BACKGROUND = 0
LABEL_BODY = 1
LABEL_CLOTH = 2
LABELS = (LABEL_BACKGROUND, LABEL_BODY, LABEL_CLOTH)

SEQUENCE_JSON = "sequence.json"
CAMERA_JSON = "camera.json"
MOTION_NPZ = "motion.npz"
IMAGES = "images"
MASKS = "masks"
NORMALS = "normals"
FRAME_FOLDERS = (IMAGES, MASKS, NORMALS)

FRAME_DIGITS = 6
_FRAME_RE = re.compile(r"^(\d{6})\.png$")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")

# Small metadata files larger than this are refused rather than parsed (a camera.json with
# per-frame matrices for 100k frames is ~30 MB).
MAX_JSON_BYTES = 64 * 1024 * 1024
# Refuse to decode frames above this (a 16-byte PNG header can ask for gigabytes).
MAX_PIXELS = 8192 * 8192
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def frame_name(index: int) -> str:
    """File name of frame `index` in every frame folder: 000000.png, 000001.png, ..."""
    return f"{index:0{FRAME_DIGITS}d}.png"


def list_frames(folder: Path) -> tuple[dict[int, Path], list[Path]]:
    """Split a frame folder into numbered frames and stray entries.

    Returns:
        frames: frame index -> path, for entries named exactly `NNNNNN.png`.
        strays: every other entry (hidden files excluded), sorted.
    """
    frames: dict[int, Path] = {}
    strays: list[Path] = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue
        match = _FRAME_RE.match(entry.name)
        if match:
            frames[int(match.group(1))] = entry
        else:
            strays.append(entry)
    return frames, strays


def _natural_key(path: Path):
    # "frame10" after "frame9": split digits out and compare them as numbers.
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def list_source_images(folder: Path, what: str = "images") -> list[Path]:
    """Image files of a source folder in natural order (frame2 before frame10).

    Raises:
        InputError: the folder does not exist or holds no image files.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: {what} folder not found")
    files = [p for p in folder.iterdir()
             if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES]
    if not files:
        raise InputError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)}) in {what} folder")
    return sorted(files, key=_natural_key)


def resolve_inside(root: str | os.PathLike, relative: str) -> Path:
    """Resolve a path read from a file so that it stays inside `root`.

    Raises:
        InputError: `relative` is absolute or escapes `root` (through `..` or a symlink).
    """
    root_resolved = Path(root).resolve()
    if not isinstance(relative, str) or not relative or os.path.isabs(relative):
        raise InputError(f"{root}: path {relative!r} must be relative to the folder")
    candidate = (root_resolved / relative).resolve()
    if candidate != root_resolved and root_resolved not in candidate.parents:
        raise InputError(f"{root}: path {relative!r} points outside the folder")
    return candidate


def read_json(path: Path, what: str = "JSON file"):
    """Parse a small JSON file. Raises InputError on a missing, huge or malformed file."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_JSON_BYTES:
            raise InputError(f"{path}: {what} is larger than {MAX_JSON_BYTES >> 20} MB")
        with open(path, "rb") as fh:
            return json.loads(fh.read().decode("utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: expected a {what}, found a folder") from None
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """Load every array of an .npz without pickle.

    Raises:
        InputError: missing or corrupt archive, or one holding object (pickled) arrays.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    # Check the zip signature first: np.load would try to unpickle anything else.
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):
        what = "a single .npy array" if magic.startswith(b"\x93NUM") else "not a zip archive"
        raise InputError(f"{path}: not a readable .npz archive ({what})")
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError, RuntimeError) as exc:
        raise InputError(f"{path}: not a readable .npz archive ({exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise InputError(f"{path}: not a readable .npz archive")
    arrays: dict[str, np.ndarray] = {}
    with data:
        for key in data.files:
            try:
                arrays[key] = data[key]
            except ValueError as exc:
                if "allow_pickle" in str(exc):
                    raise InputError(f"{path}: array {key!r} holds Python objects; only "
                                     "plain numeric and string arrays are accepted "
                                     "(pickled data is refused for safety)") from None
                raise InputError(f"{path}: array {key!r} is unreadable ({exc})") from None
            except (OSError, EOFError, zipfile.BadZipFile, KeyError, RuntimeError) as exc:
                raise InputError(f"{path}: array {key!r} is unreadable ({exc})") from None
    return arrays


def read_image(path: Path, what: str = "image") -> np.ndarray:
    """Decode an image file exactly as stored (bit depth and channels kept).

    Returns:
        (H, W) or (H, W, C) uint8/uint16 array; colour channels in OpenCV's BGR(A) order.
    Raises:
        InputError: the file is missing, is a folder, or does not decode.
    """
    path = Path(path)
    try:
        # np.fromfile + imdecode instead of cv2.imread: works with non-ASCII paths on Windows.
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except (IsADirectoryError, PermissionError, OSError) as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    if data[:8].tobytes() == _PNG_SIGNATURE and data[12:16].tobytes() == b"IHDR":
        width, height = (int.from_bytes(data[i:i + 4].tobytes(), "big") for i in (16, 20))
        if width * height > MAX_PIXELS:
            raise InputError(f"{path}: {what} claims {width}x{height} pixels, more than the "
                             f"{MAX_PIXELS >> 20} MP accepted")
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise InputError(f"{path}: {what} does not decode (empty, truncated or not an image)")
    return image


def encode_png(image: np.ndarray, path_hint: str = "image") -> bytes:
    """PNG bytes of a (H, W) or (H, W, 3) uint8/uint16 array (colour in BGR order)."""
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise InputError(f"{path_hint}: PNG encoding failed")
    return buf.tobytes()


def write_png(path: Path, image: np.ndarray) -> None:
    """Write a PNG directly; callers write into a temporary folder that is renamed later."""
    Path(path).write_bytes(encode_png(image, str(path)))
