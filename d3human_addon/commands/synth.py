"""`d3human synth OUT_SEQ`: render a synthetic clothed-human sequence with exact ground truth."""

from __future__ import annotations

import argparse
import json
import os
import sys

from ..core.errors import InputError
from ..core.synth.inputs import INPUT_KINDS
from ..core.synth.registry import APPEARANCES, DYNAMICS, GARMENTS, MOTIONS

HELP = "render a synthetic clothed-human sequence (Cycles, CPU) with exact ground truth"

PHENOTYPE_KEYS = ("gender", "age", "muscle", "weight", "height", "proportions")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT_SEQ", help="sequence folder to write")
    parser.add_argument("--garment", default="tshirt-shorts", choices=tuple(GARMENTS),
                        help="; ".join(f"{g.name}: {g.label}" for g in GARMENTS.values()))
    parser.add_argument("--frames", type=int, default=24, help="frame count (default 24)")
    parser.add_argument("--resolution", type=int, default=256,
                        help="square image size in pixels (default 256)")
    parser.add_argument("--motion", default="turn", choices=MOTIONS,
                        help="a 360-degree turn plus gentle (turn), walking (walk), "
                             "dancing (dance) limb motion, arm raises sideways and forwards "
                             "above the shoulders (raise) or squats with the feet on the "
                             "floor (squat), in place")
    parser.add_argument("--seed", type=int, default=0,
                        help="seeds phenotype, garment wrinkles, colours and pose noise")
    parser.add_argument("--phenotype", default=None, metavar="K=V,...",
                        help="anny phenotype values in [0, 1], e.g. 'gender=0.1,weight=0.7'; "
                             "unnamed ones are drawn from the seed")
    parser.add_argument("--noise-scale", type=float, default=1.0,
                        help="scales the pose-estimator noise of motion.npz (standard "
                             "deviations per axis): 19 major joints 1.5 deg per-sequence bias "
                             "+ 1 deg per-frame jitter, root orientation 1 + 0.5 deg, root "
                             "position 6 + 3 mm, phenotype 0.03 (default 1; 0 = exact)")
    parser.add_argument("--dynamics", default="skinned", choices=DYNAMICS,
                        help="how the clothing moves: linear blend skinning (skinned), or "
                             "loose pieces (the dress's skirt) simulated with Blender's cloth "
                             "solver over the posed body after a settling phase, so they "
                             "swing, drape and lag (sim; tight pieces stay skinned). The "
                             "motion turns once per sequence: keep frames/fps at 0.7 s or "
                             "more, or the cloth whips round (docs/synth.md)")
    parser.add_argument("--motion-noise", default="iid", choices=("iid", "drift"),
                        help="kind of that noise: independent per frame (iid, the figures "
                             "above) or estimator-like (drift): slow error correlated over "
                             "~10 frames on all 104 bones (1.35 deg per axis), root "
                             "orientation 3 / 6 / 1.5 deg and position 6.5 / 5 / 30 mm about "
                             "and along the camera's x / y / z (depth), 0.3 deg + 1 mm "
                             "jitter, phenotype 0.03; calibrated against `d3human prepare` "
                             "(docs/synth.md)")
    parser.add_argument("--inputs", default="exact", choices=INPUT_KINDS,
                        help="what a reconstruction starts from: the exact render passes "
                             "(exact); masks/ from `d3human prepare` on the rendered video.mp4 "
                             "and no normals/ (masks); masks, camera and motion all from "
                             "prepare, no normals, score with `eval --align` (prepared). The "
                             "exact labels go to ground_truth/masks/; masks and prepared need "
                             "MediaPipe and --resolution 128 or more (docs/prepare.md)")
    parser.add_argument("--appearance", default="plain", choices=APPEARANCES,
                        help="plain: each garment's own pattern, one sun, a grey world "
                             "(default); varied: pattern kinds (stripes, checker, noise, "
                             "dots) and scales, skin tone, sun direction, strength and "
                             "colour, world grey and a patterned backdrop, all drawn from "
                             "the seed (docs/synth.md)")
    parser.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    parser.add_argument("--threads", type=int, default=2, help="CPU threads for Cycles")
    parser.add_argument("--fov", type=float, default=45.0, help="vertical field of view, degrees")
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing OUT_SEQ")


def parse_phenotype(text: str | None, seed: int) -> tuple[float, ...] | None:
    """'gender=0.2,weight=0.6' -> 6 values (others from the seed's random adult) or None."""
    if not text:
        return None
    import numpy as np

    from ..core.synth.sequence import random_phenotype

    values = list(random_phenotype(np.random.default_rng(seed)))
    for item in text.split(","):
        key, _, value = item.partition("=")
        key = key.strip()
        if key not in PHENOTYPE_KEYS:
            raise InputError(f"--phenotype: unknown key {key!r}; use {', '.join(PHENOTYPE_KEYS)}")
        try:
            values[PHENOTYPE_KEYS.index(key)] = float(value)
        except ValueError:
            raise InputError(f"--phenotype: {item!r} is not KEY=NUMBER") from None
    return tuple(values)


def run(args: argparse.Namespace) -> int:
    from ..core.io.atomic import atomic_dir, check_replaceable
    from ..core.synth.dynamics import simulate
    from ..core.synth.inputs import check_ready, replace_inputs
    from ..core.synth.sequence import SynthConfig, prepare, write_sequence

    config = SynthConfig(garment=args.garment, frames=args.frames, resolution=args.resolution,
                         motion=args.motion, seed=args.seed, fps=args.fps, samples=args.samples,
                         threads=args.threads, fov_deg=args.fov,
                         phenotype=parse_phenotype(args.phenotype, args.seed),
                         noise_scale=args.noise_scale, dynamics=args.dynamics,
                         motion_noise=args.motion_noise, inputs=args.inputs,
                         appearance=args.appearance)
    config.check()
    if os.path.exists(args.out) and not args.overwrite:
        raise InputError(f"{args.out} already exists (use --overwrite to replace it)")
    check_replaceable(args.out)  # before the slow part: --overwrite replaces only our folders
    try:
        from ..scene.render_synth import render_sequence
        from ..scene.simulate_synth import simulate_cloth
    except ImportError as exc:
        raise InputError(f"synth renders with Blender's Cycles and needs the bpy module ({exc})") \
            from None
    check_ready(config.inputs)
    data = prepare(config)
    if config.dynamics == "sim":
        data = simulate(data, simulate_cloth)
    with atomic_dir(args.out, overwrite=args.overwrite) as tmp:
        info = write_sequence(tmp, data, render_sequence)
        replace_inputs(tmp, config.inputs)
    print(json.dumps({"sequence": os.path.abspath(args.out), "frames": config.frames,
                      "seconds_per_frame": info["render"]["seconds_per_frame"],
                      "prepare_seconds": info["stats"]["prepare_seconds"]}), file=sys.stdout)
    return 0
