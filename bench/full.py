"""Benchmark of the full pipeline (template + detail) against the template alone; prints markdown.

    .venv/bin/python bench/full.py [--tier clean|realistic|raw[,...]] [--seeds 2,3]
                                   [--garments G1,G2,...] [--frames 24] [--resolution 256]
                                   [--motion turn] [--appearance plain]
                                   [--fps 30] [--profile quick] [--device cpu] [--threads 2]
                                   [--work DIR] [--template-steps N] [--detail-steps N]

For each tier, seed and garment: `d3human synth` (`--motion`, default turn; `--appearance`,
default plain; the tier's flags, `--seed`),
stage 1 into RESULT_template, then a copy of it through stage 2 into RESULT_full (the same
stage-1 result, so the comparison isolates stage 2; stage 1 is deterministic, so this equals
`--stages template` against `--stages template,detail`), `eval` of both against the ground
truth. The reconstruction never reads ground_truth/. Times on a shared machine are noisy.

Tiers (DESIGN.md section 8, docs/synth.md "Benchmark tiers and seeds"):
- clean (default): exact masks and normals, i.i.d. motion noise, skinned clothing; a test
  of the optimiser. Garments tshirt-shorts, longsleeve-pants, dress. One table per seed in
  the format the README's stage-2 table comes from, with the acceptance checks: CD all
  <= 8 mm, full at least 10% below template, clothing with open boundaries, no clothing
  vertex inside the body in any frame (exact body SDF).
- realistic: `--dynamics sim --motion-noise drift --inputs masks`: loose pieces simulated,
  estimator-like drift on every bone, masks from `prepare` on the rendered video, no
  normals; the exact camera, so CD needs no alignment. The full result is also scored with
  the clip's depth aligned (`eval --align depth`: one scale about the camera centre, the
  one thing one camera cannot see). Every garment of the generator's registry
  (core/synth/registry.py). Needs --resolution 128 or more (prepare's labels).
- raw: `--dynamics sim --inputs prepared`: masks, camera and motion all from `prepare`
  on the video, no normals; the result lives in prepare's world and is scored with eval's
  align (one similarity by ICP on the first frame). tshirt-shorts and dress.
No acceptance checks for realistic and raw: their figures are measured, not gated.

Seeds (`--seeds`, synth's `--seed`: phenotype, garment wrinkles, colours, motion noise):
the tuning seeds 0 and 1 are for choosing settings (steps, weights, margins); the report
seeds 2 and 3 (the default) produce the README's figures and never choose anything.

At the end, one row per tier and garment: mean and spread (min-max) over the seeds of CD
all / cloth / body (mm, full pipeline), the input-body baseline (eval's: the body model
posed with the sequence's motion.npz; for raw, whose motion lives in prepare's world,
that body aligned to the true body by its own ICP similarity), the normal error against
the input normals where the sequence has normals (result.json detail.normal_error_deg),
the share of clothing vertices inside the body (over all frames), and wall times (synth
from synth.json; reconstruction = stage 1 + stage 2). Per run, a per-frame CD plot:
WORK/previews/cd_<tier>_<garment>_s<seed>.png.
A garment with a simulated (pinned) piece needs frames / fps >= ~0.7 s under
--dynamics sim (docs/synth.md): 24 frames at 30 fps is 0.8 s.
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

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# d3human_addon.core first: it sets the OpenMP wait policy before torch loads.
import d3human_addon.core  # noqa: E402,F401
import torch  # noqa: E402

from d3human_addon.core.eval.align import icp_similarity  # noqa: E402
from d3human_addon.core.eval.chamfer import DEFAULT_SAMPLES, Surface, chamfer  # noqa: E402
from d3human_addon.core.eval.evaluate import (GT_FRAMES_DIR, PARTS, covered_part,  # noqa: E402
                                              evaluate)
from d3human_addon.core.geometry.regions import boundary_loops  # noqa: E402
from d3human_addon.core.geometry.sdf import MeshSDF  # noqa: E402
from d3human_addon.core.io.ply import read_mesh  # noqa: E402
from d3human_addon.core.io.result import (FRAMES_DIR, available_frames,  # noqa: E402
                                          frame_mesh_path)
from d3human_addon.core.recon.request import ReconstructRequest, make_job  # noqa: E402
from d3human_addon.core.io.layout import write_rgb_png  # noqa: E402
from d3human_addon.core.recon.shared.reports import plot_series  # noqa: E402
from d3human_addon.core.synth.registry import (APPEARANCES, MOTIONS,  # noqa: E402
                                               GARMENTS as SYNTH_GARMENTS)
from sequences import GARMENTS, synth_seconds, synth_sequence  # noqa: E402  (bench/'s folder)

CD_LIMIT_MM = 8.0
MIN_GAIN = 0.10
MIN_PREPARE_RESOLUTION = 128  # docs/prepare.md: below it prepare's clothing/body split fails
MIN_SIM_SECONDS = 0.7  # docs/synth.md: shorter sequences whip simulated cloth round
REPORT_SEEDS = "2,3"

# name -> (synth flags, default garments, eval's alignment: None in the sequence's own
# world, where the realistic tier is also scored with the clip's depth aligned). Realistic
# takes every garment the generator has, so a garment added to the registry joins it.
TIERS = {
    "clean": ({}, GARMENTS, None),
    "realistic": ({"dynamics": "sim", "motion_noise": "drift", "inputs": "masks"},
                  tuple(SYNTH_GARMENTS), None),
    "raw": ({"dynamics": "sim", "inputs": "prepared"}, ("tshirt-shorts", "dress"),
            "similarity"),
}
TIER_LABELS = {
    "clean": "exact masks and normals, iid motion noise, skinned clothing",
    "realistic": "--dynamics sim --motion-noise drift --inputs masks: simulated loose pieces, "
                 "drift on every bone, prepare's masks, no normals, exact camera, no alignment",
    "raw": "--dynamics sim --inputs prepared: masks, camera and motion from prepare, no "
           "normals, scored after one ICP similarity (eval --align)",
}


def penetration(result: Path) -> tuple[int, int, float, int]:
    """(clothing vertices inside the body summed over frames, frames with any, min distance
    mm, clothing vertices summed over frames)."""
    inside, frames_hit, low, total = 0, 0, float("inf"), 0
    frames = result / FRAMES_DIR
    for i in available_frames(frames):
        bv, bf = read_mesh(frame_mesh_path(frames, "body", i))
        cv, _ = read_mesh(frame_mesh_path(frames, "cloth", i))
        d = MeshSDF(bv, bf)(cv)
        inside += int((d < 0).sum())
        frames_hit += int((d < 0).any())
        low = min(low, float(d.min()) * 1e3)
        total += len(cv)
    return inside, frames_hit, low, total


def aligned_baseline(seq: Path, samples: int = DEFAULT_SAMPLES, seed: int = 0) -> dict:
    """eval's input-body baseline (per-frame CD mm, as evaluate's baseline_cd_mm) with the
    posed body model first brought onto the true body by one ICP similarity fitted on the
    first frame: for sequences whose motion.npz lives in prepare's world."""
    from d3human_addon.core.eval.baseline import posed_body_meshes

    frames = available_frames(seq / GT_FRAMES_DIR)
    bodies = posed_body_meshes(seq, frames)
    transform, per_frame = None, []
    for n, index in enumerate(frames):
        cloth = Surface.of(*read_mesh(frame_mesh_path(seq / GT_FRAMES_DIR, "cloth", index)))
        body = Surface.of(*read_mesh(frame_mesh_path(seq / GT_FRAMES_DIR, "body", index)))
        gt = {"cloth": cloth, "body": body, "all": Surface.union(cloth, body)}
        verts, faces = bodies[n]
        if transform is None:
            transform = icp_similarity(verts, faces, body.proximity, seed=seed)
        base = Surface.of(transform.apply(verts), faces)
        bases = {"cloth": covered_part(base, cloth), "body": base, "all": base}
        per_frame.append({p: chamfer(bases[p], gt[p], samples, seed + 1000 * index).cd_mm
                          for p in PARTS})
    return {"cd_mm": {p: float(np.mean([f[p] for f in per_frame])) for p in PARTS},
            "per_frame": per_frame}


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


def run_one(args, work: Path, tier: str, garment: str, seed: int) -> dict:
    """synth, stage 1, stage 2 and scoring of one sequence: the figures of one table row."""
    flags, _, align = TIERS[tier]
    seq = synth_sequence(work, garment, args.frames, args.resolution, seed=seed, fps=args.fps,
                         motion=args.motion, appearance=args.appearance, **flags)
    variant = "".join(f"_{v}" for v, d in ((args.motion, "turn"), (args.appearance, "plain"))
                      if v != d)
    tag = ("" if (tier, seed) == ("clean", 0) else f"_{tier}_s{seed}") + variant
    stem = work / f"result_{garment}{tag}_{args.profile}_{args.device}"
    template, full = Path(f"{stem}_template"), Path(f"{stem}_full")
    t_template = run_template(seq, template, args.profile, args.device, args.template_steps)
    timings = json.loads((template / "result.json").read_text())["timings"]["template"]
    t_template = timings.get("total_s", t_template)
    t_detail = run_detail(seq, template, full, args.profile, args.device, args.detail_steps)
    a = evaluate(template, seq, align=align, baseline=not align)
    b = evaluate(full, seq, align=align, baseline=not align)
    depth = (evaluate(full, seq, align="depth", baseline=False)
             if tier == "realistic" else None)
    base = aligned_baseline(seq) if align else {
        "cd_mm": b["baseline_cd_mm"], "per_frame": [f["baseline_cd_mm"] for f in b["per_frame"]]}
    result = json.loads((full / "result.json").read_text())
    err = result["detail"]["normal_error_deg"]
    inside, hit, low, total = penetration(full)
    loops = len(boundary_loops(read_mesh(frame_mesh_path(full / FRAMES_DIR, "cloth", 0))[1]))
    plot = work / "previews" / f"cd_{tier}_{garment}_s{seed}{variant}.png"
    write_rgb_png(plot, plot_series({
        "full all": [f["cd_mm"]["all"] for f in b["per_frame"]],
        "full cloth": [f["cd_mm"]["cloth"] for f in b["per_frame"]],
        "full body": [f["cd_mm"]["body"] for f in b["per_frame"]],
        "template all": [f["cd_mm"]["all"] for f in a["per_frame"]],
        "baseline all": [f["all"] for f in base["per_frame"]]},
        f"per-frame CD (mm), {tier}, {garment}, seed {seed}"
        + (", aligned" if align else "")))
    gain = 1.0 - b["cd_mm"]["all"] / a["cd_mm"]["all"]
    return {"tier": tier, "garment": garment, "seed": seed, "template_s": t_template,
            "detail_s": t_detail, "synth_s": synth_seconds(seq), "template": a["cd_mm"],
            "full": b["cd_mm"], "baseline": base["cd_mm"], "gain": gain,
            "depth": depth and depth["cd_mm"],
            "depth_scale": depth and depth["alignment"]["scale"],
            "normal_error": err, "inside": inside, "frames_hit": hit, "min_d_mm": low,
            "cloth_verts_frames": total, "inside_share": inside / max(total, 1),
            "loops": loops, "plot": str(plot),
            "ok": (b["cd_mm"]["all"] <= CD_LIMIT_MM and gain >= MIN_GAIN and inside == 0
                   and loops > 0)}


def _deg(value) -> str:
    return "-" if value is None else f"{value:.1f}"


def clean_header(args, device_name: str, seed: int) -> None:
    """Today's table header (the README's stage-2 table comes from it), one per seed."""
    print(f"# full pipeline benchmark (template vs template + detail)\n\n{device_name} "
          f"({args.device}), torch {torch.__version__}, {args.threads} CPU threads, "
          f"{args.frames} frames at {args.resolution} px, motion {args.motion}, appearance "
          f"{args.appearance}, profile "
          f"{args.profile}; tier clean ({TIER_LABELS['clean']}), seed {seed}\n")
    print("| garment | profile | device | template s | detail s | total min | CD all tmpl | "
          "CD all full | gain | CD cloth tmpl/full | CD body tmpl/full | normal err deg "
          "tmpl/full | inside (verts, frames) | min d mm | loops | pass |")
    print("|" + "---|" * 16)


def clean_row(args, r: dict) -> None:
    ca, cb, err = r["template"], r["full"], r["normal_error"]
    print(f"| {r['garment']} | {args.profile} | {args.device} | {r['template_s']:.0f} | "
          f"{r['detail_s']:.0f} | {(r['template_s'] + r['detail_s']) / 60:.1f} | "
          f"{ca['all']:.2f} | {cb['all']:.2f} | {r['gain']:+.1%} | {ca['cloth']:.2f} / "
          f"{cb['cloth']:.2f} | {ca['body']:.2f} / {cb['body']:.2f} | "
          f"{_deg(err['template'])} / {_deg(err['detail'])} | {r['inside']}, "
          f"{r['frames_hit']} | {r['min_d_mm']:.2f} | {r['loops']} | "
          f"{'yes' if r['ok'] else 'no'} |", flush=True)


def runs_header(args, device_name: str, tier: str) -> None:
    print(f"# full pipeline benchmark, tier {tier}\n\n{TIER_LABELS[tier]}.\n{device_name} "
          f"({args.device}), torch {torch.__version__}, {args.threads} CPU threads, "
          f"{args.frames} frames at {args.resolution} px, {args.fps} fps, motion {args.motion}, "
          f"appearance {args.appearance}, "
          f"profile {args.profile}; no acceptance checks\n")
    print("| garment | seed | synth s | template s | detail s | total min | CD all tmpl / full "
          "| gain | CD cloth tmpl/full | CD body tmpl/full | baseline all / cloth / body | "
          "normal err deg tmpl/full | inside % (verts, frames) | min d mm | loops |"
          + (" full, depth-aligned: all / cloth / body (scale) |" if tier == "realistic"
             else ""))
    print("|" + "---|" * (16 if tier == "realistic" else 15))


def runs_row(r: dict) -> None:
    ca, cb, cz, err = r["template"], r["full"], r["baseline"], r["normal_error"]
    print(f"| {r['garment']} | {r['seed']} | {r['synth_s']:.0f} | {r['template_s']:.0f} | "
          f"{r['detail_s']:.0f} | {(r['template_s'] + r['detail_s']) / 60:.1f} | "
          f"{ca['all']:.2f} / {cb['all']:.2f} | {r['gain']:+.1%} | {ca['cloth']:.2f} / "
          f"{cb['cloth']:.2f} | {ca['body']:.2f} / {cb['body']:.2f} | {cz['all']:.1f} / "
          f"{cz['cloth']:.1f} / {cz['body']:.1f} | {_deg(err['template'])} / "
          f"{_deg(err['detail'])} | {100 * r['inside_share']:.2f} ({r['inside']}, "
          f"{r['frames_hit']}) | {r['min_d_mm']:.2f} | {r['loops']} |"
          + ("" if r["depth"] is None else
             f" {r['depth']['all']:.2f} / {r['depth']['cloth']:.2f} / "
             f"{r['depth']['body']:.2f} ({r['depth_scale']:.4f}) |"), flush=True)


def spread(values: list, fmt: str = "{:.2f}", scale: float = 1.0) -> str:
    """'mean (min-max)' over the seeds; the value alone for one seed; '-' without values."""
    v = [scale * x for x in values if x is not None]
    if not v:
        return "-"
    mean = fmt.format(float(np.mean(v)))
    return mean if len(v) == 1 else f"{mean} ({fmt.format(min(v))}-{fmt.format(max(v))})"


def _depth_aligned(rows: list[dict]) -> str:
    """Mean over the seeds of the depth-aligned CD all / cloth / body; '-' where unscored."""
    if any(r["depth"] is None for r in rows):
        return "-"
    return " / ".join(f"{np.mean([r['depth'][k] for r in rows]):.2f}"
                      for k in ("all", "cloth", "body"))


def summary(rows: list[dict], device_name: str, args) -> None:
    print(f"\n# summary: mean (min-max) over the seeds\n\n{device_name} ({args.device}), "
          f"{args.threads} CPU threads, {args.frames} frames at {args.resolution} px, "
          f"profile {args.profile}. CD in mm (full pipeline); baseline: the input body "
          "(raw: aligned by its own ICP); normal error against the input normals (none "
          "without normals); inside: clothing vertices inside the body, all frames; wall: "
          "reconstruction (stage 1 + 2), synth from synth.json\n")
    print("| tier | garment | seeds | CD all | CD cloth | CD body | baseline all | baseline "
          "cloth | baseline body | CD all template | normal err deg | inside % | "
          "recon min | synth min | CD all / cloth / body, depth-aligned |")
    print("|" + "---|" * 15)
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["tier"], r["garment"]), []).append(r)
    for (tier, garment), rs in groups.items():
        col = {k: [r["full"][k] for r in rs] for k in PARTS}
        zero = {k: [r["baseline"][k] for r in rs] for k in PARTS}
        print(f"| {tier} | {garment} | {','.join(str(r['seed']) for r in rs)} | "
              f"{spread(col['all'])} | {spread(col['cloth'])} | {spread(col['body'])} | "
              f"{spread(zero['all'], '{:.1f}')} | {spread(zero['cloth'], '{:.1f}')} | "
              f"{spread(zero['body'], '{:.1f}')} | "
              f"{spread([r['template']['all'] for r in rs])} | "
              f"{spread([r['normal_error']['detail'] for r in rs], '{:.1f}')} | "
              f"{spread([r['inside_share'] for r in rs], '{:.2f}', 100.0)} | "
              f"{spread([(r['template_s'] + r['detail_s']) / 60 for r in rs], '{:.1f}')} | "
              f"{spread([r['synth_s'] / 60 for r in rs], '{:.1f}')} | "
              f"{_depth_aligned(rs)} |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tier", default="clean",
                        help=f"{'|'.join(TIERS)}, or several separated by commas (default clean)")
    parser.add_argument("--seeds", default=REPORT_SEEDS,
                        help="synth seeds, e.g. 2,3 (default: the report seeds 2,3; 0-1 are "
                             "the tuning seeds)")
    parser.add_argument("--garments", default=None,
                        help="comma-separated; default the tier's (clean: tshirt-shorts, "
                             "longsleeve-pants, dress; realistic: the registry's; raw: "
                             "tshirt-shorts, dress)")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--motion", default="turn", choices=MOTIONS)
    parser.add_argument("--appearance", default="plain", choices=APPEARANCES)
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--template-steps", type=int, default=0, help="override stage 1's steps")
    parser.add_argument("--detail-steps", type=int, default=0, help="override stage 2's steps")
    parser.add_argument("--work", default="bench_full_work")
    args = parser.parse_args()
    tiers = [t.strip() for t in args.tier.split(",") if t.strip()]
    unknown = [t for t in tiers if t not in TIERS]
    if unknown or not tiers:
        parser.error(f"--tier {args.tier!r}: choose from {', '.join(TIERS)}")
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        parser.error(f"--seeds {args.seeds!r}: expected integers separated by commas")
    if not seeds:
        parser.error("--seeds: at least one seed")
    plan = {t: (args.garments.split(",") if args.garments else list(TIERS[t][1])) for t in tiers}
    for tier, garments in plan.items():
        flags = TIERS[tier][0]
        bad = [g for g in garments if g not in SYNTH_GARMENTS]
        if bad:
            parser.error(f"--garments: unknown {', '.join(bad)}; choose from "
                         f"{', '.join(SYNTH_GARMENTS)}")
        if flags.get("inputs", "exact") != "exact" and args.resolution < MIN_PREPARE_RESOLUTION:
            parser.error(f"--tier {tier} runs prepare on the rendered video: --resolution "
                         f"{MIN_PREPARE_RESOLUTION} or more (docs/prepare.md)")
        pinned = [g for g in garments if any(p.pin for p in SYNTH_GARMENTS[g].pieces)]
        if flags.get("dynamics") == "sim" and pinned and args.frames / args.fps < MIN_SIM_SECONDS:
            print(f"warning: tier {tier}: {', '.join(pinned)} simulated over "
                  f"{args.frames / args.fps:.2f} s (< {MIN_SIM_SECONDS} s): the cloth whips "
                  "round (docs/synth.md); raise --frames or lower --fps", file=sys.stderr)
    torch.set_num_threads(args.threads)
    work = Path(args.work)
    device_name = (torch.cuda.get_device_name() if args.device.startswith("cuda")
                   else platform.processor() or platform.machine())
    rows = []
    for tier in tiers:
        if tier != "clean":
            runs_header(args, device_name, tier)
        for seed in seeds:
            if tier == "clean":
                clean_header(args, device_name, seed)
            for garment in plan[tier]:
                row = run_one(args, work, tier, garment, seed)
                (clean_row(args, row) if tier == "clean" else runs_row(row))
                rows.append(row)
            if tier == "clean":
                print()
        if tier != "clean":
            print()
    summary(rows, device_name, args)
    print(f"\nper-frame CD plots: {work / 'previews'}/cd_<tier>_<garment>_s<seed>.png")


if __name__ == "__main__":
    main()
