"""Long work in a background thread that reports through Events and stops when cancelled.

The reconstruction Job (core.recon.job) and PrepareJob (core.prepare.job) share it, so the
add-on drives both with one poller (progress bar, cancel, errors).

    task.start()          # or task.run() in the calling thread
    task.drain()          # [Event("progress", stage=..., step=3, total=10, ...), ...]
    task.cancel()         # stops at the next step; the work raises Cancelled there
"""

from __future__ import annotations

import queue
import threading
import traceback
from dataclasses import dataclass, field

from .errors import D3HumanError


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
