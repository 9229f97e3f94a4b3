"""Exact closest points against trimesh's triangle routine, on a random soup and edge cases."""

import warnings

import numpy as np
import trimesh

from d3human_addon.core.body.proximity import FACE, TriangleProximity


def test_matches_bruteforce_on_random_soup():
    rng = np.random.default_rng(0)
    verts = rng.normal(size=(300, 3))
    faces = rng.integers(0, 300, size=(500, 3))
    faces[0] = (0, 0, 1)  # degenerate triangle (a segment)
    pts = rng.normal(size=(400, 3)) * 1.5
    pts[0] = verts[0] + 0.01  # next to the degenerate triangle
    got = TriangleProximity(verts, faces).query(pts)
    tri = verts[faces]
    for i, p in enumerate(pts):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            cp = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(tri), 0))
        d = np.linalg.norm(cp - p, axis=1)
        assert abs(np.nanmin(d) - got.distance[i]) < 1e-9  # trimesh: nan on the degenerate one
    recon = np.einsum("ni,nij->nj", got.bary, tri[got.face])
    assert np.abs(recon - got.point).max() < 1e-9
    assert got.bary.min() >= -1e-9 and np.abs(got.bary.sum(1) - 1).max() < 1e-9


def test_features_of_a_single_triangle():
    prox = TriangleProximity(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))
    q = prox.query(np.array([[0.2, 0.2, 1.0], [-1, -1, 0], [0.5, -1, 0], [1, 1, 0]]))
    assert q.feature[0] == FACE and np.allclose(q.distance, [1.0, np.sqrt(2), 1.0, np.sqrt(0.5)])
    assert np.allclose(q.point[3], [0.5, 0.5, 0])
