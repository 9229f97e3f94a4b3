"""UV layout of Build Scene's textures, before and after `core.geometry.uv_atlas`; prints a
markdown table.

    .venv/bin/python bench/uv_layout.py [--result RESULT ...] [--frames 2]

Meshes: the body and cloth templates of a `d3human synth` ground truth made here (64 px, two
frames: only the canonical meshes are read), plus those of each result folder given. For each:
islands (UV-connected face groups), the fraction of the unit square the UV triangles cover,
zero-area UV triangles (and, apart, triangles of zero area in 3D, which cannot have UV area),
and seconds to unwrap. "xatlas" is what `core.render.texture.unwrap` did before:
`xatlas.parametrize` on the mesh in metres with xatlas's default options. Both run in this
process one after the other, so their seconds compare; they depend on the machine's load.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def islands(loop_uvs: np.ndarray) -> int:
    """UV islands of (F*3, 2) per-corner UVs: faces joined where corners share a UV."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    q = np.round(np.asarray(loop_uvs, np.float64) * 2 ** 22).astype(np.int64)
    _, vid = np.unique(q[:, 0] * 2 ** 23 + q[:, 1], return_inverse=True)
    faces = len(vid) // 3
    incidence = coo_matrix((np.ones(len(vid)), (np.repeat(np.arange(faces), 3), vid)),
                           shape=(faces, vid.max() + 1)).tocsr()
    return connected_components(incidence @ incidence.T, directed=False)[0]


def measure(verts: np.ndarray, faces: np.ndarray, loop_uvs: np.ndarray) -> dict:
    t = np.asarray(loop_uvs, np.float64).reshape(-1, 3, 2)
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    uv_area = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / 2
    p = verts[faces]
    area3d = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) / 2
    return {"islands": islands(loop_uvs), "used": float(uv_area.sum()),
            "zero": int((uv_area <= 1e-12).sum()), "degenerate": int((area3d <= 0).sum())}


def old_unwrap(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    import xatlas

    vmapping, indices, uvs = xatlas.parametrize(verts.astype(np.float32),
                                                faces.astype(np.uint32))
    return uvs[indices].reshape(-1, 2)


def synth_meshes(folder: Path, frames: int) -> dict[str, Path]:
    subprocess.run([sys.executable, "-m", "d3human_addon.cli", "synth", str(folder),
                    "--frames", str(frames), "--resolution", "64"], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    truth = folder / "ground_truth"
    return {"synth body": truth / "canonical_body.ply",
            "synth cloth": truth / "canonical_cloth.ply"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--result", action="append", default=[],
                        help="a result folder whose template/body.ply and cloth.ply to add")
    parser.add_argument("--frames", type=int, default=2)
    args = parser.parse_args()

    from d3human_addon.core.io.ply import read_mesh
    from d3human_addon.core.render.texture import unwrap

    with tempfile.TemporaryDirectory(prefix="d3human-uv-bench-") as tmp:
        meshes = synth_meshes(Path(tmp) / "synth", args.frames)
        for result in args.result:
            name = Path(result).name
            meshes[f"{name} body"] = Path(result) / "template" / "body.ply"
            meshes[f"{name} cloth"] = Path(result) / "template" / "cloth.ply"
        print("| mesh | triangles | degenerate | unwrap | islands | used | zero-area UV | s |")
        print("|---|---|---|---|---|---|---|---|")
        for name, path in meshes.items():
            verts, faces = read_mesh(path)
            for label, run in (("xatlas", old_unwrap), ("uv_atlas", unwrap)):
                started = time.perf_counter()
                loop_uvs = run(verts, faces)
                seconds = time.perf_counter() - started
                m = measure(verts, faces, loop_uvs)
                print(f"| {name} | {len(faces)} | {m['degenerate']} | {label} | {m['islands']} "
                      f"| {m['used']:.1%} | {m['zero']} | {seconds:.1f} |", flush=True)


if __name__ == "__main__":
    main()
