"""Is the video's optical flow evidence of where the clothing moves? Prints markdown.

    .venv/bin/python bench/flow_cue.py SEQ RESULT [--every 2]

For frame pairs (t, t + 1), t = 0, every, 2 every, ...: OpenCV's Farneback flow between the
two input images (stage 2's, `core/recon/detail/flow.py`), read at the garment's vertices that face the camera and project onto
clothing pixels of the input mask at t, against the image motion of the same vertices (their
projection at t + 1 minus at t) in the ground truth (how well the flow measures the motion)
and in the result (how far the result's motion is from what the flow shows). Medians over
the vertices, in pixels. No occlusion test beyond the mask: an arm in front of the garment
counts as garment. Silhouettes, which the reconstruction fits, do not show a skirt that
lags a turn (it moves along the view ray at its silhouette's edges); its pattern's motion
inside the silhouette does, and this measures whether that motion is there to use.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from d3human_addon.core.geometry.normals import vertex_normals  # noqa: E402
from d3human_addon.core.io.cameras import parse_camera_json  # noqa: E402
from d3human_addon.core.io.layout import LABEL_CLOTH  # noqa: E402
from d3human_addon.core.io.ply import read_mesh  # noqa: E402
from d3human_addon.core.recon.detail.flow import farneback  # noqa: E402

FACING = 0.3  # cosine between the normal and the view ray below which a vertex is left out


def _rgb(seq: Path, frame: int) -> np.ndarray:
    image = cv2.imread(str(seq / "images" / f"{frame:06d}.png"))
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def _project(verts: np.ndarray, K: np.ndarray, world_to_camera: np.ndarray):
    camera = verts @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    pixels = camera @ K.T
    return pixels[:, :2] / pixels[:, 2:3], camera


def image_motion(frames: Path, frame: int, K, world_to_camera):
    """Projected garment vertices at `frame`, their image motion to frame + 1 and whether
    they face the camera; the garment must keep its vertices from one frame to the next."""
    verts0, faces = (np.asarray(a) for a in read_mesh(frames / f"cloth_{frame:06d}.ply"))
    verts1 = np.asarray(read_mesh(frames / f"cloth_{frame + 1:06d}.ply")[0])
    pixels0, camera = _project(verts0.astype(np.float64), K[frame], world_to_camera[frame])
    pixels1, _ = _project(verts1.astype(np.float64), K[frame + 1], world_to_camera[frame + 1])
    normals = vertex_normals(verts0, faces) @ world_to_camera[frame][:3, :3].T
    rays = camera / np.linalg.norm(camera, axis=1, keepdims=True)
    return pixels0, pixels1 - pixels0, (normals * rays).sum(1) < -FACING


def flow_error(seq: Path, frames: Path, frame: int, flow: np.ndarray, K, world_to_camera):
    """Median |flow - image motion| and median |image motion| of a garment's visible vertices."""
    mask = cv2.imread(str(seq / "masks" / f"{frame:06d}.png"), cv2.IMREAD_UNCHANGED)
    pixels, motion, facing = image_motion(frames, frame, K, world_to_camera)
    ij = np.round(pixels).astype(int)
    inside = ((ij >= 0) & (ij < [mask.shape[1], mask.shape[0]])).all(1) & facing
    keep = np.flatnonzero(inside)
    keep = keep[mask[ij[keep, 1], ij[keep, 0]] == LABEL_CLOTH]
    seen = flow[ij[keep, 1], ij[keep, 0]]
    return (float(np.median(np.linalg.norm(seen - motion[keep], axis=1))),
            float(np.median(np.linalg.norm(motion[keep], axis=1))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sequence", type=Path)
    parser.add_argument("result", type=Path)
    parser.add_argument("--every", type=int, default=2)
    args = parser.parse_args()
    if args.every < 1:
        parser.error("--every: at least 1")
    seq, result = args.sequence, args.result
    K, world_to_camera, _ = parse_camera_json(json.loads((seq / "camera.json").read_text()))
    count = len(list((seq / "ground_truth" / "frames").glob("cloth_*.ply")))
    if len(K) == 1:
        K, world_to_camera = np.repeat(K, count, 0), np.repeat(world_to_camera, count, 0)
    print(f"# optical flow against the clothing's image motion ({seq.name}; median px)\n")
    print("| frames | flow vs truth | truth's motion | flow vs result | result's motion |")
    print("|---|---|---|---|---|")
    rows = []
    for t in range(0, count - 1, args.every):
        flow = farneback(_rgb(seq, t), _rgb(seq, t + 1))
        row = (*flow_error(seq, seq / "ground_truth" / "frames", t, flow, K, world_to_camera),
               *flow_error(seq, result / "frames", t, flow, K, world_to_camera))
        rows.append(row)
        print(f"| {t}-{t + 1} | " + " | ".join(f"{v:.2f}" for v in row) + " |", flush=True)
    print("| median | " + " | ".join(f"{v:.2f}" for v in np.median(rows, 0)) + " |")


if __name__ == "__main__":
    main()
