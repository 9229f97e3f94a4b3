"""What a result folder says about its own state: which stages are finished, and the batch
record that `d3human batch` leaves beside them.

A stage is finished when the Job left `stage_<name>.done` (written after the stage's outputs)
and `result.json` holds that stage's timings (written by the stage's `finish`). The batch
record, `batch.json`, is written last, after the evaluation: a folder with every requested
stage finished and a `done` record has nothing left to do and is skipped.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import InputError
from ..io.atomic import write_json
from ..io.result import read_info

RECORD_NAME = "batch.json"
EVAL_NAME = "eval.json"


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_complete(result_dir: str | os.PathLike, stages: tuple[str, ...] | list[str]) -> bool:
    """True when every stage in `stages` is recorded finished in `result_dir`."""
    result_dir = Path(result_dir)
    try:
        info = read_info(result_dir)
    except InputError:   # no (readable) result yet: nothing is finished
        return False
    if not stages:
        return False
    timings = info.get("timings")
    if not isinstance(timings, dict):
        return False
    return all(name in timings and (result_dir / f"stage_{name}.done").is_file()
               for name in stages)


def read_record(result_dir: str | os.PathLike) -> dict | None:
    """The batch record of `result_dir`, or None when there is none (or it is unreadable)."""
    return _read_json(Path(result_dir) / RECORD_NAME)


def write_record(result_dir: str | os.PathLike, record: dict) -> None:
    """Write `record` as `result_dir/batch.json` (atomically)."""
    write_json(Path(result_dir) / RECORD_NAME, record)


def is_finished(result_dir: str | os.PathLike, stages: tuple[str, ...] | list[str]) -> bool:
    """Nothing left for a batch to do: stages complete and a `done` batch record."""
    record = read_record(result_dir)
    return is_complete(result_dir, stages) and record is not None \
        and record.get("status") == "done"
