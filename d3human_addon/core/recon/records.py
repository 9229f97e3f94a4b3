"""What a finished stage and a checkpoint were made from, so that only the run that wrote a
result folder carries on with it.

`stage_<name>.done` holds a JSON record: the stage, its sequence folder with a fingerprint of
the folder's contents (`io.sequence.fingerprint`), and a digest of the stage's settings;
checkpoints carry the same record. A finished stage is skipped only when its record matches
the new run and result.json has that stage's entry; anything else is refused, naming what
differs, before any optimization.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from ..io.result import RESULT_JSON, read_info, sequence_of

START_OVER = ("start over with --overwrite (or delete the folder), or choose another result "
              "folder (--out)")
CHECKPOINT_FIELDS = ("sequence_sha256", "settings_sha256")


def _plain(obj):
    """`obj` as it reads back from JSON (tuples become lists), for comparisons."""
    return json.loads(json.dumps(obj, default=str))


def settings_digest(settings: dict) -> str:
    """sha256 (hex) of a stage's settings dict, independent of key order."""
    text = json.dumps(_plain(settings), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _flat(obj, prefix: str = "") -> dict:
    if not isinstance(obj, dict):
        return {prefix: obj}
    out = {}
    for key, value in obj.items():
        out.update(_flat(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def settings_difference(old: dict, new: dict, limit: int = 5) -> str:
    """'steps 400 -> 200, grid.cell 0.03 -> 0.02': the settings that differ (dotted keys)."""
    a, b = _flat(_plain(old)), _flat(_plain(new))
    missing = object()
    changed = [f"{key} {a.get(key, 'unset')!r} -> {b.get(key, 'unset')!r}"
               for key in sorted(set(a) | set(b)) if a.get(key, missing) != b.get(key, missing)]
    more = f" and {len(changed) - limit} more" if len(changed) > limit else ""
    return ", ".join(changed[:limit]) + more


@dataclass(frozen=True)
class RunIdentity:
    """The inputs a run's stages are made from.

    sequence: the sequence folder. sequence_sha256: its `io.sequence.fingerprint`.
    settings: stage name -> that stage's settings as a dict (`to_dict()`).
    """

    sequence: Path
    sequence_sha256: str
    settings: dict = field(default_factory=dict)

    def record(self, stage: str) -> dict:
        """The record a finished stage (or its checkpoint) of this run carries."""
        return {"stage": stage, "sequence": str(Path(self.sequence).resolve()),
                "sequence_sha256": self.sequence_sha256,
                "settings_sha256": settings_digest(self.settings.get(stage, {}))}

    def check_finished(self, result_dir: Path, stage: str, marker: Path,
                       compare_settings: bool = True) -> None:
        """Refuse a finished `stage` in `result_dir` (its `marker` exists) that this run did
        not make, or whose result.json entry is missing.

        Args:
            compare_settings: False for a stage this run only builds on (stage 1 under a
                stage-2-only run, whose settings the request need not repeat).
        Raises:
            InputError: naming the folder, what differs and how to start over.
        """
        result_dir = Path(result_dir)
        try:
            info = read_info(result_dir)
        except InputError:
            info = None
        config = (info or {}).get("config")
        done_config = config.get(stage) if isinstance(config, dict) else None
        if not isinstance(done_config, dict):
            raise InputError(f"{result_dir}: {marker.name} says stage '{stage}' is done, but "
                             f"{RESULT_JSON} has no record of it (the folder is incomplete "
                             f"or from another run); {START_OVER}")
        saved = _read_marker(marker)
        if saved is None:
            self._check_older_result(result_dir, stage, info, done_config, compare_settings)
            return
        if saved.get("sequence_sha256") != self.sequence_sha256:
            raise InputError(f"{result_dir}: stage '{stage}' there was made from "
                             f"{_sequence_change(saved.get('sequence'), self.sequence)}; "
                             f"{START_OVER}")
        if compare_settings and saved.get("settings_sha256") != settings_digest(
                self.settings.get(stage, {})):
            diff = settings_difference(done_config, self.settings.get(stage, {}))
            raise InputError(f"{result_dir}: stage '{stage}' there was run with other settings"
                             f" ({diff or 'their digest differs'}); {START_OVER}")

    def _check_older_result(self, result_dir: Path, stage: str, info: dict, done_config: dict,
                            compare_settings: bool) -> None:
        # A marker from before records were kept: result.json names the sequence and settings.
        try:
            seq = sequence_of(result_dir, info)
        except InputError:
            seq = None
        if seq is None or seq.resolve() != Path(self.sequence).resolve():
            raise InputError(f"{result_dir}: stage '{stage}' there was made from another "
                             f"sequence ({RESULT_JSON} names {info.get('sequence')!r}, not "
                             f"{self.sequence}); {START_OVER}")
        if compare_settings and _plain(done_config) != _plain(self.settings.get(stage, {})):
            diff = settings_difference(done_config, self.settings.get(stage, {}))
            raise InputError(f"{result_dir}: stage '{stage}' there was run with other settings"
                             f" ({diff}); {START_OVER}")

    def check_checkpoint(self, path: Path, stage: str, saved) -> None:
        """Refuse a checkpoint whose record (`saved`, None for one from before records were
        kept) is another run's."""
        if saved is None:
            return
        mine = self.record(stage)
        if not isinstance(saved, dict) or any(saved.get(k) != mine[k] for k in CHECKPOINT_FIELDS):
            what = ("another sequence" if not isinstance(saved, dict)
                    or saved.get("sequence_sha256") != self.sequence_sha256
                    else "other settings")
            raise InputError(f"{path}: this checkpoint of stage '{stage}' is from a run with "
                             f"{what}; delete it to start the stage from step 0, or "
                             f"{START_OVER}")


def _read_marker(marker: Path) -> dict | None:
    """A marker's record, or None for an older marker (plain text) or an unreadable one."""
    try:
        saved = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return saved if isinstance(saved, dict) and "sequence_sha256" in saved else None


def _sequence_change(saved_path, sequence: Path) -> str:
    if isinstance(saved_path, str) and Path(saved_path) != Path(sequence).resolve():
        return f"another sequence ({saved_path}, not {sequence})"
    return (f"{sequence} as it was before it changed (its sequence.json, camera.json, "
            f"motion.npz or frame files differ now)")
