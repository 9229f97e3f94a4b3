"""Slow, readable references for the mesh queries (never used by the package)."""

from __future__ import annotations

import warnings

import numpy as np
import trimesh


def closest_distance_bruteforce(verts, faces, points):
    """Distance of each point to the mesh, every triangle tried (trimesh's triangle routine;
    it answers nan for a degenerate triangle, which is skipped)."""
    tri = np.asarray(verts, float)[np.asarray(faces)]
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, float)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            cp = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(tri), 0))
        out[i] = np.nanmin(np.linalg.norm(cp - p, axis=1))
    return out


def winding_number(verts, faces, points, chunk: int = 64):
    """Generalized winding number (Van Oosterom-Strackee solid angles), brute force."""
    tri = np.asarray(verts, float)[np.asarray(faces)]
    out = np.zeros(len(points))
    for s in range(0, len(points), chunk):
        p = np.asarray(points, float)[s:s + chunk, None]
        a, b, c = tri[None, :, 0] - p, tri[None, :, 1] - p, tri[None, :, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        dots = (np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la
                + np.einsum("pfi,pfi->pf", c, a) * lb)
        out[s:s + chunk] = np.arctan2(det, la * lb * lc + dots).sum(1) / (2 * np.pi)
    return out
