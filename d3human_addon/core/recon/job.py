"""The Job runner: stages of optimization in a background thread, with events.

A Job runs a list of `Stage`s one after another. It emits `Event`s on a queue (progress with
losses and ETA, previews, done, error, cancelled), checks a cancel flag before every step,
writes a checkpoint every `checkpoint_every` steps and on cancel, and resumes from it.
A finished stage leaves `stage_<name>.done` in the result folder and is skipped on resume.

Only the stage knows its tensors; the Job knows steps, time, checkpoints and failures.
"""

from __future__ import annotations

import math
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ..errors import D3HumanError, OptimizationError

CHECKPOINT_NAME = "checkpoint_{stage}.pt"


@dataclass(frozen=True)
class Event:
    """One message from a running job.

    kind: "started" | "progress" | "preview" | "stage_done" | "done" | "error" | "cancelled".
    """

    kind: str
    stage: str = ""
    step: int = 0
    total: int = 0
    losses: dict = field(default_factory=dict)
    eta_s: float | None = None
    message: str = ""
    path: str = ""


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


def mean_of_last_steps(history: list[list[float]], names: tuple[str, ...],
                       last: int = 20) -> dict[str, float]:
    """Each loss's mean over the last `last` rows of a stage's per-step history (one value
    per name; per-step values are noisy); non-finite means are left out."""
    if not history:
        return {}
    means = np.asarray(history[-last:], dtype=np.float64).mean(0)
    return {k: float(v) for k, v in zip(names, means) if math.isfinite(v)}


class Cancelled(D3HumanError):
    """The user cancelled the job; the checkpoint is kept."""


class BackgroundTask:
    """Work that runs in a background thread (or the caller's) and reports through Events:
    start/run/cancel/wait/drain. Subclasses implement `_work`, which emits "started",
    progress and "done" itself; failures and cancellation become events here."""

    thread_name = "d3human-task"

    def __init__(self):
        self.events: queue.Queue[Event] = queue.Queue()
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> "BackgroundTask":
        """Run in a background thread and return at once."""
        self._thread = threading.Thread(target=self._run_guarded, name=self.thread_name,
                                        daemon=True)
        self._thread.start()
        return self

    def run(self) -> None:
        """Run in the calling thread; raises what the work raised."""
        self._run_guarded()
        if self.error is not None:
            raise self.error

    def cancel(self) -> None:
        self._cancel.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the background thread; True when it has finished."""
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def drain(self) -> list[Event]:
        """All events queued so far (never blocks)."""
        out = []
        while True:
            try:
                out.append(self.events.get_nowait())
            except queue.Empty:
                return out

    def emit(self, event: Event) -> None:
        self.events.put(event)

    def _run_guarded(self) -> None:
        try:
            self._work()
        except Cancelled as exc:
            self.error = exc
            self.emit(Event("cancelled", message=str(exc)))
        except Exception as exc:  # noqa: BLE001 - every failure must become an event
            self.error = exc
            detail = "" if isinstance(exc, D3HumanError) else "\n" + traceback.format_exc()
            self.emit(Event("error", message=f"{type(exc).__name__}: {exc}{detail}"))

    def _work(self) -> None:
        raise NotImplementedError


class Job(BackgroundTask):
    """Run `stages` (a list of factories `() -> Stage`) into `result_dir`.

    Factories, not stages, so that expensive set-up happens inside the worker thread and a
    skipped stage costs nothing.
    """

    thread_name = "d3human-job"

    def __init__(self, result_dir: str | Path, stages: list[tuple[str, callable]],
                 checkpoint_every: int = 100, max_bad_steps: int = 5,
                 lr_factor_on_nan: float = 0.5):
        super().__init__()
        self.result_dir = Path(result_dir)
        self.stages = stages
        self.checkpoint_every = checkpoint_every
        self.max_bad_steps = max_bad_steps
        self.lr_factor_on_nan = lr_factor_on_nan

    def _work(self) -> None:
        self.result_dir.mkdir(parents=True, exist_ok=True)
        self.emit(Event("started", message=str(self.result_dir)))
        for name, factory in self.stages:
            if self._done_marker(name).exists():
                self.emit(Event("stage_done", stage=name, message="already done"))
                continue
            self._run_stage(factory())
        self.emit(Event("done", path=str(self.result_dir)))

    def _done_marker(self, name: str) -> Path:
        return self.result_dir / f"stage_{name}.done"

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
        self._done_marker(stage.name).write_text("done\n")
        self._checkpoint_path(stage.name).unlink(missing_ok=True)
        self.emit(Event("stage_done", stage=stage.name, step=total, total=total))

    def _save_checkpoint(self, stage: Stage, next_step: int) -> None:
        import torch

        from ..io.atomic import atomic_path

        with atomic_path(self._checkpoint_path(stage.name)) as tmp:
            torch.save({"next_step": next_step, "stage": stage.state_dict()}, tmp)

    def _load_checkpoint(self, stage: Stage) -> int:
        path = self._checkpoint_path(stage.name)
        if not path.exists():
            return 0
        import torch

        state = torch.load(path, map_location="cpu", weights_only=True)
        stage.load_state_dict(state["stage"])
        return int(state["next_step"])
