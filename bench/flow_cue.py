"""Is the video's optical flow evidence of where the clothing moves? Prints markdown.

    .venv/bin/python bench/flow_cue.py SEQ RESULT [--every 2]

For frame pairs (t, t + 1), t = 0, every, 2 every, ...: OpenCV's Farneback flow between the
two input images (the stages', `core/recon/shared/flow.py`), read at the garment's vertices
that face the camera and project onto clothing pixels of the input mask at t, against the
image motion of the same vertices (their projection at t + 1 minus at t) in the ground truth
(how well the flow measures the motion) and in the result (how far the result's motion is
from what the flow shows). Medians over the vertices, in pixels. No occlusion test beyond
the mask: an arm in front of the garment counts as garment. Silhouettes, which the
reconstruction fits, do not show a skirt that lags a turn (it moves along the view ray at
its silhouette's edges); its pattern's motion inside the silhouette does, and this
measures whether that motion is there to use.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from d3human_addon.core.geometry.normals import vertex_normals  # noqa: E402
from d3human_addon.core.io.layout import LABEL_CLOTH  # noqa: E402
from d3human_addon.core.io.ply import read_mesh  # noqa: E402
from d3human_addon.core.io.sequence import Sequence, load_sequence  # noqa: E402
from d3human_addon.core.recon.shared.flow import farneback  # noqa: E402
from d3human_addon.core.render.camera import Camera  # noqa: E402

FACING = 0.3  # cosine between the normal and the view ray below which a vertex is left out


def _rgb(seq: Sequence, frame: int) -> np.ndarray:
    return seq.image(frame).astype(np.float32) / 255.0


def image_motion(seq: Sequence, frames: Path, frame: int):
    """Projected garment vertices at `frame`, their image motion to frame + 1 and whether
    they face the camera; the garment must keep its vertices from one frame to the next."""
    verts0, faces = (np.asarray(a) for a in read_mesh(frames / f"cloth_{frame:06d}.ply"))
    verts1 = np.asarray(read_mesh(frames / f"cloth_{frame + 1:06d}.ply")[0])
    K, world_to_camera = (torch.as_tensor(a[frame:frame + 2]) for a in seq.cameras())
    camera = Camera(K, world_to_camera, seq.width, seq.height)
    both = torch.as_tensor(np.stack([verts0, verts1]), dtype=torch.float64)
    pixels = camera.world_to_pixels(both).numpy()
    points = camera.world_to_camera_points(both[:1])[0].numpy()
    normals = vertex_normals(verts0, faces) @ world_to_camera[0, :3, :3].numpy().T
    rays = points / np.linalg.norm(points, axis=1, keepdims=True)
    return pixels[0], pixels[1] - pixels[0], (normals * rays).sum(1) < -FACING


def flow_error(seq: Sequence, frames: Path, frame: int, flow: np.ndarray):
    """Median |flow - image motion| and median |image motion| of a garment's visible vertices."""
    mask = seq.mask(frame)
    pixels, motion, facing = image_motion(seq, frames, frame)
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
    seq, result = load_sequence(args.sequence), args.result
    print(f"# optical flow against the clothing's image motion ({seq.path.name}; median px)\n")
    print("| frames | flow vs truth | truth's motion | flow vs result | result's motion |")
    print("|---|---|---|---|---|")
    rows = []
    for t in range(0, seq.frames - 1, args.every):
        flow = farneback(_rgb(seq, t), _rgb(seq, t + 1))
        row = (*flow_error(seq, seq.path / "ground_truth" / "frames", t, flow),
               *flow_error(seq, result / "frames", t, flow))
        rows.append(row)
        print(f"| {t}-{t + 1} | " + " | ".join(f"{v:.2f}" for v in row) + " |", flush=True)
    print("| median | " + " | ".join(f"{v:.2f}" for v in np.median(rows, 0)) + " |")


if __name__ == "__main__":
    main()
