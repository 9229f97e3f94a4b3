"""Minimal binary PLY writer: float32 vertices, int32 triangles (DESIGN.md section 6)."""

from __future__ import annotations

import os

import numpy as np

from ..io.atomic import write_bytes


def write_ply(path: str | os.PathLike, verts: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh as little-endian binary PLY.

    Args:
        verts: (V, 3) float, metres (stored as float32).  faces: (F, 3) int (stored as int32).
    """
    verts = np.ascontiguousarray(verts, dtype="<f4").reshape(-1, 3)
    faces = np.ascontiguousarray(faces, dtype="<i4").reshape(-1, 3)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(verts)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\n"
              "end_header\n").encode("ascii")
    rows = np.zeros(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    rows["n"] = 3
    rows["v"] = faces
    write_bytes(path, header + verts.tobytes() + rows.tobytes())
