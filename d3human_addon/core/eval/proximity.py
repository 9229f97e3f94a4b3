"""Closest points on a triangle mesh, and area-uniform surface samples.

Numpy + scipy only, vectorized, chunked so that 100k queries stay within a few hundred MB.
The metrics (`chamfer.py`) and the synthetic garment builder (`core/synth`) both use these.

Why not `core.body.proximity.TriangleProximity` (exact, a BVH): measured here it is about
3x slower per query, and the metrics make 12 queries of 100k points per frame. Here the
candidates are the triangles of the k nearest centroids plus the nearest vertex: exact in
practice for points near the meshes we score, within a tiny relative error for far ones
(checked against brute force in tests/core/eval/test_proximity.py).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

# Candidate triangles per query: those of the k nearest triangle centroids. 8 is enough for
# the near-uniform meshes we score (body models, marching-tets surfaces, garments); the
# nearest-vertex distance is folded in as a second upper bound for odd triangles.
DEFAULT_CANDIDATES = 8
_CHUNK = 16384


def face_normals(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals and areas.

    Args:
        verts: (V, 3) float, metres.  faces: (F, 3) int.
    Returns:
        normals: (F, 3) float64 unit (zero for degenerate faces); areas: (F,) float64, m^2.
    """
    tri = np.asarray(verts, np.float64)[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1)
    normals = cross / np.maximum(length, 1e-30)[:, None]
    return normals, 0.5 * length


def sample_surface(verts: np.ndarray, faces: np.ndarray, count: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points uniformly distributed over the surface area.

    Args:
        verts: (V, 3) float, metres.  faces: (F, 3) int.  count: number of samples.
        rng: numpy Generator (seeded by the caller, so results are reproducible).
    Returns:
        points: (count, 3) float64, metres; normals: (count, 3) float64, the unit normal of
        the face each point lies on.
    """
    normals, areas = face_normals(verts, faces)
    total = areas.sum()
    if not total > 0:
        raise ValueError("cannot sample a mesh with zero surface area")
    face_idx = rng.choice(len(faces), size=count, p=areas / total)
    # Uniform barycentrics by the square-root trick (Osada et al. 2002).
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    tri = np.asarray(verts, np.float64)[np.asarray(faces)[face_idx]]
    points = ((1.0 - r1)[:, None] * tri[:, 0] + (r1 * (1.0 - r2))[:, None] * tri[:, 1]
              + (r1 * r2)[:, None] * tri[:, 2])
    return points, normals[face_idx]


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray,
                               c: np.ndarray) -> np.ndarray:
    """Barycentrics of the closest point of each triangle (a, b, c) to p (Voronoi regions).

    Args:
        p, a, b, c: (N, 3) float64.
    Returns:
        (N, 3) float64 barycentric weights of a, b, c.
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
    t_ab, t_ac = ratio(d1, d1 - d3), ratio(d2, d2 - d6)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    zero, one = np.zeros_like(d1), np.ones_like(d1)
    # Tested from the last region to the first, so that the first match (vertex A, B, edge
    # AB, vertex C, edge AC, edge BC, in that order) overrides the later ones.
    regions = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), (zero, 1.0 - t_bc, t_bc)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), (1.0 - t_ac, zero, t_ac)),
        ((d6 >= 0) & (d5 <= d6), (zero, zero, one)),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), (1.0 - t_ab, t_ab, zero)),
        ((d3 >= 0) & (d4 <= d3), (zero, one, zero)),
        ((d1 <= 0) & (d2 <= 0), (one, zero, zero)),
    ]
    for mask, weights in regions:
        bary = np.where(mask[:, None], np.stack(weights, axis=-1), bary)
    return bary


class MeshProximity:
    """Nearest surface point queries against one triangle mesh.

    Args:
        verts: (V, 3) float, metres.  faces: (F, 3) int.
        candidates: triangles examined per query (nearest centroids).
    """

    def __init__(self, verts: np.ndarray, faces: np.ndarray,
                 candidates: int = DEFAULT_CANDIDATES):
        self.verts = np.asarray(verts, np.float64)
        self.faces = np.asarray(faces, np.int64)
        if len(self.faces) == 0:
            raise ValueError("mesh has no faces")
        self.normals, self.areas = face_normals(self.verts, self.faces)
        self._centroid_tree = cKDTree(self.verts[self.faces].mean(axis=1))
        self._vertex_tree = cKDTree(self.verts)
        # One incident face per vertex, for the nearest-vertex upper bound.
        self._vertex_face = np.zeros(len(self.verts), np.int64)
        self._vertex_face[self.faces.ravel()] = np.repeat(np.arange(len(self.faces)), 3)
        self._vertex_corner = np.zeros(len(self.verts), np.int64)
        self._vertex_corner[self.faces.ravel()] = np.tile(np.arange(3), len(self.faces))
        self.k = int(min(candidates, len(self.faces)))

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Closest surface point of every query point.

        Args:
            points: (P, 3) float, metres.
        Returns:
            closest: (P, 3) float64; distance: (P,) float64, metres; face: (P,) int64 index of
            the triangle holding the closest point; bary: (P, 3) float64 barycentrics in it.
        """
        points = np.asarray(points, np.float64).reshape(-1, 3)
        out = [self._query_chunk(points[i:i + _CHUNK]) for i in range(0, len(points), _CHUNK)]
        if not out:
            return (np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)))
        return tuple(np.concatenate(parts) for parts in zip(*out))

    def _query_chunk(self, p):
        k = self.k
        _, cand = self._centroid_tree.query(p, k=k)
        cand = np.asarray(cand).reshape(len(p), k)
        tri = self.verts[self.faces[cand.ravel()]]             # (P * k, 3, 3)
        bary = closest_point_on_triangles(np.repeat(p, k, axis=0), tri[:, 0], tri[:, 1],
                                          tri[:, 2])
        closest = np.einsum("ni,nij->nj", bary, tri).reshape(len(p), k, 3)
        dist2 = ((closest - p[:, None]) ** 2).sum(-1)
        best = dist2.argmin(axis=1)
        rows = np.arange(len(p))
        face, dist2 = cand[rows, best], dist2[rows, best]
        closest, bary = closest[rows, best], bary.reshape(len(p), k, 3)[rows, best]
        # A vertex is a point of the surface too: where it is nearer, take it.
        vdist, vidx = self._vertex_tree.query(p)
        better = vdist ** 2 < dist2
        if np.any(better):
            vi = vidx[better]
            closest[better] = self.verts[vi]
            dist2[better] = vdist[better] ** 2
            face[better] = self._vertex_face[vi]
            onehot = np.zeros((len(vi), 3))
            onehot[np.arange(len(vi)), self._vertex_corner[vi]] = 1.0
            bary[better] = onehot
        return closest, np.sqrt(dist2), face, bary

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance signed by the side of the closest triangle (positive outside).

        The sign is that of (p - closest) . n_face, which is reliable for points near a
        closed, outward-oriented surface, not for points far inside thin parts.
        Returns:
            signed: (P,) float64, metres; closest: (P, 3); normal: (P, 3) unit, a pseudo
            normal pointing from the surface to the point where the point is off the surface.
        """
        closest, dist, face, _ = self.query(points)
        offset = np.asarray(points, np.float64) - closest
        normal = self.normals[face]
        side = np.einsum("ij,ij->i", offset, normal)
        sign = np.where(side >= 0, 1.0, -1.0)
        direction = np.where(dist[:, None] > 1e-9, offset / np.maximum(dist, 1e-12)[:, None],
                             normal)
        direction = direction * sign[:, None]
        return sign * dist, closest, direction
