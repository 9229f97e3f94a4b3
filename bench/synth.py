"""Benchmark `d3human synth`: seconds per frame and peak memory at 256 and 512 px.

    .venv/bin/python bench/synth.py [--frames 8] [--resolutions 256 512] [--garments ...]

Each configuration runs in a fresh interpreter (so its peak RSS is its own) and reports:
prepare (body, garment, motion, posing; once per sequence), Cycles RGB and data renders per
frame, the rest (PLY/PNG/video writing) per frame, and peak resident memory. CPU timings on
a shared machine are noisy: compare runs made back to back.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = """
import json, resource, sys, tempfile, time
from d3human_addon.core.synth.sequence import SynthConfig, prepare, write_sequence
from d3human_addon.scene.render_synth import render_sequence
garment, frames, resolution, threads, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
tic = time.perf_counter()
data = prepare(SynthConfig(garment=garment, frames=frames, resolution=resolution, threads=threads))
prepare_s = time.perf_counter() - tic
tic = time.perf_counter()
info = write_sequence(out, data, render_sequence)
total = time.perf_counter() - tic
render = info["render"]
print(json.dumps({"prepare_s": prepare_s, "per_frame_s": total / frames,
                  "rgb_s": render["rgb_seconds"] / frames, "data_s": render["data_seconds"] / frames,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  "cloth_vertices": info["stats"]["cloth_vertices"]}))
"""


def run_one(garment: str, frames: int, resolution: int, threads: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        result = subprocess.run(
            [sys.executable, "-c", CHILD, garment, str(frames), str(resolution), str(threads),
             os.path.join(tmp, "seq")], cwd=ROOT, capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"synth {garment} {resolution}px failed:\n{result.stderr[-3000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--resolutions", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--garments", nargs="+", default=["tshirt-shorts", "dress"])
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    header = (f"{'garment':<18}{'px':>6}{'frames':>8}{'prepare s':>11}{'s/frame':>9}"
              f"{'rgb s':>8}{'data s':>8}{'other s':>9}{'peak MB':>9}")
    print(header)
    print("-" * len(header))
    for garment in args.garments:
        for resolution in args.resolutions:
            r = run_one(garment, args.frames, resolution, args.threads)
            other = r["per_frame_s"] - r["rgb_s"] - r["data_s"]
            print(f"{garment:<18}{resolution:>6}{args.frames:>8}{r['prepare_s']:>11.2f}"
                  f"{r['per_frame_s']:>9.2f}{r['rgb_s']:>8.2f}{r['data_s']:>8.2f}{other:>9.2f}"
                  f"{r['peak_mb']:>9.0f}", flush=True)


if __name__ == "__main__":
    main()
