"""Benchmark of core.body: prints a markdown table.

    .venv/bin/python bench/body.py [--quick]

Times are medians of a few runs on CPU (torch threads = all cores). On a shared machine they
are noisy; compare numbers from the same run only.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from d3human_addon.core.body import load_body_model  # noqa: E402
from d3human_addon.core.body.skin_transfer import transfer_skin_weights  # noqa: E402
from d3human_addon.core.geometry.sdf import MeshSDF  # noqa: E402


def timed(fn, reps: int) -> float:
    fn()  # warm-up
    runs = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - start)
    return statistics.median(runs)


def tube(rings: int, sections: int):
    z, a = np.meshgrid(np.linspace(-0.45, 0.05, rings),
                       np.linspace(0, 2 * np.pi, sections, endpoint=False), indexing="ij")
    r = 0.17 + 0.2 * (0.05 - z)
    verts = np.stack([r * np.cos(a), r * np.sin(a) - 0.02, z], -1).reshape(-1, 3)
    idx = np.arange(rings * sections).reshape(rings, sections)
    nxt = np.roll(idx, -1, axis=1)
    quads = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], -1).reshape(-1, 4)
    return verts, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions and points")
    args = parser.parse_args()
    reps = 2 if args.quick else 5
    rows = []

    start = time.perf_counter()
    body = load_body_model("anny")
    rows.append(("anny load (warm cache)", f"{time.perf_counter() - start:.2f} s", ""))
    shape = body.default_shape()
    threads = torch.get_num_threads()
    for batch in (1, 24):
        aa = torch.randn(batch, body.num_bones, 3) * 0.2

        def fwd():
            with torch.no_grad():
                body.forward(shape, body.pose_from_axis_angle(aa, None, shape))

        def fwd_bwd(with_shape):
            s = shape.clone().requires_grad_(with_shape)
            a = aa.clone().requires_grad_()
            body.forward(s, body.pose_from_axis_angle(a, None, s)).verts.square().sum().backward()

        cases = [("forward", fwd, "13718 verts, 104 bones, our LBS"),
                 ("forward+backward", lambda: fwd_bwd(False), "grad wrt axis-angle pose"),
                 ("forward+backward", lambda: fwd_bwd(True), "grad wrt pose and phenotype")]
        for what, fn, notes in cases:
            cells = []
            for n in (1, threads):
                torch.set_num_threads(n)
                cells.append(f"{timed(fn, reps) * 1e3:.0f} ms")
            torch.set_num_threads(threads)
            rows.append((f"anny {what}, batch {batch}", " / ".join(cells),
                         f"{notes}; torch threads 1 / {threads}"))

    verts, _ = body.canonical(shape)
    faces, weights = body.shell_faces(), body.skinning_weights()
    tv, tf = tube(240, 128)
    seconds = timed(lambda: transfer_skin_weights(tv, tf, verts, faces, weights), max(1, reps // 2))
    rows.append(("skin transfer, 30k-vertex garment", f"{seconds:.2f} s",
                 f"{len(tv)} verts, nearest point + sparse smoothing solve"))

    sdf = MeshSDF(verts, faces)
    v = verts.numpy().astype(np.float64)
    rng = np.random.default_rng(0)
    n = 50_000 if args.quick else 200_000
    near = v[rng.integers(0, len(v), n)] + rng.normal(size=(n, 3)) * 0.02
    seconds = timed(lambda: sdf(near), 1)
    rows.append(("body SDF, points within ~2 cm", f"{n / seconds:,.0f} points/s", f"{n} points"))
    cell = 0.02 if args.quick else 0.01
    lo, hi = v.min(0) - 0.05, v.max(0) + 0.05
    grid = np.stack(np.meshgrid(*[np.arange(lo[i], hi[i], cell) for i in range(3)],
                                indexing="ij"), -1).reshape(-1, 3)
    seconds = timed(lambda: sdf(grid, band=0.04), 1)
    rows.append((f"body SDF, {cell * 100:.0f} cm bounding-box grid, band 4 cm",
                 f"{len(grid) / seconds:,.0f} points/s",
                 f"{len(grid)} points in {seconds:.1f} s"))
    sub = grid[rng.choice(len(grid), min(len(grid), 100_000), replace=False)]
    seconds = timed(lambda: sdf(sub), 1)
    rows.append(("body SDF, same grid, no band (exact everywhere)",
                 f"{len(sub) / seconds:,.0f} points/s", f"{len(sub)} random grid points"))

    print(f"core.body benchmark — {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads "
          "(shared machine: timings are noisy)\n")
    print("| what | time | notes |")
    print("|---|---|---|")
    for what, value, notes in rows:
        print(f"| {what} | {value} | {notes} |")


if __name__ == "__main__":
    main()
