"""Slow, readable reference rasterizer for tests only: a loop over pixels and triangles.

Deliberately formulated differently from the fast backend: project to the screen first (only
triangles with every vertex in front of the camera, w > 0), use 2D edge functions, then make the
screen-space barycentrics perspective-correct by dividing by w. Same contract: (u, v, z/w, id + 1).
"""
from __future__ import annotations

import numpy as np


def _edge(a, b, p):
    return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])


def rasterize_reference(clip: np.ndarray, faces: np.ndarray, height: int, width: int) -> np.ndarray:
    """clip (V, 4), faces (F, 3) -> (H, W, 4) float64 (u, v, z/w, face + 1), zeros where empty."""
    clip = np.asarray(clip, dtype=np.float64)
    out = np.zeros((height, width, 4))
    best = np.full((height, width), np.inf)
    for f, (i0, i1, i2) in enumerate(np.asarray(faces)):
        v = clip[[i0, i1, i2]]
        if not (v[:, 3] > 0).all():
            continue
        s = v[:, :2] / v[:, 3:4]            # screen (ndc) positions
        zw = v[:, 2] / v[:, 3]              # z/w is linear in screen space
        area = _edge(s[0], s[1], s[2])
        if area == 0:
            continue
        for row in range(height):
            py = -1.0 + (2 * row + 1) / height
            for col in range(width):
                px = -1.0 + (2 * col + 1) / width
                p = (px, py)
                b = np.array([_edge(s[1], s[2], p), _edge(s[2], s[0], p), _edge(s[0], s[1], p)]) / area
                if (b < 0).any():
                    continue
                depth = float(b @ zw)
                if depth < -1 or depth > 1:
                    continue
                if depth < best[row, col]:  # strict: ties keep the lower face index
                    best[row, col] = depth
                    lam = (b / v[:, 3]) / (b / v[:, 3]).sum()
                    out[row, col] = (lam[0], lam[1], depth, f + 1)
    return out


def interpolate_reference(attr: np.ndarray, rast: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """attr (V, C), rast (H, W, 4) -> (H, W, C) by a loop over pixels."""
    H, W, _ = rast.shape
    out = np.zeros((H, W, attr.shape[1]))
    for row in range(H):
        for col in range(W):
            u, v, _, fid = rast[row, col]
            if fid > 0:
                a = attr[faces[int(fid) - 1]]
                out[row, col] = u * a[0] + v * a[1] + (1 - u - v) * a[2]
    return out
