"""Exact closest points on a triangle mesh, vectorized (numpy): a BVH searched breadth first.

`TriangleProximity(verts, faces).query(points)` returns, for every point, the nearest point
on the mesh, its triangle, barycentric coordinates and which feature of the triangle (face,
edge, vertex) it lies on. Exact, not approximate:
- the BVH is an implicit balanced binary tree over triangles sorted by median splits
  (node i of level l holds the triangles order[(i F) >> l : ((i + 1) F) >> l]);
- every query point starts with an upper bound, its distance to the nearest mesh vertex
  (a k-d tree query), and walks the tree level by level for all points at once, keeping
  the (point, node) pairs whose box is not farther than that bound;
- the surviving leaves' triangles are measured exactly (Voronoi regions of the triangle).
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


def _safe_inverse(x: np.ndarray) -> np.ndarray:
    ok = x > 1e-300
    return np.where(ok, 1.0 / np.where(ok, x, 1.0), 0.0)


def _level_bounds(n_items: int, level: int) -> np.ndarray:
    return (np.arange((1 << level) + 1, dtype=np.int64) * n_items) >> level


class TriangleProximity:
    """Nearest-surface queries against one triangle mesh.

    Args:
        verts: (V, 3) float, metres.
        faces: (F, 3) int, F >= 1.
        leaf_size: at most this many triangles per BVH leaf.
    """

    def __init__(self, verts: np.ndarray, faces: np.ndarray, leaf_size: int = 4):
        from scipy.spatial import cKDTree

        self.verts = np.ascontiguousarray(verts, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        n = len(self.faces)
        if n == 0:
            raise ValueError("TriangleProximity needs at least one triangle")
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
        tri = corners[order]
        self.tri_min, self.tri_max = tri.min(1), tri.max(1)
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
        self.a = tri[:, 0]
        self.ab, self.ac = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        self.aa = np.einsum("ij,ij->i", self.ab, self.ab)
        self.bb = np.einsum("ij,ij->i", self.ac, self.ac)
        self.abac = np.einsum("ij,ij->i", self.ab, self.ac)
        # Inverses for `_distance2`; 0 for degenerate triangles/edges (their edges still count).
        self.inv_det = _safe_inverse(self.aa * self.bb - self.abac ** 2)
        self.inv_aa, self.inv_bb = _safe_inverse(self.aa), _safe_inverse(self.bb)
        self.inv_ee = _safe_inverse(self.aa + self.bb - 2 * self.abac)
        self.vertex_tree = cKDTree(self.verts[np.unique(self.faces)])

    def _box_distance2(self, points, level, nodes):
        lo, hi = self.box_min[level][nodes], self.box_max[level][nodes]
        gap = np.maximum(np.maximum(lo - points, points - hi), 0.0)
        return (gap * gap).sum(1)

    def _distance2(self, p: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Squared distances (M,) of points p (M, 3) to sorted triangles t (M,): the plane
        distance when the projection falls inside, else the nearest of the three edges."""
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

    def _exact(self, p: np.ndarray, t: np.ndarray):
        """Squared distances, (v, w) barycentrics and features of points p (M, 3) to sorted
        triangles t (M,)."""
        ap = p - self.a[t]
        ab, ac = self.ab[t], self.ac[t]
        d1 = np.einsum("ij,ij->i", ab, ap)
        d2 = np.einsum("ij,ij->i", ac, ap)
        aa, bb, abac = self.aa[t], self.bb[t], self.abac[t]
        d3, d4, d5, d6 = d1 - aa, d2 - abac, d1 - abac, d2 - bb
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        with np.errstate(divide="ignore", invalid="ignore"):
            den = va + vb + vc
            t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            t_ac = d2 / (d2 - d6)
            t_ab = d1 / (d1 - d3)
            conds = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3),
                     (vc <= 0) & (d1 >= 0) & (d3 <= 0), (d6 >= 0) & (d5 <= d6),
                     (vb <= 0) & (d2 >= 0) & (d6 <= 0),
                     (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
            v = np.select(conds, [0.0, 1.0, t_ab, 0.0, 0.0, 1.0 - t_bc], vb / den)
            w = np.select(conds, [0.0, 0.0, 0.0, 1.0, t_ac, t_bc], vc / den)
        feature = np.select(conds, [VERT_A, VERT_B, EDGE_AB, VERT_C, EDGE_AC, EDGE_BC], FACE)
        v, w = np.nan_to_num(v), np.nan_to_num(w)  # degenerate triangles
        q = ap - v[:, None] * ab - w[:, None] * ac  # p - closest
        return (q * q).sum(1), v, w, feature.astype(np.int8)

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
            _, v, w, feat = self._exact(pts[pid[best]], tri[best])
            sl = slice(start, start + m)
            t = tri[best]
            bary = np.stack([1 - v - w, v, w], 1)
            closest = self.a[t] + v[:, None] * self.ab[t] + w[:, None] * self.ac[t]
            out.distance[sl] = np.linalg.norm(pts - closest, axis=1)
            out.face[sl] = self.order[t]
            out.bary[sl] = bary
            out.point[sl] = closest
            out.feature[sl] = feat
        return out
