"""Progress reporting and cancellation for `prepare_sequence` (called from any thread)."""

from __future__ import annotations

import time
from collections.abc import Callable

from ..tasks import Cancelled

# Stages in order, with their share of the total time (for a single overall fraction and
# the estimate of the time left), as measured on 96-, 240- and 300-frame clips.
STAGES = (("frames", 0.04), ("detect", 0.18), ("masks", 0.05), ("fit", 0.10),
          ("parse", 0.10), ("refine", 0.47), ("report", 0.06))
_STAGE_START = {}
_acc = 0.0
for _name, _share in STAGES:
    _STAGE_START[_name] = (_acc, _share)
    _acc += _share


class Progress:
    """Forwards progress to a user callback and raises `Cancelled` when asked to stop.

    Args:
        callback: optional `callback(stage, step, total, fraction, message)`; stage is one of
            STAGES' names, step/total count work items of that stage (frames or optimizer
            steps), fraction in [0, 1] estimates the whole job's progress. Called at most
            every `min_interval_s` within a stage (always on a stage's first and last step).
        cancel: optional `threading.Event`-like object (`is_set()`) or zero-argument
            callable returning True to stop; checked on every `step`.
    """

    def __init__(self, callback: Callable | None = None, cancel=None,
                 min_interval_s: float = 0.2):
        self.callback = callback
        self.cancel = cancel
        self.min_interval_s = min_interval_s
        self._last = (None, 0.0)
        self._fraction = 0.0

    def cancelled(self) -> bool:
        if self.cancel is None:
            return False
        is_set = getattr(self.cancel, "is_set", None)
        return bool(is_set() if is_set is not None else self.cancel())

    def step(self, stage: str, step: int, total: int, message: str = "") -> None:
        """Report `step` of `total` in `stage`; raise Cancelled if cancellation was asked."""
        if self.cancelled():
            raise Cancelled(f"prepare cancelled during {stage}")
        if self.callback is None:
            return
        now = time.monotonic()
        last_stage, last_time = self._last
        start, share = _STAGE_START.get(stage, (0.0, 0.0))
        # Never backwards (a stage may report again after a later one).
        self._fraction = max(self._fraction, min(1.0, start + share * (
            step / total if total else 1.0)))
        edge = step == 0 or step >= total or stage != last_stage
        if not edge and now - last_time < self.min_interval_s:
            return
        self._last = (stage, now)
        self.callback(stage, int(step), int(total), float(self._fraction), message)


class Eta:
    """Seconds left from the whole job's fraction done: elapsed * (1 - f) / f, None until
    `settle` of the job is done (the first stages' shares are too coarse before)."""

    def __init__(self, settle: float = 0.03):
        self.started = time.monotonic()
        self.settle = settle

    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def __call__(self, fraction: float) -> float | None:
        if fraction < self.settle:
            return None
        return max(self.elapsed() * (1.0 - fraction) / fraction, 0.0)


def duration(seconds: float) -> str:
    """'45 s', '3 min 05 s', '1 h 02 min'."""
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"
