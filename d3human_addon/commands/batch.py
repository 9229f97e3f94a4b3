"""`d3human batch MANIFEST --out RESULTS_DIR`: reconstruct many sequences as Ray tasks.

Without --address a Ray instance starts on this machine; with it the batch joins a running
cluster (every node must see MANIFEST's folders and RESULTS_DIR at the same paths, and have
d3human installed; see docs/batch.md). Finished sequences are skipped, interrupted ones
resume from their checkpoints; RESULTS_DIR/summary.csv lists every sequence's outcome.
"""

from __future__ import annotations

import argparse
import os
import sys

from ..core.io.report import printable

HELP = "reconstruct every sequence of a manifest as Ray tasks (local or on a cluster)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("manifest", metavar="MANIFEST",
                        help="text file: one sequence folder per line, or a JSON object "
                             "{\"path\": ..., \"profile\": ..., \"set\": {...}} per line")
    parser.add_argument("--out", required=True, metavar="RESULTS_DIR",
                        help="results go to RESULTS_DIR/<sequence folder name>/")
    parser.add_argument("--address", default=None,
                        help="Ray cluster to join: auto, ray://host:port or host:port "
                             "(default: start Ray on this machine)")
    parser.add_argument("--gpus-per-job", type=float, default=None, metavar="N",
                        help="GPUs per sequence; fractions share a GPU (default: 1 when the "
                             "cluster has GPUs, else 0 and the CPU)")
    parser.add_argument("--cpus-per-job", type=float, default=1.0, metavar="N",
                        help="CPUs per sequence, also its torch thread count (default 1)")
    parser.add_argument("--num-cpus", type=int, default=None, metavar="N",
                        help="CPUs of the local Ray instance (default: all; ignored with "
                             "--address)")
    parser.add_argument("--profile", default="quick", help="quick | standard | high")
    parser.add_argument("--stages", default=None,
                        help="comma-separated stages (default: those of d3human reconstruct)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting for every sequence, e.g. steps=200 "
                             "(repeatable; a manifest line's own 'set' goes on top)")
    parser.add_argument("--retries", type=int, default=1,
                        help="re-runs of a sequence after an error that may pass (default 1; "
                             "validation errors are never retried)")
    parser.add_argument("--checkpoint-every", type=int, default=100, metavar="STEPS")
    parser.add_argument("--eval-samples", type=int, default=20_000, metavar="N",
                        help="surface samples per mesh for the Chamfer distance of sequences "
                             "with ground truth (default 20000; d3human eval uses 100000; "
                             "0: do not score)")
    parser.add_argument("--body-model-path", default=None,
                        help="SMPL/SMPL-X model file (same path on every node)")
    parser.add_argument("--perceptual-weights", default=None, metavar="FILE_OR_FOLDER",
                        help="MobileNetV2 weights for stage 2 (same path on every node)")
    parser.add_argument("--strict", action="store_true",
                        help="exit with code 1 when any sequence failed")


def _default_stages() -> str:
    """The stages `d3human reconstruct` runs when none are named."""
    from ..core.recon.request import STAGES

    return ",".join(STAGES)


def _absolute(path: str | None) -> str | None:
    """Workers resolve paths in their own working folder: send them absolute."""
    return os.path.abspath(path) if path else None


def _status_line(update) -> str:
    row = update.row
    if row is None:
        return f"[retry]   {update.entry.name}: {update.message}"
    if row.status == "failed":
        return f"[failed]  {row.sequence}: {row.error}"
    cd = f", CD {row.cd_all_mm:.2f} mm" if row.cd_all_mm is not None else ""
    if row.status == "skipped":
        return f"[skipped] {row.sequence}: already finished{cd}"
    return f"[done]    {row.sequence}: {row.wall_s:.1f} s on {row.device}{cd}"


def _follow(updates, rows: dict, bar) -> None:
    """Consume the driver's updates into `rows` ({name: Row}), showing each on the way."""
    for update in updates:
        bar.write(printable(_status_line(update)), file=sys.stderr)
        if update.row is not None:
            rows[update.entry.name] = update.row
            bar.update(1)


def run(args) -> int:
    from tqdm import tqdm

    from ..core.batch import BatchSettings, Row, connect, import_ray, read_manifest, stream
    from ..core.batch.summary import counts, format_table, write_summary
    from ..core.config import merge_overrides

    ray = import_ray()
    entries = read_manifest(args.manifest, profile=args.profile,
                            stages=args.stages or _default_stages(),
                            overrides=merge_overrides(args.set))
    settings = BatchSettings(gpus_per_job=args.gpus_per_job, cpus_per_job=args.cpus_per_job,
                             retries=max(0, args.retries),
                             checkpoint_every=args.checkpoint_every,
                             eval_samples=args.eval_samples,
                             body_model_path=_absolute(args.body_model_path),
                             perceptual_weights=_absolute(args.perceptual_weights))
    started_here = connect(ray, args.address, local_cpus=args.num_cpus)
    bar = tqdm(total=len(entries), unit="seq", desc="batch", dynamic_ncols=True,
               file=sys.stderr, disable=None)
    updates = stream(entries, args.out, settings)
    rows: dict = {}
    interrupted = False
    try:
        _follow(updates, rows, bar)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        updates.close()  # cancels what still runs (the tasks keep their checkpoints)
        if started_here:
            ray.shutdown()
    final = [rows.get(e.name) or Row(e.name, "failed", error="interrupted; run the same "
                                     "command again to resume") for e in entries]
    summary_path = os.path.join(args.out, "summary.csv")
    write_summary(summary_path, final)
    print(printable(format_table(final), keep_newlines=True))
    tally = counts(final)
    print(f"{tally['done']} done, {tally['failed']} failed, {tally['skipped']} skipped; "
          f"summary: {printable(summary_path)}")
    if interrupted:
        print("d3human batch: interrupted; run the same command to resume", file=sys.stderr)
        return 130
    return 1 if args.strict and tally["failed"] else 0
