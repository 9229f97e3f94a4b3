"""Benchmark of the differentiable rasterizer: rasterize + interpolate + antialias (+ backward).

Prints a markdown table. Run: .venv/bin/python bench/render.py [--quick] [--threads N]
The mesh is a body-like union of capsules and a head sphere (~27k faces, closed components that
overlap, like a body model's limbs would), seen by a camera 2.6 m away filling ~2/3 of the height.
"""
from __future__ import annotations

import argparse
import ctypes
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from d3human_addon.core.render import Camera, Rasterizer, nvdiffrast_available  # noqa: E402


def capsule(radius: float, half_length: float, edge: float):
    """Closed capsule along +Z with near-uniform triangles of about `edge` metres (numpy arrays)."""
    arc = math.pi * radius + 2 * half_length
    rings = max(3, int(round(arc / edge)))
    around = max(6, int(round(2 * math.pi * radius / edge)))
    t = np.linspace(0.0, arc, rings + 1)[1:-1]
    cap = 0.5 * math.pi * radius
    phi = np.clip(t, 0, cap) / radius + np.clip(t - cap - 2 * half_length, 0, cap) / radius
    z = -half_length - radius * np.cos(phi) + np.clip(t - cap, 0, 2 * half_length)
    rho = radius * np.sin(phi)
    ang = np.linspace(0, 2 * math.pi, around, endpoint=False)
    ring = np.stack([rho[:, None] * np.cos(ang), rho[:, None] * np.sin(ang),
                     np.broadcast_to(z[:, None], (len(z), around))], -1).reshape(-1, 3)
    verts = np.concatenate([ring, [[0, 0, -half_length - radius], [0, 0, half_length + radius]]])
    k, j = np.meshgrid(np.arange(len(z) - 1), np.arange(around), indexing="ij")
    a, b = k * around + j, k * around + (j + 1) % around
    c, d = a + around, b + around
    quads = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    bottom, top = len(ring), len(ring) + 1
    j = np.arange(around)
    fans = np.concatenate([np.stack([np.full(around, bottom), (j + 1) % around, j], -1),
                           np.stack([np.full(around, top), (len(z) - 1) * around + j,
                                     (len(z) - 1) * around + (j + 1) % around], -1)])
    return verts, np.concatenate([quads, fans])


def body_like_mesh(target_faces: int = 27000, seed: int = 0):
    """(V, 3) float32 metres, (F, 3) int64: torso, limbs and head as overlapping closed capsules."""
    rng = np.random.default_rng(seed)
    # (radius, half length, centre, axis) per part, metres, Z up (Blender world).
    parts = [(0.16, 0.22, (0, 0, 1.25), (0, 0, 1)), (0.11, 0.0, (0, 0, 1.72), (0, 0, 1)),
             (0.06, 0.28, (0.32, 0, 1.25), (1, 0, -0.6)), (0.06, 0.28, (-0.32, 0, 1.25), (-1, 0, -0.6)),
             (0.08, 0.4, (0.1, 0, 0.5), (0.1, 0, 1)), (0.08, 0.4, (-0.1, 0, 0.5), (-0.1, 0, 1))]
    area = sum(4 * math.pi * r * r + 4 * math.pi * r * h for r, h, _, _ in parts)
    # Triangles are about right-angled with legs `edge` (area edge^2 / 2); 2.3 absorbs the rounding.
    edge = math.sqrt(2.3 * area / target_faces)
    verts, faces, offset = [], [], 0
    for radius, half, centre, axis in parts:
        v, f = capsule(radius, half, edge)
        axis = np.asarray(axis, float) / np.linalg.norm(axis)
        v = v @ trimesh.geometry.align_vectors([0, 0, 1], axis)[:3, :3].T + np.asarray(centre)
        v = v + 0.002 * rng.standard_normal(v.shape)
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    return (torch.tensor(np.concatenate(verts), dtype=torch.float32),
            torch.tensor(np.concatenate(faces), dtype=torch.int64))


def front_camera(size: int, batch: int = 1) -> Camera:
    """Cameras on a circle around the mesh, looking at (0, 0, 1), image size x size."""
    Ks, w2cs = [], []
    for i in range(batch):
        a = 2 * math.pi * i / max(batch, 1)
        eye = np.array([2.6 * math.sin(a), -2.6 * math.cos(a), 1.0])
        fwd = np.array([0.0, 0.0, 1.0]) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd])
        w2c = np.eye(4)
        w2c[:3, :3], w2c[:3, 3] = R, -R @ eye
        f = 1.2 * size
        Ks.append([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]])
        w2cs.append(w2c)
    return Camera(torch.tensor(np.array(Ks)), torch.tensor(np.array(w2cs)), size, size)


def step(rasterizer, camera, verts, faces, colors, backward: bool):
    v = verts.detach().requires_grad_(backward)
    clip = camera.project_to_clip(v).float()
    rast = rasterizer.rasterize(clip, faces, camera.resolution)
    col = rasterizer.interpolate(colors, rast, faces)
    img = rasterizer.antialias(col, rast, clip, faces)
    if backward:
        img.square().sum().backward()
    return img


def time_case(rasterizer, camera, verts, faces, colors, backward, repeats, device):
    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()
    for _ in range(2):
        step(rasterizer, camera, verts, faces, colors, backward)
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step(rasterizer, camera, verts, faces, colors, backward)
        sync()
        times.append(time.perf_counter() - t0)
    per_view = 1000.0 * np.asarray(times) / camera.batch_size
    return float(np.median(per_view)), float(per_view.min())


def _proc_status_kb(field: str):
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def peak_memory_mb(rasterizer, camera, verts, faces, colors, device):
    """Extra memory one fwd+bwd step needs at its peak, MB."""
    if device.type == "cuda":
        torch.cuda.synchronize()
        base = torch.cuda.memory_allocated()
        torch.cuda.reset_peak_memory_stats()
        step(rasterizer, camera, verts, faces, colors, True)
        torch.cuda.synchronize()
        return (torch.cuda.max_memory_allocated() - base) / 2**20
    # torch's CPU allocator bypasses tracemalloc: reset the kernel's RSS high-water mark (Linux
    # clear_refs 5) and read it back. Approximate: malloc may keep freed pages resident.
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)  # hand cached free pages back first
    except (OSError, AttributeError):
        pass
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return float("nan")
    before = _proc_status_kb("VmRSS")
    step(rasterizer, camera, verts, faces, colors, True)
    peak = _proc_status_kb("VmHWM")
    return (peak - before) / 1024 if peak is not None and before is not None else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="256 px, batch 1 only")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    verts, faces = body_like_mesh()
    colors = torch.rand(verts.shape[0], 3, generator=torch.Generator().manual_seed(0))
    cases = [(256, 1)] if args.quick else [(256, 1), (256, 4), (512, 1), (512, 4)]
    print(f"mesh: {verts.shape[0]} verts, {faces.shape[0]} faces; CPU threads: {args.threads}\n")
    print("| device | backend | size | batch | ms/view fwd (median / best) "
          "| ms/view fwd+bwd (median / best) | peak MB |")
    print("|---|---|---|---|---|---|---|")
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    results = {}
    for device in devices:
        backends = ["torch"] + (["nvdiffrast"] if device.type == "cuda" and nvdiffrast_available() else [])
        for backend in backends:
            r = Rasterizer(backend)
            v, f, c = verts.to(device), faces.to(device), colors.to(device)
            for size, batch in cases:
                cam = front_camera(size, batch).to(device, torch.float32)
                fwd = time_case(r, cam, v, f, c, False, args.repeats, device)
                both = time_case(r, cam, v, f, c, True, args.repeats, device)
                mem = peak_memory_mb(r, cam, v, f, c, device)
                results[device.type, backend, size, batch] = both[0]
                print(f"| {device.type} | {backend} | {size} | {batch} | {fwd[0]:.1f} / {fwd[1]:.1f} "
                      f"| {both[0]:.1f} / {both[1]:.1f} | {mem:.0f} |", flush=True)
    if any(key[1] == "nvdiffrast" for key in results):
        print("\n| CUDA size | batch | torch ms/view fwd+bwd | nvdiffrast ms/view fwd+bwd "
              "| torch / nvdiffrast |")
        print("|---|---|---|---|---|")
        for size, batch in cases:
            t, n = results["cuda", "torch", size, batch], results["cuda", "nvdiffrast", size, batch]
            print(f"| {size} | {batch} | {t:.2f} | {n:.2f} | {t / n:.1f}x |")
    print("\nms: median / best of --repeats runs, per view (batch time / batch). peak MB: extra "
          "memory of one fwd+bwd step (CPU: RSS high-water mark above the RSS before the step; "
          "CUDA: max allocated above allocated before).")


if __name__ == "__main__":
    main()
