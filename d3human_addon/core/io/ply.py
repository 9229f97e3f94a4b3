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
    """A triangle mesh file -> verts (V, 3) float64, faces (F, 3) int64.

    Raises:
        InputError: the file is missing or not a regular file, does not parse, has no
            triangles, a face index outside 0 .. V - 1, a non-finite vertex, or no surface
            (every triangle of zero area).
    """
    import trimesh

    from .layout import non_regular_kind

    path = Path(path)
    kind = non_regular_kind(path)
    if kind == "missing":
        raise InputError(f"{path}: mesh not found")
    if kind:
        raise InputError(f"{path}: mesh is {kind}, not a regular file")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for broken files
        raise InputError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"{path}: has no triangles (holds a {type(mesh).__name__})")
    verts = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces)
    if verts.ndim != 2 or verts.shape[1] != 3:
        raise InputError(f"{path}: vertices have shape {verts.shape}, expected (V, 3)")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise InputError(f"{path}: has no triangles")
    if faces.dtype.kind not in "iu":
        raise InputError(f"{path}: face indices are {faces.dtype}, not integers")
    faces = faces.astype(np.int64)
    bad = (faces < 0) | (faces >= len(verts))
    if bad.any():
        face = int(np.flatnonzero(bad.any(axis=1))[0])
        raise InputError(f"{path}: face {face} has vertex index {int(faces[bad][0])} outside "
                         f"0..{len(verts) - 1} ({int(bad.any(axis=1).sum())} bad face(s))")
    if not np.all(np.isfinite(verts)):
        raise InputError(f"{path}: has non-finite vertex coordinates")
    tri = verts[faces]
    with np.errstate(over="ignore", invalid="ignore"):
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                    axis=1).sum()
    if not np.isfinite(area):
        raise InputError(f"{path}: vertex coordinates too large to measure the surface")
    if area <= 0.0:
        raise InputError(f"{path}: has no surface (all {len(faces)} triangles have zero area)")
    return verts, faces
