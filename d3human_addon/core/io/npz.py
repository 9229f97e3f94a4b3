"""Reading .npz archives that come from strangers, with sizes checked before numpy allocates.

`read_npz` opens the file as a zip of .npy members (never as a pickle or a bare .npy), reads
each member's .npy header (shape, dtype) from the zip entry without inflating its data, and
refuses, with an InputError naming the file, the member and the reason:
- object (pickled) arrays;
- arrays that would take more than `max_bytes` once loaded, alone or together;
- members whose shape disagrees with the entry's uncompressed size in the zip directory
  (a shape larger than the data would make numpy allocate it first; data larger than the
  shape is padding a zip bomb hides behind);
- members that inflate more than `MAX_INFLATE_RATIO` : 1 beyond `INFLATE_GRACE` (a zip bomb);
- broken archives: truncated, bad CRC, corrupt deflate data, unsupported or encrypted entries.
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ..errors import InputError

try:
    import lzma
    _LZMA_ERRORS: tuple = (lzma.LZMAError,)
except ImportError:  # Python built without lzma: zipfile cannot read such entries either
    _LZMA_ERRORS = ()

# Default cap on what one archive's arrays take in memory, per member and all together. The
# largest model files we read (SMPL-X, float64) hold about 300 MB; a result's detail.npz
# holds 360 kB per frame at 30k vertices, so 4 GiB is ~12,000 frames.
MAX_NPZ_BYTES = 4 << 30
# Deflate reaches ~1000:1 only on constant data; genuine arrays that large are stored
# uncompressed by np.savez. Below the grace size a high ratio is harmless.
MAX_INFLATE_RATIO = 100
INFLATE_GRACE = 64 << 20
# Bytes a writer may leave after an array's data (numpy leaves none).
DATA_SLACK = 4096

_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")  # a member first, or an empty archive
_NPY_MAGIC = b"\x93NUMPY"
_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0,
                   (2, 0): np.lib.format.read_array_header_2_0}
# What reading a broken archive raises: zipfile's own errors and CRC checks, the
# decompressors', short reads (EOFError, numpy's ValueError) and malformed structures.
_BROKEN = (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, KeyError,
           struct.error, NotImplementedError, RuntimeError) + _LZMA_ERRORS


def _size(n: int) -> str:
    if n >= 1 << 30:
        return f"{n / (1 << 30):.1f} GiB"
    if n >= 1 << 20:
        return f"{n / (1 << 20):.1f} MiB"
    return f"{n} bytes"


def _open_archive_file(path: Path, what: str):
    """The file opened for reading once it is known to be a regular file starting like a zip.

    O_NONBLOCK so that a FIFO named like the archive is refused, not waited on.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fh = open(os.open(path, flags), "rb")
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: expected an .npz {what}, found a folder") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    try:
        mode = os.fstat(fh.fileno()).st_mode
        if stat.S_ISDIR(mode):
            raise InputError(f"{path}: expected an .npz {what}, found a folder")
        if not stat.S_ISREG(mode):
            raise InputError(f"{path}: {what} is not a regular file")
        magic = fh.read(len(_NPY_MAGIC))
        if magic[:4] not in _ZIP_MAGIC:
            kind = ("a single .npy array, not a zip of arrays" if magic == _NPY_MAGIC
                    else "not a zip archive")
            raise InputError(f"{path}: not a readable .npz archive ({kind})")
        fh.seek(0)
    except OSError as exc:
        fh.close()
        raise InputError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    except InputError:
        fh.close()
        raise
    return fh


def _members(path: Path, archive: zipfile.ZipFile,
             max_bytes: int) -> list[tuple[str, zipfile.ZipInfo]]:
    """(key, entry) of every array, after the checks the zip directory alone allows."""
    members, seen, total = [], set(), 0
    for info in archive.infolist():
        if info.is_dir():
            continue
        name = info.filename
        if not name.endswith(".npy"):
            raise InputError(f"{path}: member {name!r} is not a .npy array")
        key = name[:-len(".npy")]
        if key in seen:
            raise InputError(f"{path}: array {key!r} appears twice in the archive")
        seen.add(key)
        if info.file_size > max_bytes:
            raise InputError(f"{path}: array {key!r} would take {_size(info.file_size)} once "
                             f"loaded, more than the {_size(max_bytes)} accepted")
        total += info.file_size
        if total > max_bytes:
            raise InputError(f"{path}: the arrays would take more than the {_size(max_bytes)} "
                             "accepted once loaded")
        if (info.file_size > INFLATE_GRACE
                and info.file_size > MAX_INFLATE_RATIO * max(info.compress_size, 1)):
            raise InputError(
                f"{path}: array {key!r} inflates from {_size(info.compress_size)} to "
                f"{_size(info.file_size)}, more than {MAX_INFLATE_RATIO}:1 (a zip bomb?); "
                "save genuine data uncompressed (np.savez)")
        members.append((key, info))
    return members


def _check_header(path: Path, archive: zipfile.ZipFile, key: str, info: zipfile.ZipInfo) -> None:
    """Compare the member's .npy header with its entry's uncompressed size."""
    with archive.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        reader = _HEADER_READERS.get(version)
        if reader is None:
            raise InputError(f"{path}: array {key!r} uses .npy format {version}, which is "
                             "not supported")
        shape, _, dtype = reader(fh)
        data_bytes = info.file_size - fh.tell()
    if dtype.hasobject:
        raise InputError(f"{path}: array {key!r} holds Python objects; only plain numeric and "
                         "string arrays are accepted (pickled data is refused for safety)")
    if any(size < 0 for size in shape):
        raise InputError(f"{path}: array {key!r} declares a negative size in {tuple(shape)}")
    count = math.prod(shape)
    if dtype.itemsize == 0 and count:
        raise InputError(f"{path}: array {key!r} has items of size 0 ({dtype})")
    needed = count * dtype.itemsize
    if needed > data_bytes:
        raise InputError(f"{path}: array {key!r} declares shape {tuple(shape)} {dtype} "
                         f"({_size(needed)}) but its zip entry holds {_size(max(data_bytes, 0))} "
                         "of data (truncated or forged)")
    if data_bytes > needed + DATA_SLACK:
        raise InputError(f"{path}: array {key!r} has {_size(data_bytes - needed)} more data "
                         f"than its shape {tuple(shape)} {dtype} needs (forged or damaged)")


@contextlib.contextmanager
def _member_errors(path: Path, key: str):
    """Turn what reading one member raises into an InputError naming it."""
    try:
        yield
    except MemoryError:
        raise InputError(f"{path}: array {key!r}: not enough memory to load it") from None
    except _BROKEN as exc:
        raise InputError(f"{path}: array {key!r} is unreadable (truncated or corrupt: "
                         f"{exc})") from None


def _read_data(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    with archive.open(info) as fh:
        array = np.lib.format.read_array(fh, allow_pickle=False)
        fh.read(DATA_SLACK + 1)  # on to the end, so that the CRC is checked
    return array


def read_npz(path: str | os.PathLike, *, max_bytes: int = MAX_NPZ_BYTES,
             what: str = "file") -> dict[str, np.ndarray]:
    """Load every array of an .npz archive from an untrusted source, without pickle.

    Args:
        path: the .npz file.
        max_bytes: most bytes the arrays may take once loaded, each and all together
            (default `MAX_NPZ_BYTES`, 1 GiB).
        what: what the file is, for the "not found" message ("motion file", "model file").
    Returns:
        key -> array, keys as numpy names them (member name without ".npy"), in archive order.
    Raises:
        InputError naming the file (and the array) and what is wrong: see the module docstring.
    """
    path = Path(path)
    try:
        with _open_archive_file(path, what) as fh, zipfile.ZipFile(fh) as archive:
            members = _members(path, archive, int(max_bytes))
            for key, info in members:  # every header before any data
                with _member_errors(path, key):
                    _check_header(path, archive, key, info)
            arrays = {}
            for key, info in members:
                with _member_errors(path, key):
                    arrays[key] = _read_data(archive, info)
            return arrays
    except MemoryError:
        raise InputError(f"{path}: not enough memory to load its arrays") from None
    except _BROKEN as exc:
        raise InputError(f"{path}: not a readable .npz archive (damaged or truncated zip: "
                         f"{exc})") from None
