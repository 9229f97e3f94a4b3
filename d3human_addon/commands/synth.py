"""`d3human synth OUT_SEQ`: render a synthetic clothed-human sequence with exact ground truth."""

from __future__ import annotations

import argparse
import json
import os
import sys

from ..core.errors import InputError
from ..core.synth.registry import GARMENTS

HELP = "render a synthetic clothed-human sequence (Cycles, CPU) with exact ground truth"

PHENOTYPE_KEYS = ("gender", "age", "muscle", "weight", "height", "proportions")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT_SEQ", help="sequence folder to write")
    parser.add_argument("--garment", default="tshirt-shorts", choices=tuple(GARMENTS),
                        help="; ".join(f"{g.name}: {g.label}" for g in GARMENTS.values()))
    parser.add_argument("--frames", type=int, default=24, help="frame count (default 24)")
    parser.add_argument("--resolution", type=int, default=256,
                        help="square image size in pixels (default 256)")
    parser.add_argument("--motion", default="turn", choices=("turn", "walk", "dance"),
                        help="a 360-degree turn plus gentle (turn), walking (walk) or "
                             "dancing (dance) limb motion, in place")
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
    from ..core.io.atomic import atomic_dir
    from ..core.synth.sequence import SynthConfig, prepare, write_sequence

    config = SynthConfig(garment=args.garment, frames=args.frames, resolution=args.resolution,
                         motion=args.motion, seed=args.seed, fps=args.fps, samples=args.samples,
                         threads=args.threads, fov_deg=args.fov,
                         phenotype=parse_phenotype(args.phenotype, args.seed),
                         noise_scale=args.noise_scale)
    config.check()
    if os.path.exists(args.out) and not args.overwrite:
        raise InputError(f"{args.out} already exists (use --overwrite to replace it)")
    try:
        from ..scene.render_synth import render_sequence
    except ImportError as exc:
        raise InputError(f"synth renders with Blender's Cycles and needs the bpy module ({exc})") \
            from None
    data = prepare(config)
    with atomic_dir(args.out, overwrite=args.overwrite) as tmp:
        info = write_sequence(tmp, data, render_sequence)
    print(json.dumps({"sequence": os.path.abspath(args.out), "frames": config.frames,
                      "seconds_per_frame": info["render"]["seconds_per_frame"],
                      "prepare_seconds": info["stats"]["prepare_seconds"]}), file=sys.stdout)
    return 0
