"""The closest point of a triangle to a point (Voronoi regions), and the record of a query.

Both mesh searches of `proximity.py` (the exact BVH and the nearest-centroid candidates)
end here: they choose triangles, this finds the point on them and which feature (face, edge,
vertex) holds it. `sdf.py` signs distances by that feature's pseudo-normal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Feature codes of the closest point.
FACE, VERT_A, VERT_B, VERT_C, EDGE_AB, EDGE_AC, EDGE_BC = range(7)


@dataclass(frozen=True)
class Closest:
    """Per query point: distance (N,) float64 metres, face (N,) int64, bary (N, 3) float64,
    point (N, 3) float64 (closest surface point), feature (N,) int8 (FACE, VERT_*, EDGE_*)."""

    distance: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    point: np.ndarray
    feature: np.ndarray


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                               c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Barycentrics and feature of the closest point of each triangle (a, b, c) to p.

    Ericson's Voronoi-region test; degenerate triangles (segments, points) fall into their
    vertex and edge regions.
    Args:
        p, a, b, c: (N, 3) float64.
    Returns:
        bary: (N, 3) float64 weights of a, b, c; feature: (N,) int8 (FACE, VERT_*, EDGE_*).
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def ratio(num, den):
        return num / np.where(np.abs(den) > 1e-300, den, 1.0)

    denom = va + vb + vc
    v, w = ratio(vb, denom), ratio(vc, denom)
    bary = np.stack([1.0 - v - w, v, w], axis=-1)
    feature = np.full(len(p), FACE, np.int8)
    t_ab, t_ac = ratio(d1, d1 - d3), ratio(d2, d2 - d6)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    zero, one = np.zeros_like(d1), np.ones_like(d1)
    # Tested from the last region to the first, so that the first match (vertex A, B, edge
    # AB, vertex C, edge AC, edge BC, in that order) overrides the later ones.
    regions = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), (zero, 1.0 - t_bc, t_bc), EDGE_BC),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), (1.0 - t_ac, zero, t_ac), EDGE_AC),
        ((d6 >= 0) & (d5 <= d6), (zero, zero, one), VERT_C),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), (1.0 - t_ab, t_ab, zero), EDGE_AB),
        ((d3 >= 0) & (d4 <= d3), (zero, one, zero), VERT_B),
        ((d1 <= 0) & (d2 <= 0), (one, zero, zero), VERT_A),
    ]
    for mask, weights, code in regions:
        bary = np.where(mask[:, None], np.stack(weights, axis=-1), bary)
        feature[mask] = code
    return bary, feature
