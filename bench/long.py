"""Long clips: wall time, peak memory and accuracy against the clip's length; prints markdown.

    .venv/bin/python bench/long.py [--sequence SEQ] [--frames 24,96,240] [--stages template]
                                   [--set KEY=VALUE ...] [--profile quick] [--threads 0]
                                   [--device cpu]
                                   [--eval-frames 24] [--samples 50000] [--out DIR] [--rerun]
                                   [--garment tshirt-shorts] [--resolution 256] [--seed 0]

One motion, several lengths: the longest clip is `--sequence` (a synthetic sequence with
ground_truth/), or, without it, `d3human synth --frames MAX --dynamics sim --motion-noise
drift --inputs masks` (the realistic tier's flags; `--garment`, `--resolution`, `--seed`)
written into OUT. Each shorter clip is a subset of it (`core.io.subsample`, frame i is
source frame floor(i * MAX / N): every (MAX / N)-th frame when N divides MAX), so every
length covers the same motion and the shorter ones are sparser in time.

Per clip: `d3human reconstruct --device DEVICE --stages STAGES --overwrite` (the --set items
and --threads passed on) as a child process, whose wall time and peak resident memory
(os.wait4's rusage: the child and anything it waited for) are recorded, then `d3human eval
--no-baseline --per-frame` on at most --eval-frames evenly spaced frames (0:N:step) with
--samples samples. The table: wall time, each stage's own time from result.json, peak RSS,
CD all / cloth / body (mm) averaged over the scored frames, and the spread over them of the
per-frame CD all (min / median / max).

OUT holds the clips (clip_N), and per row, named N[_full][_PROFILE][_SETS], its result
(result_NAME), logs and run record (runs/NAME.json); a row whose record was made by the
same commands is reused unless --rerun, so a table can be re-printed or extended. The
environment (OMP_NUM_THREADS) and niceness pass to the children. Times on a shared machine
are noisy: compare rows of one run only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from d3human_addon.core.errors import InputError  # noqa: E402
from d3human_addon.core.io.subsample import (evenly_spaced_frames,  # noqa: E402
                                             subsample_sequence)
from sequences import ROOT, synth_sequence  # noqa: E402  (bench/'s folder)

GT_FRAMES = Path("ground_truth") / "frames"
REALISTIC = {"dynamics": "sim", "motion_noise": "drift", "inputs": "masks"}


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "d3human_addon.cli", *args]


def run_child(command: list[str], log: Path) -> tuple[float, float]:
    """Run `command` with its output in `log`: (wall seconds, peak RSS in GiB)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as fh:
        started = time.perf_counter()
        child = subprocess.Popen(command, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT)
        # wait4 gives this child's own rusage (RUSAGE_CHILDREN would be the largest of all
        # children so far, so a short clip after a long one would report the long one's).
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - started
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        tail = log.read_text(errors="replace")[-3000:]
        raise SystemExit(f"{' '.join(command[2:4])} failed (exit {child.returncode}), "
                         f"{log}:\n{tail}")
    kib = usage.ru_maxrss / (1024.0 if sys.platform == "darwin" else 1.0)  # macOS: bytes
    return wall, kib / 2 ** 20


def clip_of(source: Path, total: int, frames: int, out: Path) -> Path:
    """The `frames`-frame subset of `source` (reused when it holds the same frames)."""
    if frames == total:
        return source
    chosen = evenly_spaced_frames(total, frames)
    clip = out / f"clip_{frames}"
    try:
        subset = json.loads((clip / "sequence.json").read_text())["import"]["subset"]
        if subset["source"] == str(source.resolve()) and subset["frames"] == chosen:
            return clip
    except (OSError, ValueError, KeyError, TypeError):
        pass
    record = subsample_sequence(source, clip, frames=chosen, overwrite=True)
    if record["left_out"]:
        print(f"clip_{frames}: left out {', '.join(record['left_out'])}", file=sys.stderr)
    return clip


def run_name(args, frames: int) -> str:
    """`N[_full][_PROFILE][_DEVICE][_SETS]`: rows of different settings keep their own
    folders."""
    tag = "_full" if "detail" in args.stages else ""
    tag += "" if args.profile == "quick" else f"_{args.profile}"
    tag += "" if args.device == "cpu" else f"_{args.device}"
    tag += "".join("_" + re.sub(r"[^A-Za-z0-9.-]", "-", s.replace("=", "-")) for s in args.set)
    return f"{frames}{tag}"


def run_one(args, clip: Path, frames: int, out: Path) -> dict:
    """Reconstruct and score one clip; the row of the table (reused when recorded)."""
    name = run_name(args, frames)
    result, record_path = out / f"result_{name}", out / "runs" / f"{name}.json"
    step = math.ceil(frames / args.eval_frames)
    scores = out / "runs" / f"eval_{name}.json"
    recon = cli("reconstruct", str(clip), "--out", str(result), "--stages", args.stages,
                "--profile", args.profile, "--device", args.device, "--threads", str(args.threads),
                "--overwrite", *[item for s in args.set for item in ("--set", s)])
    score = cli("eval", str(result), "--gt", str(clip), "--frames", f"0:{frames}:{step}",
                "--samples", str(args.samples), "--per-frame", "--no-baseline",
                "--out", str(scores))
    commands = {"reconstruct": recon[1:], "eval": score[1:]}
    if not args.rerun and record_path.is_file() and scores.is_file():
        record = json.loads(record_path.read_text())
        if record.get("commands") == commands:
            return record
    print(f"{name}: reconstructing {frames} frames ...", file=sys.stderr, flush=True)
    wall, rss = run_child(recon, out / "logs" / f"reconstruct_{name}.txt")
    print(f"{name}: {wall:.0f} s, scoring ...", file=sys.stderr, flush=True)
    eval_wall, _ = run_child(score, out / "logs" / f"eval_{name}.txt")
    report = json.loads(scores.read_text())
    timings = json.loads((result / "result.json").read_text())["timings"]
    per_frame = [f["cd_mm"]["all"] for f in report["per_frame"]]
    record = {"commands": commands, "frames": frames, "sets": args.set, "wall_s": wall,
              "peak_rss_gib": rss, "eval_s": eval_wall, "stage_s": {
                  stage: t.get("total_s") for stage, t in timings.items()},
              "s_per_step": timings.get("template", {}).get("s_per_step"),
              "scored_frames": report["frames"], "cd_mm": report["cd_mm"],
              "per_frame_all_mm": {"min": float(np.min(per_frame)),
                                   "median": float(np.median(per_frame)),
                                   "max": float(np.max(per_frame))}}
    record_path.parent.mkdir(parents=True, exist_ok=True)
    record_path.write_text(json.dumps(record, indent=2) + "\n")
    return record


def _seconds(value) -> str:
    return "-" if value is None else f"{value:.0f}"


def print_table(args, source: Path, total: int, rows: list[dict]) -> None:
    sets = " ".join(f"`{s}`" for s in args.set) or "none"
    print(f"## long clips: stage{'s 1 + 2' if 'detail' in args.stages else ' 1'}, "
          f"profile {args.profile}, {args.device}\n")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"--threads {args.threads}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '-')}"
          f"; source {source} ({total} frames); clip of N frames = every {total}/N-th "
          f"source frame; --set: {sets}; CD over at most {args.eval_frames} evenly spaced "
          f"frames, {args.samples} samples\n")
    print("| frames | spacing | wall min | stage 1 s | stage 2 s | s/step | peak RSS GiB | "
          "scored frames | CD all | CD cloth | CD body | per-frame CD all min / median / max |")
    print("|" + "---|" * 12)
    for r in rows:
        cd, spread, stage = r["cd_mm"], r["per_frame_all_mm"], r["stage_s"]
        scored = r["scored_frames"]
        every = f"every {scored[1] - scored[0]}" if len(scored) > 1 else "1"
        print(f"| {r['frames']} | {total / r['frames']:.3g} | {r['wall_s'] / 60:.1f} | "
              f"{_seconds(stage.get('template'))} | {_seconds(stage.get('detail'))} | "
              f"{r['s_per_step'] or float('nan'):.2f} | {r['peak_rss_gib']:.2f} | "
              f"{len(scored)} ({every}) | {cd['all']:.2f} | {cd['cloth']:.2f} | "
              f"{cd['body']:.2f} | {spread['min']:.2f} / {spread['median']:.2f} / "
              f"{spread['max']:.2f} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequence", default=None, metavar="SEQ",
                        help="an existing synthetic sequence (with ground_truth/) of at least "
                             "the longest --frames; default: synthesise one into --out")
    parser.add_argument("--frames", default="24,96,240",
                        help="clip lengths, comma-separated (default 24,96,240)")
    parser.add_argument("--stages", default="template",
                        help="template (default) or template,detail")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="passed to every reconstruct (repeatable)")
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--device", default="cpu", help="reconstruct's --device (cpu, cuda)")
    parser.add_argument("--threads", type=int, default=0,
                        help="reconstruct's --threads (0: torch's default)")
    parser.add_argument("--eval-frames", type=int, default=24,
                        help="score at most this many evenly spaced frames per clip")
    parser.add_argument("--samples", type=int, default=50_000, help="eval's --samples")
    parser.add_argument("--garment", default="tshirt-shorts", help="synth's, without --sequence")
    parser.add_argument("--resolution", type=int, default=256, help="synth's, without --sequence")
    parser.add_argument("--seed", type=int, default=0, help="synth's, without --sequence")
    parser.add_argument("--out", default="bench_long_work", help="work folder")
    parser.add_argument("--rerun", action="store_true", help="rerun rows already recorded")
    args = parser.parse_args()
    try:
        lengths = sorted({int(f) for f in args.frames.split(",") if f.strip()})
    except ValueError:
        parser.error(f"--frames {args.frames!r}: expected integers separated by commas")
    if not lengths or lengths[0] < 1:
        parser.error("--frames: one or more clip lengths of at least 1 frame")
    if args.stages not in ("template", "template,detail"):
        parser.error("--stages: template or template,detail")
    if args.eval_frames < 1:
        parser.error("--eval-frames: at least 1")
    out = Path(args.out)
    if args.sequence:
        source = Path(args.sequence)
        if not (source / GT_FRAMES).is_dir():
            parser.error(f"--sequence {source}: no {GT_FRAMES}/ (a synthetic sequence is "
                         "needed for the scores)")
    else:
        print(f"synthesising {lengths[-1]} frames ...", file=sys.stderr, flush=True)
        source = synth_sequence(out, args.garment, lengths[-1], args.resolution,
                                seed=args.seed, **REALISTIC)
    total = int(json.loads((source / "sequence.json").read_text())["frames"])
    if lengths[-1] > total:
        parser.error(f"--frames {lengths[-1]}: {source} has only {total} frames")
    rows = []
    try:
        for frames in lengths:
            rows.append(run_one(args, clip_of(source, total, frames, out), frames, out))
    except InputError as exc:
        raise SystemExit(f"bench/long.py: {exc}") from None
    print_table(args, source, total, rows)


if __name__ == "__main__":
    main()
