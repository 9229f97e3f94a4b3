"""Write files and folders so that a crash never leaves them half-written.

Every writer goes to a temporary sibling first and is renamed into place, so a reader
sees either the old complete file or the new complete one. What lands in place has the
permissions any other file would get (0666 / 0777 less the umask), not the private 0600 /
0700 of a temporary file.

`atomic_dir` replaces an existing folder only when d3human wrote it as a sequence (see
`check_replaceable`), so `--overwrite` pointed at the wrong folder (someone's work, or a
reconstruction result) refuses instead of deleting it.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputError

# The records by which a folder is known to be d3human's: file name -> its "format" value.
OWN_RECORDS = {"sequence.json": "d3human-sequence", "result.json": "d3human-result",
               "synth.json": "d3human-synth"}
SEQUENCE_RECORDS = ("sequence.json", "synth.json")  # what atomic_dir's writers make
# Frame folders of a sequence, replaced one at a time by the importers (layout.FRAME_FOLDERS;
# repeated here so that this module stays free of OpenCV).
SEQUENCE_PARTS = ("images", "masks", "normals")
_RECORD_BYTES = 16 * 1024 * 1024


_first_umask: list[int] = []


def current_umask() -> int:
    """The process umask, read without changing it where the system allows (Linux /proc);
    elsewhere read once by setting it back at once (process-wide, so only the first time)."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    if not _first_umask:
        mask = os.umask(0o022)
        os.umask(mask)
        _first_umask.append(mask)
    return _first_umask[0]


def _give_default_mode(path: str | os.PathLike, folder: bool) -> None:
    os.chmod(path, (0o777 if folder else 0o666) & ~current_umask())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary file path beside `path`; rename it onto `path` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp",
                               dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        _give_default_mode(tmp, folder=False)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_json(path: str | os.PathLike, obj) -> None:
    write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode("utf-8"))


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def _has_own_record(folder: Path, records) -> bool:
    for name in records:
        fmt, record = OWN_RECORDS[name], folder / name
        try:
            if not record.is_file() or record.stat().st_size > _RECORD_BYTES:
                continue
            obj = json.loads(record.read_bytes())
        except (OSError, ValueError):
            continue
        if isinstance(obj, dict) and obj.get("format") == fmt:
            return True
    return False


def written_by_d3human(folder: str | os.PathLike, records=tuple(OWN_RECORDS)) -> bool:
    """Whether `folder` is one d3human wrote: it holds one of `records` (names in
    OWN_RECORDS) of ours (by its "format"), or, for a sequence's records, it is a frame
    folder (images/, masks/, normals/) of such a sequence."""
    folder = Path(folder)
    if not folder.is_dir():
        return False
    if _has_own_record(folder, records):
        return True
    sequence = [r for r in records if r in SEQUENCE_RECORDS]
    return bool(sequence) and folder.name in SEQUENCE_PARTS \
        and _has_own_record(folder.parent, sequence)


def check_replaceable(path: str | os.PathLike) -> None:
    """Refuse to replace `path` unless it is missing, an empty folder, or a sequence (or a
    sequence's frame folder) that d3human wrote; a result folder is never replaced here.

    Raises:
        InputError: `path` is a file, or a folder with contents d3human did not write.
    """
    path = Path(path)
    if not os.path.lexists(path):
        return
    if not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder; not replacing it")
    if not any(path.iterdir()) or written_by_d3human(path, SEQUENCE_RECORDS):
        return
    what = ("it is a reconstruction result" if written_by_d3human(path, ("result.json",))
            else "d3human did not write this folder (it holds no sequence.json or synth.json "
                 "of d3human's)")
    raise InputError(f"{path}: not replaced, because {what}; choose a new or empty folder")


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike, overwrite: bool = False):
    """Yield a temporary folder beside `path`; move it onto `path` when the block succeeds.

    On failure the temporary folder is removed and an existing `path` is untouched.
    With `overwrite`, an existing `path` is replaced only after the new one is complete, and
    only when `check_replaceable` allows it (checked before the block runs).

    Raises:
        FileExistsError: `path` exists and `overwrite` is false.
        InputError: `overwrite` is given but `path` is not d3human's to replace.
    """
    path = Path(path)
    if os.path.lexists(path):
        if not overwrite:
            raise FileExistsError(f"{path} already exists")
        check_replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        _give_default_mode(tmp, folder=True)
        yield tmp
        if os.path.lexists(path):
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
