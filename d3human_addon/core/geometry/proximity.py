"""Closest points on a triangle mesh (two searches), and area-uniform surface samples.

Numpy + scipy, vectorized. Both searches choose candidate triangles per point and finish
with `closest_point.closest_point_on_triangles`; both return a `Closest`:
- `TriangleProximity`: exact, a BVH searched breadth first. An implicit balanced binary
  tree over triangles sorted by median splits (node i of level l holds the triangles
  order[(i F) >> l : ((i + 1) F) >> l]); every point starts with an upper bound, its
  distance to the nearest mesh vertex (a k-d tree), and walks the tree level by level for
  all points at once, keeping the (point, node) pairs whose box is not farther than that
  bound; the surviving leaves' triangles are measured exactly. Signed distances, skin
  weights and garment transfer rely on it.
- `MeshProximity`: the triangles of the k nearest centroids plus the nearest vertex. About
  3x faster per query than the BVH (the metrics make 12 queries of 100k points per frame);
  exact in practice for points near the near-uniform meshes we score (body models,
  marching-tets surfaces, garments), within a tiny relative error for far ones (checked
  against brute force in tests/core/geometry/test_proximity.py).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from .closest_point import VERT_A, Closest, closest_point_on_triangles

# Candidate triangles per `MeshProximity` query: those of the k nearest triangle centroids.
# 8 is enough for the meshes we score; the nearest-vertex distance is folded in as a second
# candidate for odd triangles.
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
        raise InputError(f"cannot sample a mesh of zero surface area ({len(faces)} faces)")
    face_idx = rng.choice(len(faces), size=count, p=areas / total)
    # Uniform barycentrics by the square-root trick (Osada et al. 2002).
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    tri = np.asarray(verts, np.float64)[np.asarray(faces)[face_idx]]
    points = ((1.0 - r1)[:, None] * tri[:, 0] + (r1 * (1.0 - r2))[:, None] * tri[:, 1]
              + (r1 * r2)[:, None] * tri[:, 2])
    return points, normals[face_idx]


class _Mesh:
    """What both searches share: the checked arrays and a k-d tree of the used vertices
    (unused ones, such as a body model's eyeballs left out of its shell, are not surface)."""

    def __init__(self, verts: np.ndarray, faces: np.ndarray):
        self.verts = np.ascontiguousarray(verts, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"{type(self).__name__}: faces must be (F, 3) with F >= 1, got "
                             f"{self.faces.shape}")
        self.used_verts = np.unique(self.faces)
        self.vertex_tree = cKDTree(self.verts[self.used_verts])


def _safe_inverse(x: np.ndarray) -> np.ndarray:
    ok = x > 1e-300
    return np.where(ok, 1.0 / np.where(ok, x, 1.0), 0.0)


def _level_bounds(n_items: int, level: int) -> np.ndarray:
    return (np.arange((1 << level) + 1, dtype=np.int64) * n_items) >> level


class TriangleProximity(_Mesh):
    """Exact nearest-surface queries against one triangle mesh (a BVH, see module doc).

    Args:
        verts: (V, 3) float, metres.
        faces: (F, 3) int, F >= 1.
        leaf_size: at most this many triangles per BVH leaf.
    """

    def __init__(self, verts: np.ndarray, faces: np.ndarray, leaf_size: int = 4):
        super().__init__(verts, faces)
        n = len(self.faces)
        self.depth = max(0, int(np.ceil(np.log2(max(n / leaf_size, 1.0)))))
        corners = self.verts[self.faces]
        centroids = corners.mean(1)
        order = np.arange(n)
        for level in range(self.depth):
            bounds = _level_bounds(n, level)
            seg = np.repeat(np.arange(1 << level), np.diff(bounds))
            c = centroids[order]
            starts = bounds[:-1]
            nonempty = np.diff(bounds) > 0
            extent = np.zeros((1 << level, 3))
            extent[nonempty] = (np.maximum.reduceat(c, starts[nonempty], axis=0)
                                - np.minimum.reduceat(c, starts[nonempty], axis=0))
            axis = extent.argmax(1)[seg]
            order = order[np.lexsort((c[np.arange(n), axis], seg))]
        self.order = order
        self.tri = corners[order]
        self.tri_min, self.tri_max = self.tri.min(1), self.tri.max(1)
        # Node boxes of every level, computed from the leaves up.
        self.box_min, self.box_max = [], []
        for level in range(self.depth + 1):
            starts = _level_bounds(n, level)[:-1]
            lo = np.full((1 << level, 3), np.inf)
            hi = np.full((1 << level, 3), -np.inf)
            nonempty = np.diff(_level_bounds(n, level)) > 0
            lo[nonempty] = np.minimum.reduceat(self.tri_min, starts[nonempty], axis=0)
            hi[nonempty] = np.maximum.reduceat(self.tri_max, starts[nonempty], axis=0)
            self.box_min.append(lo)
            self.box_max.append(hi)
        # Per sorted triangle: origin and edges, their dot products (two dots per query pair).
        self.a = self.tri[:, 0]
        self.ab, self.ac = self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0]
        self.aa = np.einsum("ij,ij->i", self.ab, self.ab)
        self.bb = np.einsum("ij,ij->i", self.ac, self.ac)
        self.abac = np.einsum("ij,ij->i", self.ab, self.ac)
        # Inverses for `_distance2`; 0 for degenerate triangles/edges (their edges still count).
        self.inv_det = _safe_inverse(self.aa * self.bb - self.abac ** 2)
        self.inv_aa, self.inv_bb = _safe_inverse(self.aa), _safe_inverse(self.bb)
        self.inv_ee = _safe_inverse(self.aa + self.bb - 2 * self.abac)

    def _box_distance2(self, points, level, nodes):
        lo, hi = self.box_min[level][nodes], self.box_max[level][nodes]
        gap = np.maximum(np.maximum(lo - points, points - hi), 0.0)
        return (gap * gap).sum(1)

    def _distance2(self, p: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Squared distances (M,) of points p (M, 3) to sorted triangles t (M,): the plane
        distance when the projection falls inside, else the nearest of the three edges.
        Cheaper than `closest_point_on_triangles`, which runs on the winners only."""
        ap = p - self.a[t]
        d1 = np.einsum("ij,ij->i", self.ab[t], ap)
        d2 = np.einsum("ij,ij->i", self.ac[t], ap)
        pp = np.einsum("ij,ij->i", ap, ap)
        aa, bb, abac = self.aa[t], self.bb[t], self.abac[t]
        inv_det, inv_aa, inv_bb, inv_ee = (self.inv_det[t], self.inv_aa[t], self.inv_bb[t],
                                           self.inv_ee[t])
        v = (bb * d1 - abac * d2) * inv_det
        w = (aa * d2 - abac * d1) * inv_det
        inside = (v >= 0) & (w >= 0) & (v + w <= 1)
        plane = pp - v * d1 - w * d2  # |ap|^2 - |projection|^2
        s = np.clip(d1 * inv_aa, 0, 1)
        best = pp - s * (2 * d1 - s * aa)
        s = np.clip(d2 * inv_bb, 0, 1)
        np.minimum(best, pp - s * (2 * d2 - s * bb), out=best)
        eb = d2 - abac - d1 + aa  # (c - b) . (p - b)
        ee = aa + bb - 2 * abac
        s = np.clip(eb * inv_ee, 0, 1)
        np.minimum(best, pp - 2 * d1 + aa - s * (2 * eb - s * ee), out=best)
        return np.maximum(np.where(inside, plane, best), 0.0)

    def query(self, points: np.ndarray, chunk: int = 4096, workers: int = 1) -> Closest:
        """Exact nearest surface point for each of (N, 3) points (float, metres).

        Args:
            chunk: points processed together; small chunks keep the pair arrays in cache.
            workers: threads of the k-d tree query (-1: all cores).
        """
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        out = Closest(np.empty(n), np.empty(n, np.int64), np.empty((n, 3)), np.empty((n, 3)),
                      np.empty(n, np.int8))
        n_faces = len(self.faces)
        for start in range(0, n, chunk):
            pts = points[start:start + chunk]
            m = len(pts)
            upper, _ = self.vertex_tree.query(pts, workers=workers)
            bound2 = upper * upper * (1 + 1e-9) + 1e-18
            pid = np.arange(m)
            node = np.zeros(m, dtype=np.int64)
            for level in range(1, self.depth + 1):
                pid = np.repeat(pid, 2)
                node = np.repeat(node * 2, 2) + np.tile([0, 1], len(node))
                keep = self._box_distance2(pts[pid], level, node) <= bound2[pid]
                pid, node = pid[keep], node[keep]
            # Expand leaves into their triangles (pid stays sorted).
            bounds = _level_bounds(n_faces, self.depth)
            first, count = bounds[node], bounds[node + 1] - bounds[node]
            pid = np.repeat(pid, count)
            tri = np.repeat(first - np.cumsum(count) + count, count) + np.arange(count.sum())
            d2 = self._distance2(pts[pid], tri)
            # Per point, its first pair of smallest distance (pid is sorted).
            new_point = np.r_[True, pid[1:] != pid[:-1]]
            seg_min = np.minimum.reduceat(d2, np.flatnonzero(new_point))
            hit = np.flatnonzero(d2 <= seg_min[np.cumsum(new_point) - 1])
            best = hit[np.r_[True, pid[hit][1:] != pid[hit][:-1]]]
            t = tri[best]
            corners = self.tri[t]
            bary, feature = closest_point_on_triangles(pts, corners[:, 0], corners[:, 1],
                                                       corners[:, 2])
            closest = np.einsum("ni,nij->nj", bary, corners)
            sl = slice(start, start + m)
            out.distance[sl] = np.linalg.norm(pts - closest, axis=1)
            out.face[sl] = self.order[t]
            out.bary[sl] = bary
            out.point[sl] = closest
            out.feature[sl] = feature
        return out


class MeshProximity(_Mesh):
    """Fast nearest-surface queries against one triangle mesh (nearest centroids, see
    module doc), plus a face-normal signed distance for points near the surface.

    Args:
        verts: (V, 3) float, metres.  faces: (F, 3) int, F >= 1.
        candidates: triangles examined per query (nearest centroids).
    Attributes:
        normals: (F, 3) float64 unit face normals; areas: (F,) float64, m^2.
    """

    def __init__(self, verts: np.ndarray, faces: np.ndarray,
                 candidates: int = DEFAULT_CANDIDATES):
        super().__init__(verts, faces)
        self.normals, self.areas = face_normals(self.verts, self.faces)
        self._centroid_tree = cKDTree(self.verts[self.faces].mean(axis=1))
        # One incident face (and the corner it is) per vertex, for the nearest-vertex candidate.
        self._vertex_face = np.zeros(len(self.verts), np.int64)
        self._vertex_face[self.faces.ravel()] = np.repeat(np.arange(len(self.faces)), 3)
        self._vertex_corner = np.zeros(len(self.verts), np.int64)
        self._vertex_corner[self.faces.ravel()] = np.tile(np.arange(3), len(self.faces))
        self.k = int(min(candidates, len(self.faces)))

    def query(self, points: np.ndarray) -> Closest:
        """Closest surface point of every one of (P, 3) points (float, metres)."""
        points = np.asarray(points, np.float64).reshape(-1, 3)
        parts = [self._query_chunk(points[i:i + _CHUNK]) for i in range(0, len(points), _CHUNK)]
        if not parts:
            return Closest(np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)),
                           np.zeros((0, 3)), np.zeros(0, np.int8))
        return Closest(*(np.concatenate(field) for field in zip(*parts)))

    def _query_chunk(self, p):
        k = self.k
        _, cand = self._centroid_tree.query(p, k=k)
        cand = np.asarray(cand).reshape(len(p), k)
        tri = self.verts[self.faces[cand.ravel()]]             # (P * k, 3, 3)
        bary, feature = closest_point_on_triangles(np.repeat(p, k, axis=0), tri[:, 0],
                                                   tri[:, 1], tri[:, 2])
        closest = np.einsum("ni,nij->nj", bary, tri).reshape(len(p), k, 3)
        dist2 = ((closest - p[:, None]) ** 2).sum(-1)
        best = dist2.argmin(axis=1)
        rows = np.arange(len(p))
        face, dist2 = cand[rows, best], dist2[rows, best]
        closest, bary = closest[rows, best], bary.reshape(len(p), k, 3)[rows, best]
        feature = feature.reshape(len(p), k)[rows, best]
        # A vertex is a point of the surface too: where it is nearer, take it.
        vdist, vidx = self.vertex_tree.query(p)
        better = vdist ** 2 < dist2
        if np.any(better):
            vi = self.used_verts[vidx[better]]
            closest[better] = self.verts[vi]
            dist2[better] = vdist[better] ** 2
            face[better] = self._vertex_face[vi]
            onehot = np.zeros((len(vi), 3))
            onehot[np.arange(len(vi)), self._vertex_corner[vi]] = 1.0
            bary[better] = onehot
            feature[better] = VERT_A + self._vertex_corner[vi]
        return np.sqrt(dist2), face, bary, closest, feature

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance signed by the side of the closest triangle (positive outside).

        The sign is that of (p - closest) . n_face, which is reliable for points near a
        closed, outward-oriented surface, not for points far inside thin parts (`MeshSDF`
        signs exactly, by pseudo-normals).
        Returns:
            signed: (P,) float64, metres; closest: (P, 3); normal: (P, 3) unit, a pseudo
            normal pointing from the surface to the point where the point is off the surface.
        """
        near = self.query(points)
        offset = np.asarray(points, np.float64).reshape(-1, 3) - near.point
        normal = self.normals[near.face]
        side = np.einsum("ij,ij->i", offset, normal)
        sign = np.where(side >= 0, 1.0, -1.0)
        direction = np.where(near.distance[:, None] > 1e-9,
                             offset / np.maximum(near.distance, 1e-12)[:, None], normal)
        direction = direction * sign[:, None]
        return sign * near.distance, near.point, direction
