"""`d3human prepare` on a long full-HD clip: wall time, peak memory, time per stage.

    .venv/bin/python bench/prepare_long.py [--video CLIP] [--frames 300] [--size 1920x1080]
                                           [--resolution PX] [--out DIR]

Without --video the clip is made from a `d3human synth` video (tshirt-shorts, 48 frames of
the turn, 512 px, in OUT): each frame scaled to the canvas height and centred on a canvas of
--size filled with the frame's corner colour, played forwards and backwards until --frames
frames (so the person turns back and forth), written as mp4v at the synthetic frame rate.
Then `d3human prepare CLIP --out OUT/seq --overwrite` as a child process (its wall time and
peak resident memory from os.wait4, as bench/long.py), and the stage times prepare records
in prepare_report.json. Prints one markdown row per run. Acceptance (whole-clips issue):
a 300-frame 1080p clip in <= 10 minutes and <= 3 GB on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from long import cli, run_child  # noqa: E402  (bench/'s folder)
from sequences import synth_sequence  # noqa: E402


def long_clip(source: Path, out: Path, frames: int, size: tuple[int, int]) -> Path:
    """`source` played forwards and backwards to `frames` frames on a (W, H) canvas."""
    capture = cv2.VideoCapture(str(source))
    fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
    decoded = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        decoded.append(frame)
    capture.release()
    if len(decoded) < 2:
        raise SystemExit(f"{source}: fewer than 2 frames decoded")
    width, height = size
    scale = height / decoded[0].shape[0]
    inner = (min(width, round(decoded[0].shape[1] * scale)), height)
    left = (width - inner[0]) // 2
    cycle = decoded + decoded[-2:0:-1]
    tmp = out.with_name(out.stem + ".partial" + out.suffix)
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    try:
        for i in range(frames):
            frame = cycle[i % len(cycle)]
            canvas = np.empty((height, width, 3), np.uint8)
            canvas[:] = frame[0, 0]
            canvas[:, left:left + inner[0]] = cv2.resize(frame, inner,
                                                         interpolation=cv2.INTER_CUBIC)
            writer.write(canvas)
    finally:
        writer.release()
    os.replace(tmp, out)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--video", default=None, help="the clip (default: made from synth)")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--size", default="1920x1080", help="canvas WxH of the made clip")
    parser.add_argument("--resolution", type=int, default=None, help="prepare's --resolution")
    parser.add_argument("--out", default="bench_prepare_long_work", help="work folder")
    args = parser.parse_args()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    if args.video:
        video = Path(args.video).resolve()
    else:
        try:
            size = tuple(int(v) for v in args.size.lower().split("x"))
        except ValueError:
            parser.error(f"--size {args.size!r}: expected WIDTHxHEIGHT")
        if len(size) != 2 or min(size) < 16:
            parser.error(f"--size {args.size!r}: expected WIDTHxHEIGHT, each at least 16")
        video = out / f"clip_{args.frames}_{size[0]}x{size[1]}.mp4"
        if not video.is_file():
            source = synth_sequence(out, "tshirt-shorts", 48, 512)
            long_clip(source / "video.mp4", video, args.frames, size)
    seq = out / "seq"
    command = cli("prepare", str(video), "--out", str(seq), "--overwrite")
    if args.resolution:
        command += ["--resolution", str(args.resolution)]
    print(f"prepare {video.name} ...", file=sys.stderr, flush=True)
    wall, rss = run_child(command, out / "prepare_log.txt")
    report = json.loads((seq / "prepare_report.json").read_text())
    meta = json.loads((seq / "sequence.json").read_text())
    capture = cv2.VideoCapture(str(video))
    shape = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
             int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    capture.release()
    stages = report.get("timings_s", {})
    print(f"## prepare, long clip\n\n{platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '-')}\n")
    names = list(stages)
    print("| video | frames in / out | working px | wall min | peak RSS GiB | "
          + " | ".join(f"{n} s" for n in names) + " |")
    print("|" + "---|" * (5 + len(names)))
    summary = report["summary"]
    print(f"| {shape[0]}x{shape[1]} | {summary['frames_in']} / {summary['frames_out']} | "
          f"{meta['width']}x{meta['height']} | {wall / 60:.1f} | {rss:.2f} | "
          + " | ".join(f"{stages[n]:.0f}" for n in names) + " |")


if __name__ == "__main__":
    main()
