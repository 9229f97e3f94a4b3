"""How Build Scene cuts reconstructed outfits into garments; prints a markdown table.

    .venv/bin/python bench/pieces.py RESULT [RESULT ...] [--texture-size 512]

For each result folder of a synthetic sequence: bake its garment texture from its sequence
(as Build Scene does), split the garment (`core.body.garment_pieces.split_outfit`), compare
with the ground truth, whose pieces are the connected parts of its canonical clothing: the
number of pieces, the kinds named, the largest colour change found at a seam, and the share
of the garment's area on the right piece (each reconstructed face takes the piece of the
nearest ground-truth vertex; only when the counts agree).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def score(result_dir: str, texture_size: int) -> dict:
    from scipy.spatial import cKDTree

    from d3human_addon.core.body.garment_pieces import face_colours, split_outfit
    from d3human_addon.core.geometry.mesh import face_areas
    from d3human_addon.core.geometry.regions import connected_components
    from d3human_addon.core.io.ply import read_mesh
    from d3human_addon.core.io.result import load_result
    from d3human_addon.core.render.texture import bake_result_textures

    result = load_result(result_dir)
    texture = bake_result_textures(result, texture_size, parts=("cloth",))["cloth"]
    start = time.perf_counter()
    pieces = split_outfit(result.cloth_verts, result.cloth_faces, result.cloth_weights,
                          result.bone_names, result.parents, result.rest_joints,
                          face_colours(texture.loop_uvs, texture.image))
    seconds = time.perf_counter() - start
    gt_verts, gt_faces = read_mesh(Path(result.sequence) / "ground_truth" /
                                   "canonical_cloth.ply")
    count, gt_labels = connected_components(gt_faces)
    vertex_piece = np.zeros(len(gt_verts), np.int64)
    vertex_piece[gt_faces.ravel()] = np.repeat(gt_labels, 3)
    centres = result.cloth_verts[result.cloth_faces].mean(axis=1)
    truth = vertex_piece[cKDTree(gt_verts).query(centres)[1]]
    area = face_areas(result.cloth_verts, result.cloth_faces)
    right = None
    if pieces.count == count == 2:
        agree = (area * (pieces.labels == truth)).sum() / area.sum()
        right = max(agree, 1 - agree)
    elif pieces.count == count == 1:
        right = 1.0
    return {"result": Path(result_dir).name, "truth": count, "pieces": pieces.count,
            "kinds": ", ".join(str(k) for k in pieces.kinds),
            "seam": pieces.seam_distance, "right": right, "seconds": seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="+", help="result folders of synthetic sequences")
    parser.add_argument("--texture-size", type=int, default=512)
    args = parser.parse_args()
    print("| result | pieces (truth) | kinds | largest colour change | area on the right "
          "piece | split s |")
    print("|---|---|---|---|---|---|")
    for folder in args.results:
        row = score(folder, args.texture_size)
        right = "-" if row["right"] is None else f"{100 * row['right']:.1f}%"
        print(f"| {row['result']} | {row['pieces']} ({row['truth']}) | {row['kinds']} | "
              f"{row['seam']:.2f} | {right} | {row['seconds']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
