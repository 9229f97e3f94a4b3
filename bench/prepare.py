"""Accuracy and speed of `d3human prepare` on synthetic sequences (video.mp4 only).

For each garment: `d3human synth` (skipped when the folder exists), `prepare` on its
video.mp4 alone, then a score against the ground truth (core.prepare.scoring): person-mask
IoU, clothing-label IoU, body-label IoU, mean 3D joint error of the fitted anny body after
one similarity transform per sequence. Prints a markdown table.

    .venv/bin/python bench/prepare.py [--frames 24] [--resolution 256] [--fov DEG]
                                      [--workdir /tmp/d3human_bench_prepare] [--motion turn]

Acceptance bars (the issue): person IoU >= 0.95, clothing IoU >= 0.80, joints <= 40 mm.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GARMENTS = ("tshirt-shorts", "longsleeve-pants", "dress")


def synth(folder: Path, garment: str, frames: int, resolution: int, motion: str,
          seed: int) -> None:
    if (folder / "video.mp4").is_file():
        return
    cmd = [sys.executable, "-m", "d3human_addon.cli", "synth", str(folder), "--garment",
           garment, "--frames", str(frames), "--resolution", str(resolution), "--motion",
           motion, "--seed", str(seed)]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--motion", default="turn")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fov", type=float, default=None,
                        help="passed to prepare (default: prepare's assumed 60 degrees; the "
                             "synthetic camera's is 45)")
    parser.add_argument("--garments", default=",".join(GARMENTS))
    parser.add_argument("--workdir", default="/tmp/d3human_bench_prepare")
    args = parser.parse_args()


    from d3human_addon.core.prepare import PrepareSettings, prepare_sequence
    from d3human_addon.core.prepare.scoring import score

    work = Path(args.workdir)
    rows = []
    for garment in args.garments.split(","):
        tag = f"{garment}-{args.motion}-{args.frames}f-{args.resolution}px-s{args.seed}"
        seq = work / "synth" / tag
        synth(seq, garment, args.frames, args.resolution, args.motion, args.seed)
        out = work / "prepared" / f"{tag}-fov{args.fov or 'default'}"
        settings = PrepareSettings(**({"fov_deg": args.fov} if args.fov else {}))
        tic = time.perf_counter()
        prepare_sequence(seq / "video.mp4", out, settings, overwrite=True)
        seconds = time.perf_counter() - tic
        result = score(out, seq)
        result.update(garment=garment, seconds=seconds)
        rows.append(result)
        print(json.dumps({k: v for k, v in result.items() if k != "per_joint_mm"}),
              file=sys.stderr, flush=True)

    print(f"\nprepare on `d3human synth` videos ({args.motion}, {args.frames} frames, "
          f"{args.resolution} px, fov {args.fov or '60 (default; synth uses 45)'})\n")
    print("| garment | person IoU | clothing IoU | body IoU | joint error (mm) | "
          "worst frame (mm) | time (s) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['garment']} | {r['person_iou']:.3f} | {r['cloth_iou']:.3f} | "
              f"{r['body_iou']:.3f} | {r['joint_error_mm']:.1f} | "
              f"{r['max_frame_joint_error_mm']:.1f} | {r['seconds']:.0f} |")
    print("\nbars: person IoU >= 0.95, clothing IoU >= 0.80, joint error <= 40 mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
