"""What a garment of one fixed canonical shape can reach on simulated cloth; prints markdown.

    .venv/bin/python bench/cloth_floor.py [--seeds 2,3] [--garments G1,G2,...] [--frames 24]
                                          [--resolution 256] [--fps 30] [--work DIR]
                                          [--samples 100000]

Per realistic-tier sequence (`bench/full.py --tier realistic`'s, made by `d3human synth` when
the work folder does not hold it yet): the true garment of every frame against the garment's
rest shape and against the least-squares fixed shape (`core/eval/static_floor.py`), both
posed with the exact motion and the garment's own skinning weights. CD clothing in mm, as
eval scores it: mean and range over the frames, and the fixed shape's CD per frame.

Stage 1's clothing is one canonical template posed by skinning, so with a perfect template
and the exact motion it would still be the `fixed` column away from the truth; whatever a
reconstruction reaches below it has to come from a per-frame deformation. Tight pieces keep
their skinned frames in the generator, so they score 0 here.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from d3human_addon.core.body.registry import load_body_model, posed_motion  # noqa: E402
from d3human_addon.core.eval.chamfer import DEFAULT_SAMPLES  # noqa: E402
from d3human_addon.core.eval.static_floor import FrameFloor, static_floor  # noqa: E402
from d3human_addon.core.io.ply import read_mesh  # noqa: E402
from full import REPORT_SEEDS, TIERS  # noqa: E402  (bench/'s folder)
from sequences import synth_sequence  # noqa: E402


def _mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = read_mesh(path)
    return np.asarray(verts, np.float64), np.asarray(faces)


def garment_floor(seq: Path, samples: int) -> list[FrameFloor]:
    """`static_floor` of a synthetic sequence's garment, every frame scored."""
    gt = seq / "ground_truth"
    transforms, body_name, _ = posed_motion(gt / "motion.npz")
    bones = load_body_model(body_name).bone_names
    skin = np.load(gt / "cloth_skin.npz")
    weights = np.zeros((skin["weights"].shape[0], len(bones)))
    weights[:, [bones.index(str(name)) for name in skin["bone_labels"]]] = skin["weights"]
    rest, faces = _mesh(gt / "canonical_cloth.ply")
    count = len(list((gt / "frames").glob("cloth_*.ply")))
    truth = np.stack([_mesh(gt / "frames" / f"cloth_{i:06d}.ply")[0] for i in range(count)])
    return static_floor(rest, faces, weights, transforms[:count], truth, samples=samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default=REPORT_SEEDS)
    parser.add_argument("--garments", default=",".join(TIERS["realistic"][1]))
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--samples", type=int, default=DEFAULT_SAMPLES)
    parser.add_argument("--work", default="bench_full_work")
    args = parser.parse_args()
    torch.set_num_threads(2)
    print("# fixed-shape floor of the realistic tier's clothing (CD clothing, mm, exact motion)\n")
    print("| garment | seed | rest shape: mean (min-max) | fixed shape: mean (min-max) | "
          "fixed shape per frame |")
    print("|---|---|---|---|---|")
    for garment in args.garments.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            seq = synth_sequence(Path(args.work), garment, args.frames, args.resolution,
                                 seed=seed, fps=args.fps, **TIERS["realistic"][0])
            floor = garment_floor(seq, args.samples)
            rest = np.array([f.rest.cd_mm for f in floor])
            fixed = np.array([f.static.cd_mm for f in floor])
            print(f"| {garment} | {seed} | {rest.mean():.2f} ({rest.min():.1f}-{rest.max():.1f}) | "
                  f"{fixed.mean():.2f} ({fixed.min():.1f}-{fixed.max():.1f}) | "
                  f"{' '.join(f'{v:.1f}' for v in fixed)} |", flush=True)


if __name__ == "__main__":
    main()
