"""How `d3human prepare`'s motion errs, and how `synth --motion-noise drift` does (docs/synth.md).

    .venv/bin/python bench/motion_noise.py [--seeds 0,1] [--garment tshirt-shorts]
                                           [--draws 32] [--scale 1] [--workdir /tmp/...]

1. `prepare` on the video of `d3human synth` sequences (the tuning seeds: the figures choose
   DriftSpec's magnitudes; turn, 24 frames, 256 px) with the synthetic camera's true field of
   view (45 degrees), so that its fit and the truth share the camera's axes; synth and
   prepare are skipped when their folders exist.
2. The same statistics of `motion.add_drift` on `--draws` noise draws of the exact motion
   (random adults from seeds 100, 101, ...: no bench seed's draw chooses anything).
Statistics, in the camera's axes (x right, y down, z depth): per-frame Procrustes error of
the 17 joints of `prepare.scoring.EVAL_BONES` (mm), the same after one similarity per
sequence and root-relative without alignment; each bone's rotation error relative to its
parent (rms per axis, autocorrelation at lags 1, 2, 4, about zero); root orientation rms
and root position std over the frames; the phenotype's mean canonical vertex error, with
and without its scale. Prints one JSON line per sequence or per set of draws.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "d3human_addon.cli", *args], cwd=ROOT, check=True,
                   capture_output=True)


def posed(body, motion: dict, world_to_camera: np.ndarray):
    """Bone rotations (N, J, 3, 3) and joints (N, J, 3) of an anny motion, camera axes."""
    import torch

    with torch.no_grad():
        out = body.forward(**body.params_from_motion(motion))
    rotations = world_to_camera[:3, :3] @ out.bone_transforms[..., :3, :3].double().numpy()
    joints = out.joints.double().numpy() @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    return rotations, joints


def procrustes_mm(pred: np.ndarray, gt: np.ndarray) -> float:
    from d3human_addon.core.eval.align import umeyama

    points = pred.reshape(-1, 3)
    return float(np.linalg.norm(umeyama(points, gt.reshape(-1, 3)).apply(points)
                                - gt.reshape(-1, 3), axis=1).mean() * 1000)


def canonical(body, phenotype) -> tuple[np.ndarray, float]:
    import torch

    with torch.no_grad():
        verts, joints = body.canonical(torch.as_tensor(np.asarray(phenotype, np.float32)))
    verts = verts.double().numpy()
    return verts - joints.double().numpy()[0], float(np.ptp(verts[:, 2]))


def statistics(body, truth: dict, estimate: dict, truth_cam: np.ndarray,
               estimate_cam: np.ndarray) -> dict:
    from scipy.spatial.transform import Rotation

    from d3human_addon.core.prepare.scoring import EVAL_BONES

    rt, jt = posed(body, truth, truth_cam)
    re, je = posed(body, estimate, estimate_cam)
    # World (camera-axis) error of each bone, then relative to its parent's.
    error = re @ np.swapaxes(rt, -1, -2)
    parents = body.parents.numpy()[1:]
    local = np.swapaxes(error[:, parents], -1, -2) @ error[:, 1:]
    local = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(local.shape[:-1])
    moved = np.abs(local).max(axis=(0, 2)) > 1e-5          # prepare fits 19 bones, not 103
    local = local[:, moved]
    root = Rotation.from_matrix(error[:, 0]).as_rotvec()
    eval_idx = [body.bone_names.index(b) for b in EVAL_BONES]
    rel = (je[:, eval_idx] - je[:, :1]) - (jt[:, eval_idx] - jt[:, :1])
    (vt, ht), (ve, he) = canonical(body, truth["phenotype"]), canonical(body, estimate["phenotype"])

    def acf(lag: int) -> float:
        return round(float(np.sum(local[lag:] * local[:-lag]) / np.sum(local * local)), 3)

    return {
        "procrustes_per_frame_mm": round(float(np.mean(
            [procrustes_mm(p, g) for p, g in zip(je[:, eval_idx], jt[:, eval_idx])])), 1),
        "similarity_per_sequence_mm": round(procrustes_mm(je[:, eval_idx], jt[:, eval_idx]), 1),
        "root_relative_mm": round(float(np.linalg.norm(rel, axis=-1).mean() * 1000), 1),
        "bones_with_error": int(moved.sum()),
        "bone_rms_deg_xyz": np.degrees(np.sqrt(np.mean(local ** 2, axis=(0, 1)))).round(2).tolist(),
        "bone_autocorrelation_lag_1_2_4": [acf(1), acf(2), acf(4)],
        "root_rms_deg_xyz": np.degrees(np.sqrt(np.mean(root ** 2, axis=0))).round(2).tolist(),
        "root_position_std_mm_xyz": ((je[:, 0] - jt[:, 0]).std(0) * 1000).round(1).tolist(),
        "root_position_mean_mm_xyz": ((je[:, 0] - jt[:, 0]).mean(0) * 1000).round(1).tolist(),
        "shape_vertex_mm": round(float(np.linalg.norm(ve - vt, axis=1).mean() * 1000), 1),
        "shape_vertex_scale_free_mm": round(float(
            np.linalg.norm(ve * ht / he - vt, axis=1).mean() * 1000), 1),
        "height_error_mm": round((he - ht) * 1000, 1),
    }


def prepare_rows(body, seeds, garment, workdir: Path) -> list[dict]:
    from d3human_addon.core.body import load_motion

    rows = []
    for seed in seeds:
        seq, prep = workdir / f"{garment}-s{seed}", workdir / f"{garment}-s{seed}-prepared"
        if not (seq / "video.mp4").is_file():
            run_cli("synth", str(seq), "--garment", garment, "--frames", "24", "--resolution",
                    "256", "--seed", str(seed), "--overwrite")
        if not (prep / "motion.npz").is_file():
            run_cli("prepare", str(seq / "video.mp4"), "--out", str(prep), "--fov", "45",
                    "--no-previews", "--overwrite", "--quiet")
        cams = [np.array(json.loads((f / "camera.json").read_text())["world_to_camera"])
                for f in (seq, prep)]
        row = statistics(body, load_motion(seq / "ground_truth" / "motion.npz"),
                         load_motion(prep / "motion.npz"), *cams)
        rows.append({"source": f"prepare, {garment} seed {seed}", **row})
    return rows


def drift_row(body, draws: int, scale: float) -> dict:
    import torch

    from d3human_addon.core.synth.motion import DriftSpec, add_drift, build_rotations
    from d3human_addon.core.synth.sequence import CAMERA_ROTATION, random_phenotype

    camera = np.eye(4)
    camera[:3, :3] = CAMERA_ROTATION
    rows = []
    for seed in range(100, 100 + draws):
        rng = np.random.default_rng(seed)
        phenotype = random_phenotype(rng)
        rotations, offset = build_rotations(body.bone_names, 24, "turn")
        noisy = add_drift(rotations, offset, phenotype, DriftSpec().scaled(scale), rng,
                          CAMERA_ROTATION)
        motions = []
        for rot, off, shape in ((rotations, offset, phenotype), noisy):
            shape_t = torch.as_tensor(shape, dtype=torch.float32)
            root = body.standing_translation(shape_t)[None] + torch.as_tensor(off).float()
            pose = body.pose_from_rotations(torch.as_tensor(rot).float(), root, shape=shape_t)
            motions.append({"body_model": np.asarray("anny"),
                            "phenotype": np.asarray(shape, np.float32),
                            "pose": pose.detach().numpy(),
                            "bone_labels": np.asarray(body.bone_names)})
        rows.append(statistics(body, motions[0], motions[1], camera, camera))
    summary = {"source": f"drift x{scale:g}, {draws} draws (mean, sd)"}
    for key in rows[0]:
        values = np.array([r[key] for r in rows], np.float64)
        summary[key] = [np.round(values.mean(0), 2).tolist(), np.round(values.std(0), 2).tolist()]
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1", help="synth seeds that prepare is run on")
    parser.add_argument("--garment", default="tshirt-shorts")
    parser.add_argument("--draws", type=int, default=32)
    parser.add_argument("--scale", type=float, default=1.0, help="--noise-scale of the drift")
    parser.add_argument("--workdir", default="/tmp/d3human_bench_motion_noise")
    parser.add_argument("--no-prepare", action="store_true", help="only the drift statistics")
    args = parser.parse_args()

    from d3human_addon.core.body import load_body_model

    body = load_body_model("anny")
    rows = [] if args.no_prepare else prepare_rows(
        body, [int(s) for s in args.seeds.split(",")], args.garment, Path(args.workdir))
    rows.append(drift_row(body, args.draws, args.scale))
    for row in rows:
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
