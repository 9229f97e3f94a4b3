"""Closest points and surface samples against independent references (trimesh, brute force)."""

import numpy as np
import trimesh
from trimesh.triangles import closest_point as trimesh_closest_point

from d3human_addon.core.eval.proximity import MeshProximity, sample_surface


def brute_force_distance(verts, faces, points):
    """Distance to the nearest triangle by trimesh's per-triangle routine, every triangle."""
    tri = np.asarray(verts)[np.asarray(faces)]
    return np.array([np.linalg.norm(trimesh_closest_point(tri, np.repeat(p[None], len(tri), 0)) - p,
                                    axis=1).min() for p in points])


def bumpy_mesh():
    """A sphere with bumps and irregular triangles: concave and convex regions."""
    mesh = trimesh.creation.icosphere(3, 0.3)
    v = mesh.vertices * (1.0 + 0.15 * np.sin(7 * mesh.vertices[:, :1]) * np.cos(5 * mesh.vertices[:, 1:2]))
    return v, mesh.faces


def test_distances_match_brute_force_near_and_far():
    verts, faces = bumpy_mesh()
    rng = np.random.default_rng(0)
    near, _ = sample_surface(verts, faces, 150, rng)
    near = near + rng.normal(size=near.shape) * 0.01
    far = rng.normal(size=(50, 3)) * 0.8
    points = np.concatenate([near, far])
    _, dist, _, _ = MeshProximity(verts, faces).query(points)
    reference = brute_force_distance(verts, faces, points)
    assert np.abs(dist - reference).max() < 1e-9


def test_closest_point_lies_on_reported_face():
    verts, faces = bumpy_mesh()
    points = np.random.default_rng(1).normal(size=(200, 3)) * 0.4
    closest, dist, face, bary = MeshProximity(verts, faces).query(points)
    rebuilt = np.einsum("pc,pcj->pj", bary, verts[faces[face]])
    assert np.allclose(rebuilt, closest, atol=1e-12)
    assert np.allclose(np.linalg.norm(points - closest, axis=1), dist)
    assert bary.min() >= -1e-12 and np.allclose(bary.sum(1), 1.0)


def test_signed_distance_sign_on_a_sphere():
    mesh = trimesh.creation.icosphere(4, 0.5)
    rng = np.random.default_rng(2)
    directions = rng.normal(size=(300, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = rng.uniform(0.3, 0.7, size=300)
    signed, _, _ = MeshProximity(mesh.vertices, mesh.faces).signed_distance(directions * radii[:, None])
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
