"""Benchmark of stage 1 (template): per-phase time, peak memory and accuracy; prints markdown.

    .venv/bin/python bench/template.py [--garments tshirt-shorts,longsleeve-pants,dress]
                                       [--frames 24] [--resolution 256] [--profile quick]
                                       [--steps N] [--threads 2] [--work DIR]

For each garment: `d3human synth` (default estimator-like motion noise), the reconstruction
with the profile (in-process, so peak memory is this process's), then `eval` against the
ground truth. The reconstruction never reads ground_truth/. Adds standard on CUDA when
available (`--cuda`). Times on a shared machine are noisy: compare rows of one run only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# d3human_addon.core first: it sets the OpenMP wait policy before torch loads.
import d3human_addon.core  # noqa: E402,F401
import torch  # noqa: E402

from d3human_addon.core.eval.evaluate import evaluate  # noqa: E402
from d3human_addon.core.recon.request import ReconstructRequest, make_job  # noqa: E402
from sequences import GARMENTS, synth_sequence  # noqa: E402  (bench/ is the script's folder)



def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def reconstruct(seq: Path, out: Path, profile: str, device: str, overrides: dict) -> dict:
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    started = time.perf_counter()
    make_job(ReconstructRequest(seq, out, profile, stages="template", overrides=overrides,
                                device=device, checkpoint_every=0)).run()
    wall = time.perf_counter() - started
    result = json.loads((out / "result.json").read_text())
    timings = result["timings"]["template"]
    row = {"wall_s": wall, **timings, "peak_rss_mb": peak_rss_mb()}
    if device == "cuda":
        row["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2 ** 20
    row["meshes"] = result["meshes"]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garments", default=",".join(GARMENTS))
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--steps", type=int, default=0, help="override the profile's steps")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cuda", action="store_true", help="also run 'standard' on CUDA")
    parser.add_argument("--work", default="bench_template_work")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    work = Path(args.work)
    overrides = {"steps": args.steps} if args.steps else {}
    runs = [(args.profile, "cpu")]
    if args.cuda and torch.cuda.is_available():
        runs.append(("standard", "cuda"))
    print(f"# stage 1 (template) benchmark\n\n{platform.processor() or platform.machine()}, "
          f"torch {torch.__version__}, {args.threads} CPU threads, {args.frames} frames at "
          f"{args.resolution} px\n")
    print("| garment | profile | device | setup s | optimize s | s/step | extract s | write s "
          "| wall s | peak MiB | CD all | CD cloth | CD body | base all | base cloth | "
          "base body | loops | body closed |")
    print("|" + "---|" * 18)
    for garment in args.garments.split(","):
        seq = synth_sequence(work, garment, args.frames, args.resolution)
        for profile, device in runs:
            out = work / f"result_{garment}_{profile}_{device}"
            row = reconstruct(seq, out, profile, device, overrides)
            scores = evaluate(out, seq)
            cd, base = scores["cd_mm"], scores["baseline_cd_mm"]
            mem = row.get("peak_cuda_mb", row["peak_rss_mb"])
            meshes = row["meshes"]
            closed = meshes["body"]["watertight"] and meshes["body"]["manifold"]
            print(f"| {garment} | {profile} | {device} | {row['setup_s']:.1f} | "
                  f"{row['optimize_s']:.1f} | {row['s_per_step']:.3f} | {row['extract_s']:.1f} | "
                  f"{row['write_s']:.1f} | {row['wall_s']:.1f} | {mem:.0f} | "
                  f"{cd['all']:.1f} | {cd['cloth']:.1f} | {cd['body']:.1f} | {base['all']:.1f} | "
                  f"{base['cloth']:.1f} | {base['body']:.1f} | "
                  f"{meshes['cloth']['boundary_loops']} | {closed} |", flush=True)


if __name__ == "__main__":
    main()
