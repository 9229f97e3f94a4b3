"""The triangle closest-point kernel: every Voronoi region of one triangle analytically,
random triangles against trimesh's routine, degenerate triangles."""

import warnings

import numpy as np
import trimesh

from d3human_addon.core.geometry.closest_point import (EDGE_AB, EDGE_AC, EDGE_BC, FACE, VERT_A,
                                                       VERT_B, VERT_C, closest_point_on_triangles)

A, B, C = np.array([0, 0, 0.0]), np.array([2, 0, 0.0]), np.array([0, 2, 0.0])


def kernel(points, a=A, b=B, c=C):
    n = len(points)
    return closest_point_on_triangles(np.asarray(points, float), np.tile(a, (n, 1)),
                                      np.tile(b, (n, 1)), np.tile(c, (n, 1)))


def test_every_region_of_one_triangle():
    # point, expected closest point, feature; z = 1 lifts each point off the plane.
    cases = [
        ((0.5, 0.5, 1), (0.5, 0.5, 0), FACE),
        ((-1, -1, 1), A, VERT_A),
        ((3, -1, 1), B, VERT_B),
        ((-1, 3, 1), C, VERT_C),
        ((1, -1, 1), (1, 0, 0), EDGE_AB),
        ((-1, 1, 1), (0, 1, 0), EDGE_AC),
        ((2, 2, 1), (1, 1, 0), EDGE_BC),
    ]
    bary, feature = kernel([p for p, _, _ in cases])
    closest = bary @ np.stack([A, B, C])
    np.testing.assert_allclose(closest, [q for _, q, _ in cases], atol=1e-15)
    assert feature.tolist() == [f for _, _, f in cases]
    assert bary.min() >= 0 and np.allclose(bary.sum(1), 1)


def test_random_triangles_match_trimesh():
    rng = np.random.default_rng(0)
    a, b, c, p = (rng.normal(size=(2000, 3)) for _ in range(4))
    bary, _ = closest_point_on_triangles(p * 2, a, b, c)
    ours = np.einsum("ni,nij->nj", bary, np.stack([a, b, c], 1))
    theirs = trimesh.triangles.closest_point(np.stack([a, b, c], 1), p * 2)
    assert np.abs(ours - theirs).max() < 1e-9


def test_degenerate_triangles_fall_on_their_segment_or_point():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division by zero on the way
        bary, feature = kernel([(1.5, 1, 0), (-1, 0, 0)], b=B, c=B)  # a segment A-B twice
        point_bary, _ = kernel([(1, 1, 1)], b=A, c=A)                 # a single point
    closest = bary @ np.stack([A, B, B])
    np.testing.assert_allclose(closest, [(1.5, 0, 0), A], atol=1e-15)
    assert feature[1] == VERT_A
    np.testing.assert_allclose(point_bary.sum(1), 1.0)
