"""Names, numbering and safe readers shared by the sequence loader, validator and importers.

Everything here treats its input as coming from a stranger: readers raise `InputError`
naming the file and what is wrong, never a bare exception from numpy, OpenCV or json.
"""

from __future__ import annotations

import json
import os
import re
import stat
from typing import NamedTuple
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from .image_header import HeaderError, image_header
from .npz import read_npz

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
# Image files larger than this are refused unread (an uncompressed 16-bit RGBA frame at
# MAX_PIXELS is 512 MB).
MAX_IMAGE_BYTES = 1 << 30


def frame_name(index: int) -> str:
    """File name of frame `index` in every frame folder: 000000.png, 000001.png, ..."""
    return f"{index:0{FRAME_DIGITS}d}.png"


class FrameListing(NamedTuple):
    """A frame folder split by `list_frames`."""

    frames: dict[int, Path]  # frame index -> path, regular files named exactly NNNNNN.png
    strays: list[Path]  # every other entry (hidden ones excluded), sorted
    irregular: dict[int, Path]  # named like a frame but not a regular file (never opened)


def non_regular_kind(path: Path) -> str | None:
    """None for a regular file (or a link to one), else what `path` is, for a message."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "a broken symbolic link" if os.path.islink(path) else "missing"
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def list_frames(folder: Path) -> FrameListing:
    """Split a frame folder into numbered frames and stray entries (nothing is opened)."""
    listing = FrameListing({}, [], {})
    with os.scandir(folder) as entries:
        found = sorted(entries, key=lambda e: e.name)
    for entry in found:
        if entry.name.startswith("."):
            continue
        path = Path(entry.path)
        match = _FRAME_RE.match(entry.name)
        if not match:
            listing.strays.append(path)
        elif _is_regular(entry):
            listing.frames[int(match.group(1))] = path
        else:
            listing.irregular[int(match.group(1))] = path
    return listing


def _is_regular(entry: os.DirEntry) -> bool:
    try:
        return entry.is_file()  # follows a symbolic link, as opening would
    except OSError:
        return False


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
             if not p.name.startswith(".") and p.suffix.lower() in IMAGE_SUFFIXES]
    for path in files:
        kind = non_regular_kind(path)
        if kind:
            raise InputError(f"{path}: is {kind}, not an image file")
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


def read_regular_file(path: Path, what: str, limit: int, count: int | None = None) -> bytes:
    """The bytes of a regular file (the first `count` of them when given).

    FIFOs, devices, sockets and folders are refused without being opened for reading: a
    FIFO named like a frame would block forever.
    Raises:
        InputError: missing, not a regular file, larger than `limit` bytes, or unreadable.
    """
    path = Path(path)
    kind = non_regular_kind(path)
    if kind == "missing":
        raise InputError(f"{path}: {what} not found")
    if kind == "a folder":
        raise InputError(f"{path}: expected a {what}, found a folder")
    if kind and kind.startswith("unreadable"):
        raise InputError(f"{path}: cannot read {what} {kind[len('unreadable '):]}")
    if kind:
        raise InputError(f"{path}: {what} is {kind}, not a regular file")
    try:
        # O_NONBLOCK: should the path be swapped for a FIFO after the check, open returns.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    with open(fd, "rb") as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"{path}: {what} is not a regular file")
        if info.st_size > limit:
            raise InputError(f"{path}: {what} is larger than {limit >> 20} MB")
        try:
            data = fh.read(limit + 1 if count is None else count)
        except OSError as exc:
            raise InputError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise InputError(f"{path}: {what} is larger than {limit >> 20} MB")
    return data


def read_json(path: Path, what: str = "JSON file"):
    """Parse a small JSON file. Raises InputError on a missing, huge or malformed file."""
    path = Path(path)
    raw = read_regular_file(path, what, MAX_JSON_BYTES)
    try:
        return json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as exc:  # JSONDecodeError and UnicodeDecodeError
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """Load every array of an .npz without pickle, bounded in size (`npz.read_npz`).

    Raises:
        InputError: missing, non-regular, corrupt or oversized archive, or one holding
            object (pickled) arrays.
    """
    path = Path(path)
    read_regular_file(path, "file", 1 << 62, count=4)  # its missing/FIFO/device messages
    return read_npz(path)


def read_image(path: Path, what: str = "image") -> np.ndarray:
    """Decode an image file exactly as stored (bit depth and channels kept).

    Returns:
        (H, W) or (H, W, C) uint8/uint16 array; colour channels in OpenCV's BGR(A) order.
    Raises:
        InputError: the file is missing or not a regular file, its real format (read from
            its first bytes, whatever its name) is not one of image_header.ACCEPTED, its
            header declares more than MAX_PIXELS, or it does not decode.
    """
    path = Path(path)
    # Bytes + imdecode instead of cv2.imread: works with non-ASCII paths on Windows, and
    # the header is checked before any decoder sees the file.
    data = read_regular_file(path, what, MAX_IMAGE_BYTES)
    try:
        header = image_header(data)
    except HeaderError as exc:
        raise InputError(f"{path}: {what} does not decode: {exc}") from None
    if header.buffer_pixels > MAX_PIXELS:
        tiles = (f" in tiles of {header.buffer_pixels} pixels"
                 if header.buffer_pixels > header.width * header.height else "")
        raise InputError(f"{path}: {what} ({header.format}) claims {header.width}x"
                         f"{header.height} pixels{tiles}, more than the {MAX_PIXELS >> 20} MP "
                         "accepted")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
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


def write_rgb_png(path, rgb: np.ndarray) -> None:
    """(H, W, 3) uint8 RGB as a PNG at `path`, written atomically (temp file, rename):
    for single files such as textures and previews."""
    from .atomic import write_bytes

    write_bytes(path, encode_png(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), str(path)))
