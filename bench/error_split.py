"""Where a realistic-tier result's error comes from: the motion, the template, or the cloth's own
movement, which no fixed template can follow. Prints markdown.

    .venv/bin/python bench/error_split.py [--seeds 2,3] [--garments G1,G2,...] [--frames 24]
                                          [--resolution 256] [--fps 30] [--work DIR]
                                          [--every 1] [--samples 100000]

Per realistic-tier sequence (`bench/full.py --tier realistic`'s, made by `d3human synth` when
the work folder does not hold it yet), CD in mm as eval scores it, mean over the frames
0:N:every:

- **floor**: the true garment of every frame against two garments of fixed canonical shape
  posed with the exact motion and the garment's own skinning weights
  (`core/eval/static_floor.py`): its rest shape, and the least-squares fixed shape. Stage 1's
  clothing is one such shape, so even a perfect template under the exact motion stays the
  `fixed` column away from the truth; anything below it has to come from a per-frame
  deformation. Tight pieces keep their skinned frames in the generator and score 0.
- **result** (when the work folder holds bench/full.py's stage-1 result of the sequence,
  `result_<garment>_realistic_s<seed>_<profile>_<device>_template`): the result's canonical
  templates (`template/`, `skin.npz`) posed with its own motion and with the true motion (the
  truth's joint rotations and root translation on the result's skeleton), clothing and body.
  What the true motion removes is the motion's share of the error; what is left above the
  floor is the template's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from d3human_addon.core.body import load_motion  # noqa: E402
from d3human_addon.core.body.registry import load_body_model, posed_motion  # noqa: E402
from d3human_addon.core.eval.chamfer import DEFAULT_SAMPLES, Surface, chamfer  # noqa: E402
from d3human_addon.core.eval.static_floor import pose, static_floor  # noqa: E402
from d3human_addon.core.io.ply import read_mesh  # noqa: E402
from full import REPORT_SEEDS, TIERS  # noqa: E402  (bench/'s folder)
from sequences import synth_sequence  # noqa: E402

PARTS = (("cloth", "cloth_weights"), ("body", "body_weights"))


def _mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = read_mesh(path)
    return np.asarray(verts, np.float64), np.asarray(faces)


def _truth(seq: Path, part: str, frames: list[int]) -> list[Surface]:
    meshes = (_mesh(seq / "ground_truth" / "frames" / f"{part}_{i:06d}.ply") for i in frames)
    return [Surface.of(verts.astype(np.float32), faces) for verts, faces in meshes]


def floor_of(seq: Path, frames: list[int], samples: int) -> dict[str, float]:
    """Mean CD clothing of the rest and the least-squares fixed shape under the exact motion."""
    gt = seq / "ground_truth"
    transforms, body_name, _ = posed_motion(gt / "motion.npz")
    bones = load_body_model(body_name).bone_names
    skin = np.load(gt / "cloth_skin.npz")
    weights = np.zeros((skin["weights"].shape[0], len(bones)))
    weights[:, [bones.index(str(name)) for name in skin["bone_labels"]]] = skin["weights"]
    rest, faces = _mesh(gt / "canonical_cloth.ply")
    count = len(list((gt / "frames").glob("cloth_*.ply")))
    truth = np.stack([_mesh(gt / "frames" / f"cloth_{i:06d}.ply")[0] for i in range(count)])
    floor = static_floor(rest, faces, weights, transforms[:count], truth, scored=frames,
                         samples=samples)
    return {"rest": float(np.mean([f.rest.cd_mm for f in floor])),
            "fixed": float(np.mean([f.static.cd_mm for f in floor]))}


def result_split(result: Path, seq: Path, frames: list[int], samples: int) -> dict[str, float]:
    """Mean CD of the result's templates posed with its own and with the true motion."""
    own, _, _ = posed_motion(result / "motion.npz")
    shape = load_motion(result / "motion.npz")["phenotype"]
    true, _, _ = posed_motion(seq / "ground_truth" / "motion.npz", shape=shape)
    skin = np.load(result / "skin.npz")
    out = {}
    for part, key in PARTS:
        verts, faces = _mesh(result / "template" / f"{part}.ply")
        truth = _truth(seq, part, frames)
        for name, transforms in (("own", own), ("true", true)):
            posed = pose(verts, skin[key], transforms[frames]).astype(np.float32)
            out[f"{part}_{name}"] = float(np.mean(
                [chamfer(Surface.of(p, faces), t, samples).cd_mm for p, t in zip(posed, truth)]))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default=REPORT_SEEDS)
    parser.add_argument("--garments", default=",".join(TIERS["realistic"][1]))
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--every", type=int, default=1, help="score frames 0:N:every")
    parser.add_argument("--samples", type=int, default=DEFAULT_SAMPLES)
    parser.add_argument("--work", default="bench_full_work")
    args = parser.parse_args()
    if args.every < 1:
        parser.error("--every: at least 1")
    torch.set_num_threads(2)
    work, frames = Path(args.work), list(range(0, args.frames, args.every))
    print(f"# realistic tier: clothing floor and the result's error under the true motion "
          f"(CD mm, frames 0:{args.frames}:{args.every})\n")
    print("| garment | seed | floor: rest shape | floor: fixed shape | result cloth: own motion "
          "| true motion | result body: own motion | true motion |")
    print("|---|---|---|---|---|---|---|---|")
    for garment in args.garments.split(","):
        for seed in (int(s) for s in args.seeds.split(",")):
            seq = synth_sequence(work, garment, args.frames, args.resolution, seed=seed,
                                 fps=args.fps, **TIERS["realistic"][0])
            floor = floor_of(seq, frames, args.samples)
            result = work / f"result_{garment}_realistic_s{seed}_{args.profile}_{args.device}_template"
            split = (result_split(result, seq, frames, args.samples)
                     if (result / "template").is_dir() else {})
            cells = [f"{split[k]:.2f}" if k in split else "-"
                     for k in ("cloth_own", "cloth_true", "body_own", "body_true")]
            print(f"| {garment} | {seed} | {floor['rest']:.2f} | {floor['fixed']:.2f} | "
                  f"{' | '.join(cells)} |", flush=True)


if __name__ == "__main__":
    main()
