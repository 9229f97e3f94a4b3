"""Benchmark of `d3human batch`: three sequences one after another vs through Ray; prints markdown.

    .venv/bin/python bench/batch.py [--frames 12] [--resolution 128] [--steps 150]
                                    [--eval-samples 20000] [--cpus-per-job 1] [--work DIR]

Synthesizes three small sequences (one per garment; reused when the work folder has them),
then runs the same per-sequence work (stage 1, Chamfer scoring, batch record) three ways:
sequentially in this process with every core for torch (the `d3human reconstruct` baseline),
`d3human batch --cpus-per-job 1` (several sequences at once), and `--cpus-per-job` = every
core (one at a time, so the difference to sequential is Ray's own overhead). Each batch run
is a fresh command (Ray starts and stops inside it) into a fresh results folder. Also times
a bare Ray start/stop and one empty task. Times on a shared machine are noisy: compare rows
of one run only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# d3human_addon.core first: it sets the OpenMP wait policy before torch loads.
import d3human_addon.core  # noqa: E402,F401

from d3human_addon.cli import main as cli_main  # noqa: E402
from d3human_addon.core.batch.manifest import read_manifest  # noqa: E402
from d3human_addon.core.batch.summary import read_summary  # noqa: E402
from d3human_addon.core.batch.task import TaskOptions, run_sequence  # noqa: E402

GARMENTS = ("tshirt-shorts", "longsleeve-pants", "dress")


def synth(folder: Path, garment: str, frames: int, resolution: int) -> None:
    if (folder / "sequence.json").is_file():
        return
    code = cli_main(["synth", str(folder), "--garment", garment, "--frames", str(frames),
                     "--resolution", str(resolution), "--samples", "4", "--motion", "turn",
                     "--overwrite"])
    if code != 0:
        raise SystemExit(f"synth failed for {garment}")


def settings_of(args) -> list[str]:
    return [f"resolution={args.resolution}", "frames_per_step=2", "grid.cell=0.03",
            "grid.margin=0.09", f"steps={args.steps}"]


def sequential(manifest: Path, out: Path, args, cores: int) -> dict:
    """Every sequence in turn in this process, torch on every core."""
    from d3human_addon.core.config import merge_overrides

    entries = read_manifest(manifest, stages="template",
                            overrides=merge_overrides(settings_of(args)))
    options = TaskOptions(device="cpu", threads=cores, checkpoint_every=0,
                          eval_samples=args.eval_samples)
    started = time.perf_counter()
    per_seq = {}
    for entry in entries:
        outcome = run_sequence(entry, out / entry.name, options)
        if outcome["status"] != "done":
            raise SystemExit(f"{entry.name}: {outcome['error']}")
        per_seq[entry.name] = outcome["wall_s"]
    return {"wall_s": time.perf_counter() - started, "per_seq": per_seq}


def batch(manifest: Path, out: Path, args, cpus_per_job: int) -> dict:
    """`d3human batch` as a user runs it (a fresh process, a fresh local Ray instance)."""
    command = [sys.executable, "-m", "d3human_addon.cli", "batch", str(manifest), "--out",
               str(out), "--stages", "template", "--cpus-per-job", str(cpus_per_job),
               "--checkpoint-every", "0", "--eval-samples", str(args.eval_samples)]
    for item in settings_of(args):
        command += ["--set", item]
    # Ray runs its workers at niceness 15; at the baseline's priority instead, other load on
    # a shared machine does not favour the baseline (on an idle machine it changes nothing).
    env = {**os.environ, "RAY_worker_niceness": "0"}
    started = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - started
    if result.returncode != 0:
        raise SystemExit(f"batch failed:\n{result.stdout}\n{result.stderr}")
    rows = read_summary(out / "summary.csv")
    bad = [r for r in rows if r["status"] != "done"]
    if bad:
        raise SystemExit(f"batch rows not done: {bad}")
    return {"wall_s": wall, "per_seq": {r["sequence"]: float(r["wall_s"]) for r in rows}}


def ray_overhead() -> dict:
    """A bare local Ray start, one empty task (worker start included), and the stop."""
    import ray

    started = time.perf_counter()
    ray.init(address="local", include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    init_s = time.perf_counter() - started
    started = time.perf_counter()
    ray.get(ray.remote(lambda: None).remote())
    task_s = time.perf_counter() - started
    started = time.perf_counter()
    ray.shutdown()
    return {"init_s": init_s, "first_task_s": task_s, "shutdown_s": time.perf_counter() - started}


def stage_timings(out: Path) -> dict:
    """Mean of stage 1's own phase timings over the sequences in `out`."""
    phases: dict[str, list[float]] = {}
    for info_path in sorted(out.glob("*/result.json")):
        timings = json.loads(info_path.read_text())["timings"]["template"]
        for key in ("setup_s", "optimize_s", "extract_s", "write_s", "total_s"):
            phases.setdefault(key, []).append(float(timings.get(key, 0.0)))
    return {k: sum(v) / len(v) for k, v in phases.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--eval-samples", type=int, default=20_000)
    parser.add_argument("--cpus-per-job", type=int, default=1)
    parser.add_argument("--work", default=os.path.join(tempfile.gettempdir(),
                                                       "d3human_bench_batch"))
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    work = Path(args.work)
    seqs = work / "sequences"
    for garment in GARMENTS:
        synth(seqs / garment, garment, args.frames, args.resolution)
    manifest = work / "manifest.txt"
    manifest.write_text("".join(f"sequences/{g}\n" for g in GARMENTS))
    runs = {}
    for name, fn in (("sequential", lambda out: sequential(manifest, out, args, cores)),
                     (f"batch, {args.cpus_per_job} CPU/job",
                      lambda out: batch(manifest, out, args, args.cpus_per_job)),
                     (f"batch, {cores} CPU/job", lambda out: batch(manifest, out, args, cores))):
        out = work / f"results_{len(runs)}"
        shutil.rmtree(out, ignore_errors=True)
        runs[name] = dict(fn(out), phases=stage_timings(out))
    overhead = ray_overhead()

    print(f"## d3human batch: {len(GARMENTS)} sequences, {args.frames} frames at "
          f"{args.resolution} px, {args.steps} steps, stage 1 + scoring\n")
    print(f"{platform.processor() or platform.machine()}, {cores} cores, "
          f"Python {platform.python_version()}\n")
    print("| run | wall (s) | ratio to sequential | per sequence (s) | stage 1 setup / "
          "optimize / extract (s) | rest: worker, validation, scoring (s) |")
    print("|---|---|---|---|---|---|")
    base = runs["sequential"]["wall_s"]
    for name, run in runs.items():
        per = sum(run["per_seq"].values()) / len(run["per_seq"])
        ph = run["phases"]
        print(f"| {name} | {run['wall_s']:.1f} | {run['wall_s'] / base:.2f} | {per:.1f} | "
              f"{ph.get('setup_s', 0):.1f} / {ph.get('optimize_s', 0):.1f} / "
              f"{ph.get('extract_s', 0):.1f} | {per - ph.get('total_s', 0):.1f} |")
    print(f"\nRay alone: start {overhead['init_s']:.1f} s, first (empty) task "
          f"{overhead['first_task_s']:.2f} s, stop {overhead['shutdown_s']:.1f} s.")


if __name__ == "__main__":
    main()
