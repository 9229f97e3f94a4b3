"""Benchmark of the tet geometry kit on a human-sized shape; prints a markdown table.

    .venv/bin/python bench/geometry.py [--cells 0.02 0.01] [--margin 0.03] [--steps 10]

For each cell size: build a narrow-band Kuhn grid around an analytic "human" (a union of
capsules and spheres, 1.8 m tall, Z up, A-pose; no body model needed), then time optimizer-like
steps: marching tets on offset vertices and a per-vertex sdf, hmSDF interpolation and split,
and the backward pass of a loss touching every output vertex. Each cell size runs in a fresh
process so the peak resident memory is its own. Timings depend on the machine's load.
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import statistics
import time

import numpy as np

# (start, end, radius) in metres, Z up, the person facing -Y.
_CAPSULES = [
    ((0.0, 0.0, 1.05), (0.0, 0.0, 1.38), 0.15),      # torso
    ((0.0, 0.0, 0.95), (0.0, 0.0, 1.05), 0.16),      # hips
    ((0.0, 0.0, 1.42), (0.0, 0.0, 1.52), 0.05),      # neck
    ((-0.18, 0.0, 1.38), (-0.42, 0.0, 1.16), 0.05),  # left upper arm
    ((-0.42, 0.0, 1.16), (-0.62, 0.0, 0.96), 0.04),  # left forearm
    ((0.18, 0.0, 1.38), (0.42, 0.0, 1.16), 0.05),
    ((0.42, 0.0, 1.16), (0.62, 0.0, 0.96), 0.04),
    ((-0.09, 0.0, 0.92), (-0.12, 0.0, 0.50), 0.075),  # left thigh
    ((-0.12, 0.0, 0.50), (-0.13, 0.0, 0.08), 0.055),  # left shin
    ((0.09, 0.0, 0.92), (0.12, 0.0, 0.50), 0.075),
    ((0.12, 0.0, 0.50), (0.13, 0.0, 0.08), 0.055),
    ((-0.13, -0.02, 0.04), (-0.13, -0.18, 0.04), 0.04),  # feet
    ((0.13, -0.02, 0.04), (0.13, -0.18, 0.04), 0.04),
]
_HEAD = ((0.0, -0.01, 1.65), 0.11)
BBOX_MIN, BBOX_MAX = (-0.75, -0.3, -0.05), (0.75, 0.25, 1.85)


def human_sdf(points: np.ndarray) -> np.ndarray:
    """(N,) float32 signed distance to the capsule human (exact outside, a bound inside)."""
    p = np.asarray(points, dtype=np.float32)
    best = np.linalg.norm(p - np.asarray(_HEAD[0], np.float32), axis=1) - _HEAD[1]
    for a, b, r in _CAPSULES:
        a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
        ab = b - a
        t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - a - t[:, None] * ab, axis=1) - r)
    return best


def _run_case(cell: float, margin: float, steps: int, threads: int, queue) -> None:
    import torch

    from d3human_addon.core.geometry.hmsdf import interpolate_on_surface, split_by_hmsdf
    from d3human_addon.core.geometry.marching_tets import marching_tets
    from d3human_addon.core.geometry.tetgrid import build_band_grid

    torch.set_num_threads(threads)
    base_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t0 = time.perf_counter()
    grid = build_band_grid(human_sdf, BBOX_MIN, BBOX_MAX, cell, margin, use_cache=False)
    build_s = time.perf_counter() - t0
    offsets = torch.zeros_like(grid.verts, requires_grad=True)
    sdf = grid.sdf.clone().requires_grad_(True)
    # "Clothing" above the waist; off the lattice planes so the cut crosses edges.
    hm = (grid.verts[:, 2] - 1.0037).clone().requires_grad_(True)
    fwd, bwd, cpu, surf = [], [], [], None
    for step in range(steps + 2):                               # 2 warm-up steps
        c0 = time.process_time()
        t0 = time.perf_counter()
        verts, faces, info = marching_tets(grid.verts + offsets, sdf, grid)
        split = split_by_hmsdf(verts, faces, interpolate_on_surface(hm, info))
        loss = split.verts.square().sum() + split.vert_hm.square().sum()
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        if step >= 2:
            fwd.append(t1 - t0)
            bwd.append(t2 - t1)
            cpu.append(time.process_time() - c0)
        surf = (verts.shape[0], faces.shape[0], split.faces.shape[0])
    queue.put(dict(cell=cell, threads=threads, margin=margin, verts=grid.num_verts, tets=grid.num_tets,
                   edges=grid.num_edges, surf=surf, build_s=build_s,
                   fwd_ms=1e3 * statistics.median(fwd), bwd_ms=1e3 * statistics.median(bwd),
                   cpu_ms=1e3 * statistics.median(cpu), base_mib=base_mib,
                   peak_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=float, nargs="+", default=[0.02, 0.01])
    parser.add_argument("--margin", type=float, default=0.03)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    ctx = multiprocessing.get_context("spawn")
    rows = []
    for cell in args.cells:
        for threads in args.threads:
            queue = ctx.Queue()
            proc = ctx.Process(target=_run_case, args=(cell, args.margin, args.steps,
                                                       threads, queue))
            proc.start()
            rows.append(queue.get())
            proc.join()
    print(f"Median of {args.steps} steps after 2 warm-up; "
          f"step = marching tets + hmSDF interpolation + split (fwd) and backward (bwd); "
          f"step CPU = process CPU time of a step, all threads (less sensitive to a busy "
          f"machine than wall time); peak = max resident memory of the process, with the "
          f"resident memory after importing torch in brackets.\n")
    print("| cell (cm) | torch threads | margin (cm) | grid verts | tets | edges | surface verts / faces "
          "| split faces | grid build (s) | fwd (ms) | bwd (ms) | step (ms) | step CPU (ms) "
          "| peak RSS (MiB) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        sv, sf, split_f = r["surf"]
        print(f"| {100 * r['cell']:g} | {r['threads']} | {100 * r['margin']:g} | {r['verts']:,} | {r['tets']:,} "
              f"| {r['edges']:,} | {sv:,} / {sf:,} | {split_f:,} | {r['build_s']:.2f} "
              f"| {r['fwd_ms']:.0f} | {r['bwd_ms']:.0f} | {r['fwd_ms'] + r['bwd_ms']:.0f} "
              f"| {r['cpu_ms']:.0f} | {r['peak_mib']:.0f} ({r['base_mib']:.0f}) |")


if __name__ == "__main__":
    main()
