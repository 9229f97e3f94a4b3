"""The batch manifest: one sequence folder per line, or a JSON object with per-sequence options.

    # comments and blank lines are ignored; relative paths are relative to the manifest
    captures/anna
    /data/seq/bob
    {"path": "captures/carl", "profile": "standard", "set": {"steps": 400}}

A JSON line knows `path` (required), `profile`, `stages` ("template" or a list) and `set`
(a nested table of setting overrides, or a list of "key=value" strings as `--set` takes).
Its options go on top of the command's own (`--profile`, `--stages`, `--set`). Each result
goes to `RESULTS_DIR/<folder name>/`, so two entries with the same folder name are an error.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..config import merge_nested, merge_overrides

ENTRY_KEYS = ("path", "profile", "stages", "set")


@dataclass(frozen=True)
class Entry:
    """One sequence of a batch.

    path: absolute sequence folder. name: its folder name (the result folder's name).
    profile: settings profile. stages: stage names in the order given.
    overrides: nested setting overrides (command line first, the line's own on top).
    line: 1-based line number in the manifest (for messages).
    """

    path: Path
    name: str
    profile: str
    stages: tuple[str, ...]
    overrides: dict = field(default_factory=dict)
    line: int = 0


def split_stages(stages: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """'template,detail' or ["template", "detail"] -> ("template", "detail")."""
    items = stages.split(",") if isinstance(stages, str) else list(stages)
    return tuple(s.strip() for s in items if isinstance(s, str) and s.strip())


def _overrides_of(value, where: str) -> dict:
    if isinstance(value, dict):
        return value
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return merge_overrides(value)
    raise InputError(f"{where}: 'set' must be a table of settings or a list of "
                     f"\"key=value\" strings, got {value!r}")


def _parse_line(text: str, where: str) -> dict:
    """The options of one non-empty line: {"path": str, and any of profile/stages/set}."""
    if not text.startswith("{"):
        return {"path": text}
    try:
        item = json.loads(text)
    except ValueError as exc:
        raise InputError(f"{where}: not a valid JSON object ({exc})") from None
    if not isinstance(item, dict):
        raise InputError(f"{where}: a JSON line must be an object with a 'path'")
    unknown = sorted(set(item) - set(ENTRY_KEYS))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; "
                         f"known: {', '.join(ENTRY_KEYS)}")
    if not isinstance(item.get("path"), str) or not item["path"].strip():
        raise InputError(f"{where}: 'path' must be a non-empty string")
    if "profile" in item and not isinstance(item["profile"], str):
        raise InputError(f"{where}: 'profile' must be a string, got {item['profile']!r}")
    if "stages" in item and (not isinstance(item["stages"], (str, list))
                             or not split_stages(item["stages"])):
        raise InputError(f"{where}: 'stages' must be a non-empty string or list of names")
    return item


def read_manifest(path: str | os.PathLike, profile: str = "quick",
                  stages: str | list[str] = "template", overrides: dict | None = None
                  ) -> list[Entry]:
    """Parse the manifest file at `path` into entries, in file order.

    Args:
        profile, stages, overrides: the command-line defaults, under each line's own options.
    Raises:
        InputError: unreadable file, a malformed line, or two sequences with one folder name.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read manifest {path}: {exc}") from None
    base = path.resolve().parent
    entries: list[Entry] = []
    seen: dict[str, int] = {}
    for number, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        where = f"{path}, line {number}"
        item = _parse_line(text, where)
        folder = (base / os.path.expanduser(item["path"].strip())).resolve()
        name = folder.name
        if not name:  # "/" (or a path that resolves to it) would make RESULTS_DIR the result
            raise InputError(f"{where}: {item['path'].strip()!r} is the filesystem root, "
                             "which has no folder name; results go to RESULTS_DIR/<folder "
                             "name>/, so list the sequence folder itself")
        if name in seen:
            raise InputError(f"{where}: folder name '{name}' is already used on line "
                             f"{seen[name]}; results go to RESULTS_DIR/<folder name>/, so "
                             "each sequence needs its own folder name")
        seen[name] = number
        line_overrides = _overrides_of(item.get("set", {}), where)
        entries.append(Entry(
            path=folder, name=name, profile=item.get("profile", profile),
            stages=split_stages(item.get("stages", stages)),
            overrides=merge_nested(overrides or {}, line_overrides), line=number))
    if not entries:
        raise InputError(f"manifest {path} lists no sequence folder")
    return entries
