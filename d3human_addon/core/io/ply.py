"""Triangle meshes on disk: our binary PLY writer (float32 vertices, int32 triangles,
DESIGN.md section 6) and a reader for any mesh file trimesh understands."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError
from .atomic import write_bytes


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


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh file -> verts (V, 3) float64, faces (F, 3) int64. InputError if bad."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh not found")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for broken files
        raise InputError(f"{path}: not a readable mesh ({exc})") from None
    verts = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise InputError(f"{path}: has no triangles")
    if not np.all(np.isfinite(verts)):
        raise InputError(f"{path}: has non-finite vertex coordinates")
    return verts, faces
