"""Both mesh searches against brute force (trimesh's triangle routine), surface samples."""

import numpy as np
import pytest
import trimesh

from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.closest_point import FACE, VERT_A
from d3human_addon.core.geometry.proximity import MeshProximity, TriangleProximity, sample_surface
from tests.core.geometry.proximity_reference import closest_distance_bruteforce


def bumpy_mesh():
    """A sphere with bumps and irregular triangles: concave and convex regions."""
    mesh = trimesh.creation.icosphere(3, 0.3)
    x, y = mesh.vertices[:, :1], mesh.vertices[:, 1:2]
    v = mesh.vertices * (1.0 + 0.15 * np.sin(7 * x) * np.cos(5 * y))
    return v, mesh.faces


def check_consistent(near, verts, faces, points):
    """The reported point lies on the reported face at the reported barycentrics."""
    rebuilt = np.einsum("pc,pcj->pj", near.bary, np.asarray(verts)[faces[near.face]])
    assert np.abs(rebuilt - near.point).max() < 1e-9
    assert np.allclose(np.linalg.norm(points - near.point, axis=1), near.distance)
    assert near.bary.min() >= -1e-9 and np.abs(near.bary.sum(1) - 1).max() < 1e-9


def test_bvh_matches_bruteforce_on_random_soup():
    rng = np.random.default_rng(0)
    verts = rng.normal(size=(300, 3))
    faces = rng.integers(0, 300, size=(500, 3))
    faces[0] = (0, 0, 1)  # degenerate triangle (a segment)
    pts = rng.normal(size=(400, 3)) * 1.5
    pts[0] = verts[0] + 0.01  # next to the degenerate triangle
    got = TriangleProximity(verts, faces).query(pts)
    assert np.abs(got.distance - closest_distance_bruteforce(verts, faces, pts)).max() < 1e-9
    check_consistent(got, verts, faces, pts)


def test_bvh_features_of_a_single_triangle():
    prox = TriangleProximity(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))
    q = prox.query(np.array([[0.2, 0.2, 1.0], [-1, -1, 0], [0.5, -1, 0], [1, 1, 0]]))
    assert q.feature[0] == FACE and q.feature[1] == VERT_A
    assert np.allclose(q.distance, [1.0, np.sqrt(2), 1.0, np.sqrt(0.5)])
    assert np.allclose(q.point[3], [0.5, 0.5, 0])


@pytest.mark.parametrize("search", [MeshProximity, TriangleProximity])
def test_distances_match_brute_force_near_and_far(search):
    verts, faces = bumpy_mesh()
    rng = np.random.default_rng(0)
    near, _ = sample_surface(verts, faces, 150, rng)
    near = near + rng.normal(size=near.shape) * 0.01
    far = rng.normal(size=(50, 3)) * 0.8
    points = np.concatenate([near, far])
    got = search(verts, faces).query(points)
    assert np.abs(got.distance - closest_distance_bruteforce(verts, faces, points)).max() < 1e-9
    check_consistent(got, verts, faces, points)


def test_unused_vertices_are_not_surface():
    """A vertex no face uses (a body model's eyeball left out of its shell) is never the
    closest point."""
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 0.5]], float)
    faces = np.array([[0, 1, 2]])
    point = np.array([[0.2, 0.2, 0.6]])
    for search in (MeshProximity, TriangleProximity):
        got = search(verts, faces).query(point)
        assert np.allclose(got.distance, 0.6) and np.allclose(got.point, [[0.2, 0.2, 0]])


def test_no_faces_is_an_input_error():
    for search in (MeshProximity, TriangleProximity):
        with pytest.raises(InputError, match="F >= 1"):
            search(np.zeros((3, 3)), np.zeros((0, 3), int))


def test_signed_distance_sign_on_a_sphere():
    mesh = trimesh.creation.icosphere(4, 0.5)
    rng = np.random.default_rng(2)
    directions = rng.normal(size=(300, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = rng.uniform(0.3, 0.7, size=300)
    prox = MeshProximity(mesh.vertices, mesh.faces)
    signed, _, _ = prox.signed_distance(directions * radii[:, None])
    assert np.all(np.sign(signed) == np.sign(radii - 0.5))
    assert np.abs(signed - (radii - 0.5)).max() < 2e-3  # the icosphere's facets


def test_samples_are_uniform_over_area():
    # A 1 x 1 square and a 1 x 3 rectangle, far apart: samples split 1:3 by area.
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                      [5, 0, 0], [6, 0, 0], [6, 3, 0], [5, 3, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    points, normals = sample_surface(verts, faces, 40000, np.random.default_rng(3))
    share = np.mean(points[:, 0] > 3)
    assert abs(share - 0.75) < 0.01
    # Within the square the density is flat: each quadrant gets a quarter.
    square = points[points[:, 0] < 3]
    quadrant = np.mean((square[:, 0] < 0.5) & (square[:, 1] < 0.5))
    assert abs(quadrant - 0.25) < 0.015
    assert np.allclose(np.abs(normals[:, 2]), 1.0)
    with pytest.raises(InputError, match="zero surface area"):
        sample_surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), 10, np.random.default_rng(0))
