"""The batch driver: one Ray task per sequence, results streamed back as they finish.

    ray_module = import_ray()
    started_here = connect(ray_module, address=None)       # a local instance, or a cluster
    for update in stream(entries, "RESULTS", BatchSettings()):
        ...                                                  # update.row once it is final

Ray is imported only here and only inside functions, so the rest of the package (and the
add-on) works without it. Each task declares its CPUs and GPUs, so Ray places GPU jobs on
GPU nodes; Ray itself re-runs a task whose worker died (`max_retries`), and the driver
re-submits a task that failed with a retryable error up to `retries` times. Sequences whose
result folder is already finished are not submitted at all.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..errors import ConfigError, D3HumanError
from .manifest import Entry
from .records import is_finished, read_record
from .summary import Row, one_line
from .task import TaskOptions, run_sequence

INSTALL_HINT = "pip install 'd3human[batch]'"
SYSTEM_RETRIES = 3          # Ray's own re-runs of a task whose worker process died
CANCEL_GRACE_S = 60.0       # how long cancelled tasks get to write their checkpoints
# A local instance listens on loopback only: Ray has no authentication, and whoever reaches
# its ports can run code as this user. With node IP 127.0.0.1 the GCS, raylet, object
# manager, workers, runtime-env and dashboard agents all bind 127.0.0.1 (Ray 2.40 keys each
# bind address on it); the dashboard, with its job-submission API, is not started at all.
LOCAL_ONLY = {"_node_ip_address": "127.0.0.1", "include_dashboard": False,
              "dashboard_host": "127.0.0.1"}


class RayMissingError(D3HumanError):
    """`d3human batch` needs Ray, which is an optional dependency."""


@dataclass(frozen=True)
class BatchSettings:
    """How a batch runs.

    gpus_per_job: GPUs each task reserves (fractions share a GPU); None: 1 when the cluster
        has GPUs, else 0. A task with GPUs reconstructs on CUDA, one without on the CPU.
    cpus_per_job: CPUs each task reserves; also its torch thread count (at least 1).
    retries: re-submissions of a sequence after a retryable failure.
    """

    gpus_per_job: float | None = None
    cpus_per_job: float = 1.0
    retries: int = 1
    checkpoint_every: int = 100
    eval_samples: int = 20_000
    body_model_path: str | None = None
    perceptual_weights: str | None = None


@dataclass(frozen=True)
class Update:
    """Something the driver learned. row: the sequence's final outcome, or None while a
    retry is under way (message says why)."""

    entry: Entry
    row: Row | None
    message: str = ""


@dataclass
class Attempt:
    """A sequence's current try. number: 1 for the first. submitted: perf_counter seconds.
    wall_s: the tasks' own seconds over every try so far."""

    entry: Entry
    number: int
    submitted: float
    wall_s: float = 0.0


def import_ray():
    """The ray module, or RayMissingError naming the install command."""
    try:
        import ray
    except ImportError:
        raise RayMissingError(f"d3human batch needs Ray, which is not installed; install "
                              f"it with: {INSTALL_HINT}") from None
    return ray


def connect(ray, address: str | None = None, local_cpus: int | None = None) -> bool:
    """Join `address` ("auto", "ray://host:port", "host:port"), or start a Ray instance on
    this machine when it is None and RAY_ADDRESS is unset (`ray job submit` sets it for its
    entrypoint, so a submitted batch joins its cluster). A local instance listens on
    127.0.0.1 only (`LOCAL_ONLY`); how a cluster listens is the cluster's own choice (see
    docs/batch.md). Reuses a connection this process already has.

    Returns:
        True when this call connected (the caller shuts Ray down when it is done).
    """
    if ray.is_initialized():
        return False
    common = {"log_to_driver": False, "configure_logging": False}
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None:
        ray.init(address="local", num_cpus=local_cpus, **LOCAL_ONLY, **common)
    else:
        try:
            ray.init(address=address, **common)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"cannot connect to the Ray cluster at {address!r}: "
                              f"{one_line(str(exc))}") from None
    return True


def _node_capacity(ray) -> list[dict]:
    return [node.get("Resources", {}) for node in ray.nodes() if node.get("Alive")]


def resolve_resources(ray, settings: BatchSettings) -> tuple[float, float]:
    """(cpus, gpus) per task, checked against the nodes Ray knows.

    Raises:
        ConfigError: no alive node offers that many CPUs and GPUs at once (Ray would wait
            for such a node forever).
    """
    nodes = _node_capacity(ray)
    gpus = settings.gpus_per_job
    if gpus is None:
        gpus = 1.0 if any(n.get("GPU", 0) >= 1 for n in nodes) else 0.0
    cpus = settings.cpus_per_job
    if cpus <= 0 or gpus < 0:
        raise ConfigError(f"--cpus-per-job must be positive and --gpus-per-job not negative "
                          f"(got {cpus}, {gpus})")
    if not any(n.get("CPU", 0) >= cpus and n.get("GPU", 0) >= gpus for n in nodes):
        offered = ", ".join(f"{n.get('CPU', 0):g} CPU/{n.get('GPU', 0):g} GPU" for n in nodes)
        raise ConfigError(f"no node of the Ray cluster has {cpus:g} CPU(s) and {gpus:g} "
                          f"GPU(s) for one job (nodes: {offered or 'none'}); lower "
                          "--cpus-per-job / --gpus-per-job")
    return cpus, gpus


def skipped_row(entry: Entry, results_dir: Path) -> Row | None:
    """The `skipped` row of an entry whose result folder is finished, else None."""
    folder = results_dir / entry.name
    if not is_finished(folder, entry.stages):
        return None
    record = read_record(folder) or {}
    return Row(entry.name, "skipped", 0.0, str(record.get("device", "")), "",
               record.get("cd_all_mm"))


def stream(entries: list[Entry], results_dir: str | os.PathLike, settings: BatchSettings
           ) -> Iterator[Update]:
    """Run every unfinished entry as a Ray task and yield updates as they come in.

    Skipped entries come first; then each task's final row as it finishes, with retry
    notices in between. Ray must be connected (see `connect`). On KeyboardInterrupt the
    running tasks are cancelled (they keep their checkpoints) before it propagates.
    """
    ray = import_ray()
    results_dir = Path(results_dir).resolve()  # workers need not share this cwd
    results_dir.mkdir(parents=True, exist_ok=True)
    pending_entries = []
    for entry in entries:
        row = skipped_row(entry, results_dir)
        if row is not None:
            yield Update(entry, row)
        else:
            pending_entries.append(entry)
    if not pending_entries:
        return
    cpus, gpus = resolve_resources(ray, settings)
    options = TaskOptions(device="cuda" if gpus > 0 else "cpu", threads=max(1, int(cpus)),
                          checkpoint_every=settings.checkpoint_every,
                          eval_samples=settings.eval_samples,
                          body_model_path=settings.body_model_path,
                          perceptual_weights=settings.perceptual_weights)
    remote = ray.remote(max_retries=SYSTEM_RETRIES, retry_exceptions=False)(run_sequence) \
        .options(num_cpus=cpus, num_gpus=gpus)

    def submit(attempt: Attempt):
        attempt.submitted = time.perf_counter()
        ref = remote.remote(attempt.entry, str(results_dir / attempt.entry.name), options)
        pending[ref] = attempt

    pending: dict = {}
    for entry in pending_entries:
        submit(Attempt(entry, 1, 0.0))
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            attempt = pending.pop(ready[0])
            update = judge(attempt, _collect(ray, ready[0], attempt), settings.retries)
            if update.row is None:
                attempt.number += 1
                submit(attempt)
            yield update
    except (KeyboardInterrupt, GeneratorExit):
        _cancel(ray, list(pending))
        raise


def judge(attempt: Attempt, outcome: dict, retries: int) -> Update:
    """The attempt's final row, or (row None) a notice that it is worth another try."""
    attempt.wall_s += outcome["wall_s"]
    name = attempt.entry.name
    if outcome["status"] == "done":
        return Update(attempt.entry, Row(name, "done", attempt.wall_s, outcome["device"], "",
                                         outcome["cd_all_mm"]))
    if outcome["retryable"] and attempt.number <= retries:
        return Update(attempt.entry, None,
                      f"attempt {attempt.number} failed ({outcome['error']}); retrying")
    error = outcome["error"]
    if attempt.number > 1:
        error = f"{error} (after {attempt.number} attempts)"
    return Update(attempt.entry, Row(name, "failed", attempt.wall_s, outcome["device"], error))


def _collect(ray, ref, attempt: Attempt) -> dict:
    """The task's outcome; a Ray-level failure (worker lost, cancelled) as a retryable one."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayError as exc:
        return {"status": "failed", "wall_s": time.perf_counter() - attempt.submitted,
                "device": "", "retryable": True, "cd_all_mm": None,
                "error": one_line(f"{type(exc).__name__}: {exc}")[:500]}


def _cancel(ray, refs: list) -> None:
    """Ask running tasks to stop (their Jobs write checkpoints) and wait a while for them."""
    for ref in refs:
        ray.cancel(ref, force=False)
    if refs:
        ray.wait(refs, num_returns=len(refs), timeout=CANCEL_GRACE_S)
