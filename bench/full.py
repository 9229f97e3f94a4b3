"""Benchmark of the full pipeline (template + detail) against the template alone; prints markdown.

    .venv/bin/python bench/full.py [--garments tshirt-shorts,longsleeve-pants,dress]
                                   [--frames 24] [--resolution 256] [--profile quick]
                                   [--device cpu] [--threads 2] [--work DIR]
                                   [--template-steps N] [--detail-steps N]

For each garment: `d3human synth` (motion turn, with normals, estimator-like motion noise),
stage 1 into RESULT_template, then a copy of it through stage 2 into RESULT_full (the same
stage-1 result, so the comparison isolates stage 2; stage 1 is deterministic, so this equals
`--stages template` against `--stages template,detail`), `eval` of both against the ground
truth, and the acceptance checks: CD all <= 8 mm, full at least 10% below template, clothing
with open boundaries, no clothing vertex inside the body in any frame (exact body SDF). The
reconstruction never reads ground_truth/. Times on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# d3human_addon.core first: it sets the OpenMP wait policy before torch loads.
import d3human_addon.core  # noqa: E402,F401
import torch  # noqa: E402

from d3human_addon.core.eval.evaluate import evaluate  # noqa: E402
from d3human_addon.core.io.ply import read_mesh  # noqa: E402
from d3human_addon.core.io.result import (FRAMES_DIR, available_frames,  # noqa: E402
                                          frame_mesh_path)
from d3human_addon.core.geometry.regions import boundary_loops  # noqa: E402
from d3human_addon.core.geometry.sdf import MeshSDF  # noqa: E402
from d3human_addon.core.recon.request import ReconstructRequest, make_job  # noqa: E402
from sequences import GARMENTS, synth_turn  # noqa: E402  (bench/ is the script's folder)

CD_LIMIT_MM = 8.0
MIN_GAIN = 0.10


def penetration(result: Path) -> tuple[int, int, float]:
    """(clothing vertices inside the body summed over frames, frames with any, min distance mm)."""
    inside, frames_hit, low = 0, 0, float("inf")
    frames = result / FRAMES_DIR
    for i in available_frames(frames):
        bv, bf = read_mesh(frame_mesh_path(frames, "body", i))
        cv, _ = read_mesh(frame_mesh_path(frames, "cloth", i))
        d = MeshSDF(bv, bf)(cv)
        inside += int((d < 0).sum())
        frames_hit += int((d < 0).any())
        low = min(low, float(d.min()) * 1e3)
    return inside, frames_hit, low


def run_template(seq: Path, out: Path, profile: str, device: str, steps: int) -> float:
    started = time.perf_counter()
    if not (out / "stage_template.done").is_file():
        overrides = {"steps": steps} if steps else {}
        make_job(ReconstructRequest(seq, out, profile, stages="template", overrides=overrides,
                                    device=device, checkpoint_every=0)).run()
    return time.perf_counter() - started


def run_detail(seq: Path, template: Path, out: Path, profile: str, device: str,
               steps: int) -> float:
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(template, out)
    started = time.perf_counter()  # validation included, as stage 2 alone once did
    make_job(ReconstructRequest(seq, out, profile, stages="detail",
                                overrides={"detail": {"steps": steps}} if steps else {},
                                device=device, checkpoint_every=0)).run()
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garments", default=",".join(GARMENTS))
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--template-steps", type=int, default=0, help="override stage 1's steps")
    parser.add_argument("--detail-steps", type=int, default=0, help="override stage 2's steps")
    parser.add_argument("--work", default="bench_full_work")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    work = Path(args.work)
    device_name = (torch.cuda.get_device_name() if args.device.startswith("cuda")
                   else platform.processor() or platform.machine())
    print(f"# full pipeline benchmark (template vs template + detail)\n\n{device_name} "
          f"({args.device}), torch {torch.__version__}, {args.threads} CPU threads, "
          f"{args.frames} frames at {args.resolution} px, motion turn, profile "
          f"{args.profile}\n")
    print("| garment | profile | device | template s | detail s | total min | CD all tmpl | "
          "CD all full | gain | CD cloth tmpl/full | CD body tmpl/full | normal err deg "
          "tmpl/full | inside (verts, frames) | min d mm | loops | pass |")
    print("|" + "---|" * 16)
    for garment in args.garments.split(","):
        seq = synth_turn(work, garment, args.frames, args.resolution)
        template = work / f"result_{garment}_{args.profile}_{args.device}_template"
        full = work / f"result_{garment}_{args.profile}_{args.device}_full"
        t_template = run_template(seq, template, args.profile, args.device, args.template_steps)
        timings = json.loads((template / "result.json").read_text())["timings"]["template"]
        t_template = timings.get("total_s", t_template)
        t_detail = run_detail(seq, template, full, args.profile, args.device, args.detail_steps)
        a, b = evaluate(template, seq), evaluate(full, seq)
        result = json.loads((full / "result.json").read_text())
        err = result["detail"]["normal_error_deg"]
        inside, hit, low = penetration(full)
        loops = len(boundary_loops(read_mesh(frame_mesh_path(full / FRAMES_DIR, "cloth", 0))[1]))
        ca, cb = a["cd_mm"], b["cd_mm"]
        gain = 1.0 - cb["all"] / ca["all"]
        ok = cb["all"] <= CD_LIMIT_MM and gain >= MIN_GAIN and inside == 0 and loops > 0
        print(f"| {garment} | {args.profile} | {args.device} | {t_template:.0f} | {t_detail:.0f} "
              f"| {(t_template + t_detail) / 60:.1f} | {ca['all']:.2f} | {cb['all']:.2f} | "
              f"{gain:+.1%} | {ca['cloth']:.2f} / {cb['cloth']:.2f} | {ca['body']:.2f} / "
              f"{cb['body']:.2f} | {err['template']:.1f} / {err['detail']:.1f} | {inside}, "
              f"{hit} | {low:.2f} | {loops} | {'yes' if ok else 'no'} |", flush=True)


if __name__ == "__main__":
    main()
