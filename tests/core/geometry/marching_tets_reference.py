"""Slow, readable twins of the fast geometry ops, used only by the tests.

They share no code with `d3human_addon.core.geometry`: marching is done tet by tet with its own
case analysis and orients faces with the gradient of the linear sdf in the tet; the split
clips each triangle against the half-plane hm >= 0 (Sutherland-Hodgman).
"""

import numpy as np


def _cross_point(x_i, x_j, s_i, s_j):
    """Zero of the linear interpolation of s from x_i to x_j."""
    return x_i + (s_i / (s_i - s_j)) * (x_j - x_i)


def _linear_gradient(x, s):
    """Gradient of the linear function taking values s (4,) at corners x (4, 3)."""
    return np.linalg.solve(x[1:] - x[0], s[1:] - s[0])


def marching_tets_reference(verts, sdf, tets):
    """Per-tet marching tetrahedra.

    Args:
        verts: (V, 3) float64 corner positions; sdf: (V,) float64; tets: (T, 4) int.
    Returns:
        dict tet index -> list of triangles, each a (3, 3) float64 array of corner positions,
        wound so the normal has a positive component along the sdf gradient (outward).
    """
    out = {}
    for t, tet in enumerate(np.asarray(tets)):
        x, s = np.asarray(verts)[tet], np.asarray(sdf)[tet]
        inside = [c for c in range(4) if s[c] < 0]
        outside = [c for c in range(4) if s[c] >= 0]
        if len(inside) in (0, 4):
            continue
        if len(inside) == 2:
            (i0, i1), (o0, o1) = inside, outside
            quad = [_cross_point(x[i], x[o], s[i], s[o])
                    for i, o in ((i0, o0), (i0, o1), (i1, o1), (i1, o0))]
            tris = [np.array([quad[0], quad[1], quad[2]]), np.array([quad[0], quad[2], quad[3]])]
        else:
            lone = inside[0] if len(inside) == 1 else outside[0]
            rest = [c for c in range(4) if c != lone]
            tris = [np.array([_cross_point(x[lone], x[o], s[lone], s[o]) for o in rest])]
        grad = _linear_gradient(x, s)
        oriented = []
        for tri in tris:
            normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            oriented.append(tri if normal @ grad > 0 else tri[[0, 2, 1]])
        out[t] = oriented
    return out


def area_vector(tris):
    """Sum of the area vectors (normal * area) of a list of (3, 3) triangles."""
    return sum(0.5 * np.cross(t[1] - t[0], t[2] - t[0]) for t in tris)


def clip_polygon(points, values, keep_positive):
    """Clip a polygon with a linear field to values >= 0 (or <= 0): Sutherland-Hodgman."""
    sign = 1.0 if keep_positive else -1.0
    result = []
    n = len(points)
    for k in range(n):
        p, q = points[k], points[(k + 1) % n]
        vp, vq = sign * values[k], sign * values[(k + 1) % n]
        if vp >= 0:
            result.append(p)
        if (vp > 0 > vq) or (vp < 0 < vq):
            result.append(p + (vp / (vp - vq)) * (q - p))
    return result


def polygon_area(points):
    if len(points) < 3:
        return 0.0
    total = sum(np.cross(points[k] - points[0], points[k + 1] - points[0])
                for k in range(1, len(points) - 1))
    return float(np.linalg.norm(total)) / 2


def split_areas_reference(verts, faces, hm):
    """(F, 2) area of each triangle on the hm >= 0 side (col 1) and hm <= 0 side (col 0)."""
    out = np.zeros((len(faces), 2))
    for f, face in enumerate(np.asarray(faces)):
        pts, vals = list(np.asarray(verts)[face]), np.asarray(hm)[face]
        out[f, 1] = polygon_area(clip_polygon(pts, vals, True))
        out[f, 0] = polygon_area(clip_polygon(pts, vals, False))
    return out
