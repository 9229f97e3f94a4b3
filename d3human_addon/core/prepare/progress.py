"""Progress reporting and cancellation for `prepare_sequence` (called from any thread)."""

from __future__ import annotations

import time
from collections.abc import Callable

from ..tasks import Cancelled

# Stages in order, with their share of the total time (for a single overall fraction).
STAGES = (("frames", 0.02), ("detect", 0.08), ("masks", 0.08), ("fit", 0.15),
          ("parse", 0.15), ("refine", 0.40), ("report", 0.12))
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
