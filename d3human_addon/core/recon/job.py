"""The Job runner: stages of optimization in a background thread, with events.

A Job runs a list of `Stage`s one after another. It emits `Event`s on a queue (progress with
losses and ETA, previews, done, error, cancelled), checks a cancel flag before every step,
writes a checkpoint every `checkpoint_every` steps and on cancel, and resumes from it.
A finished stage leaves `stage_<name>.done` in the result folder and is skipped on resume;
given the run's `records.RunIdentity`, the marker and the checkpoints record what the stage
was made from, and another run's are refused rather than trusted.

Only the stage knows its tensors; the Job knows steps, time, checkpoints and failures.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Protocol

from ..errors import InputError, OptimizationError
from ..io.atomic import atomic_path, write_json
from ..tasks import BackgroundTask, Cancelled, Event

CHECKPOINT_NAME = "checkpoint_{stage}.pt"
DONE_NAME = "stage_{stage}.done"


class Stage(Protocol):
    """What the Job drives. `step` runs one optimizer step and returns scalar losses."""

    name: str
    total_steps: int

    def step(self, index: int) -> dict[str, float]: ...

    def reduce_learning_rate(self, factor: float) -> None: ...

    def state_dict(self) -> dict: ...

    def load_state_dict(self, state: dict) -> None: ...

    def finish(self, result_dir: Path, emit) -> None:
        """Write the stage's outputs into result_dir (called once, after the last step)."""


class Job(BackgroundTask):
    """Run `stages` (a list of factories `() -> Stage`) into `result_dir`.

    Factories, not stages, so that expensive set-up happens inside the worker thread and a
    skipped stage costs nothing. `identity` (a `records.RunIdentity`, or None to trust
    whatever markers and checkpoints are there) is what the markers and checkpoints record.
    """

    thread_name = "d3human-job"

    def __init__(self, result_dir: str | Path, stages: list[tuple[str, callable]],
                 checkpoint_every: int = 100, max_bad_steps: int = 5,
                 lr_factor_on_nan: float = 0.5, device=None, identity=None):
        super().__init__()
        self.result_dir = Path(result_dir)
        self.device = device  # where the stages run (torch.device; reported, not used here)
        self.stages = stages
        self.checkpoint_every = checkpoint_every
        self.max_bad_steps = max_bad_steps
        self.lr_factor_on_nan = lr_factor_on_nan
        self.identity = identity

    def _work(self) -> None:
        self.result_dir.mkdir(parents=True, exist_ok=True)
        self.emit(Event("started", message=str(self.result_dir)))
        for name, factory in self.stages:
            if self._done_marker(name).exists():
                self.check_finished(name)
                self.emit(Event("stage_done", stage=name, message="already done"))
                continue
            self._run_stage(factory())
        self.emit(Event("done", path=str(self.result_dir)))

    def check_finished(self, name: str) -> None:
        """Refuse the finished stage `name` when it is not this run's (no-op without an
        identity). Raises InputError."""
        if self.identity is not None:
            self.identity.check_finished(self.result_dir, name, self._done_marker(name))

    def _record(self, name: str) -> dict:
        return self.identity.record(name) if self.identity is not None else {"stage": name}

    def _done_marker(self, name: str) -> Path:
        return self.result_dir / DONE_NAME.format(stage=name)

    def _checkpoint_path(self, name: str) -> Path:
        return self.result_dir / CHECKPOINT_NAME.format(stage=name)

    def _run_stage(self, stage: Stage) -> None:
        start = self._load_checkpoint(stage)
        total = stage.total_steps
        bad_steps = 0
        started = time.perf_counter()
        for index in range(start, total):
            if self._cancel.is_set():
                self._save_checkpoint(stage, index)
                raise Cancelled(f"cancelled at step {index} of stage '{stage.name}'; "
                                f"checkpoint kept in {self._checkpoint_path(stage.name)}")
            losses = stage.step(index)
            if not all(math.isfinite(v) for v in losses.values()):
                bad_steps += 1
                if bad_steps > self.max_bad_steps:
                    raise OptimizationError(
                        f"stage '{stage.name}': loss not finite for {bad_steps} steps in a "
                        f"row at step {index} ({losses}); check the input masks and camera")
                stage.reduce_learning_rate(self.lr_factor_on_nan)
                continue
            bad_steps = 0
            done = index + 1 - start
            eta = (time.perf_counter() - started) / done * (total - index - 1)
            self.emit(Event("progress", stage=stage.name, step=index + 1, total=total,
                            losses=losses, eta_s=eta))
            if self.checkpoint_every and (index + 1) % self.checkpoint_every == 0 \
                    and index + 1 < total:
                self._save_checkpoint(stage, index + 1)
        stage.finish(self.result_dir, self.emit)
        write_json(self._done_marker(stage.name), self._record(stage.name))
        self._checkpoint_path(stage.name).unlink(missing_ok=True)
        self.emit(Event("stage_done", stage=stage.name, step=total, total=total))

    def _save_checkpoint(self, stage: Stage, next_step: int) -> None:
        import torch

        with atomic_path(self._checkpoint_path(stage.name)) as tmp:
            torch.save({"next_step": next_step, "stage": stage.state_dict(),
                        "run": self._record(stage.name)}, tmp)

    def _load_checkpoint(self, stage: Stage) -> int:
        """The step to resume `stage` at (0 without a checkpoint). A checkpoint that cannot be
        read, or that does not fit the stage, is an InputError saying how to start over."""
        path = self._checkpoint_path(stage.name)
        if not path.exists():
            return 0
        import torch

        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - any reader failure means a damaged file
            # torch's own text advises weights_only=False, which would run code from the file.
            raise _damaged(path, stage, f"it cannot be read ({type(exc).__name__})") from None
        if not isinstance(state, dict) or not isinstance(state.get("stage"), dict) \
                or not isinstance(state.get("next_step"), int):
            raise _damaged(path, stage, "it lacks the step or the stage's state")
        if self.identity is not None:
            self.identity.check_checkpoint(path, stage.name, state.get("run"))
        if not 0 <= state["next_step"] <= stage.total_steps:
            raise _damaged(path, stage, f"its step {state['next_step']} is outside the "
                                        f"stage's {stage.total_steps}")
        try:
            stage.load_state_dict(state["stage"])
        except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as exc:
            reason = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
            raise _damaged(path, stage, f"it does not fit the stage ({type(exc).__name__}"
                                        f"{': ' + reason if reason else ''})") from None
        return state["next_step"]


def _damaged(path: Path, stage: Stage, reason: str) -> InputError:
    return InputError(f"{path}: the checkpoint of stage '{stage.name}' is damaged: {reason}; "
                      f"delete it to start the stage again from step 0 (or start the whole "
                      f"result over with --overwrite or a new --out)")
