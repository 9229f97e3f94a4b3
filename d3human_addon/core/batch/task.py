"""One sequence of a batch, as it runs on a worker: reconstruct, score, record.

Plain Python (the driver wraps `run_sequence` as a Ray task), so it runs in any process.
Failures come back as an outcome, not an exception: validation and configuration errors
are marked not retryable (running again cannot help), anything else retryable. A Ray
cancel (KeyboardInterrupt in the worker) cancels the Job, which keeps its checkpoint.
"""

from __future__ import annotations

import os
import socket
import time
import traceback
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ..errors import ConfigError, D3HumanError, InputError
from .manifest import Entry
from .records import EVAL_NAME, write_record
from .summary import one_line

ERROR_LOG_NAME = "batch_error.log"


@dataclass(frozen=True)
class TaskOptions:
    """How every task runs. device: "cpu" or "cuda". threads: torch CPU threads.
    eval_samples: surface samples per mesh for the Chamfer distance (0 skips scoring)."""

    device: str = "cpu"
    threads: int = 1
    checkpoint_every: int = 100
    eval_samples: int = 20_000
    body_model_path: str | None = None
    perceptual_weights: str | None = None


def describe_device(device) -> str:
    """"cpu", or "cuda:0 (NVIDIA H100 80GB HBM3)" for a CUDA torch.device."""
    if device.type != "cuda":
        return device.type
    import torch

    index = device.index if device.index is not None else torch.cuda.current_device()
    return f"cuda:{index} ({torch.cuda.get_device_name(index)})"


def _run_job(job) -> None:
    """Run `job` in its thread; a KeyboardInterrupt here cancels it (checkpoint kept)."""
    job.start()
    try:
        while not job.wait(0.5):
            pass
    except KeyboardInterrupt:
        job.cancel()
        # Ctrl-C in a terminal reaches a local worker twice (the signal, then the driver's
        # ray.cancel): let the job finish its step and write the checkpoint regardless.
        while True:
            try:
                job.wait()
                break
            except KeyboardInterrupt:
                continue
        raise
    if job.error is not None:
        raise job.error


def _score(entry: Entry, result_dir: Path, samples: int) -> float | None:
    """Chamfer distance of cloth + body in mm when the sequence has ground truth."""
    if samples <= 0 or not (entry.path / "ground_truth").is_dir():
        return None
    from ..eval.evaluate import evaluate
    from ..io.atomic import write_json

    report = evaluate(result_dir, entry.path, samples=samples, baseline=False)
    write_json(result_dir / EVAL_NAME, {k: v for k, v in report.items() if k != "per_frame"})
    return float(report["cd_mm"]["all"])


def run_sequence(entry: Entry, result_dir: str | os.PathLike, options: TaskOptions) -> dict:
    """Reconstruct `entry` into `result_dir` (resuming what is there) and score it.

    Returns:
        {"status": "done" | "failed", "wall_s", "device", "error" (one line, "" when done),
         "retryable" (bool), "cd_all_mm" (float or None), "host"}.
    """
    started = time.perf_counter()
    import torch

    from ..recon.request import ReconstructRequest, make_job

    torch.set_num_threads(max(1, options.threads))
    result_dir = Path(result_dir)
    outcome = {"status": "failed", "device": "", "error": "", "retryable": False,
               "cd_all_mm": None, "host": socket.gethostname()}
    try:
        job = make_job(ReconstructRequest(
            sequence=entry.path, out=result_dir, profile=entry.profile, stages=entry.stages,
            overrides=entry.overrides, device=options.device,
            body_model_path=options.body_model_path,
            perceptual_weights=options.perceptual_weights,
            checkpoint_every=options.checkpoint_every))
        outcome["device"] = describe_device(job.device)
        _run_job(job)
        outcome["cd_all_mm"] = _score(entry, result_dir, options.eval_samples)
        outcome["status"] = "done"
    except (InputError, ConfigError) as exc:
        outcome["error"] = one_line(str(exc))
    except D3HumanError as exc:
        outcome.update(error=one_line(str(exc)), retryable=True)
    except Exception as exc:  # noqa: BLE001 - reported in the summary, traceback kept
        outcome.update(error=one_line(f"{type(exc).__name__}: {exc}"), retryable=True)
        if result_dir.is_dir():
            (result_dir / ERROR_LOG_NAME).write_text(traceback.format_exc())
    outcome["wall_s"] = time.perf_counter() - started
    if outcome["status"] == "done":
        (result_dir / ERROR_LOG_NAME).unlink(missing_ok=True)  # from an earlier attempt
        write_record(result_dir, {
            "status": "done", "sequence": str(entry.path), "profile": entry.profile,
            "stages": list(entry.stages), "device": outcome["device"],
            "host": outcome["host"], "wall_s": outcome["wall_s"],
            "cd_all_mm": outcome["cd_all_mm"],
            "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds")})
    return outcome
