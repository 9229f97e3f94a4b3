"""Chamfer metrics and alignment on analytic cases."""

import numpy as np
import pytest
import trimesh

from d3human_addon.core.eval.align import Similarity, icp_similarity, umeyama
from d3human_addon.core.eval.chamfer import Surface, chamfer
from d3human_addon.core.geometry.proximity import MeshProximity


def plane(size=1.0, n=20, z=0.0):
    g = np.linspace(0, size, n + 1)
    x, y = np.meshgrid(g, g)
    verts = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, faces


def test_identical_surfaces_score_zero_whatever_the_triangulation():
    sphere = trimesh.creation.icosphere(3, 0.4)
    finer = sphere.subdivide()  # same surface (midpoints lie on the flat facets), 4x the faces
    result = chamfer(Surface.of(finer.vertices, finer.faces), Surface.of(sphere.vertices, sphere.faces),
                     samples=20000)
    assert result.cd_mm < 1e-6
    assert result.p90_mm < 1e-6
    assert result.normal_consistency > 0.999999


def test_parallel_planes_one_centimetre_apart():
    a = Surface.of(*plane(z=0.0))
    b = Surface.of(*plane(z=0.01))
    result = chamfer(b, a, samples=20000)
    assert abs(result.cd_mm - 10.0) < 1e-6
    assert abs(result.p90_mm - 10.0) < 1e-6
    assert result.normal_consistency > 0.999999


def test_sphere_offset_by_radius_change():
    inner = trimesh.creation.icosphere(5, 0.30)
    outer = trimesh.creation.icosphere(5, 0.31)
    result = chamfer(Surface.of(outer.vertices, outer.faces), Surface.of(inner.vertices, inner.faces),
                     samples=20000)
    assert abs(result.cd_mm - 10.0) < 0.2
    assert abs(result.accuracy_mm - result.completeness_mm) < 0.2


def test_same_seed_same_numbers_and_seed_matters():
    sphere = trimesh.creation.icosphere(3, 0.4)
    moved = Surface.of(sphere.vertices + [0.01, 0, 0], sphere.faces)
    base = Surface.of(sphere.vertices, sphere.faces)
    assert chamfer(moved, base, 5000, seed=3) == chamfer(moved, base, 5000, seed=3)
    assert chamfer(moved, base, 5000, seed=3) != chamfer(moved, base, 5000, seed=4)


def random_similarity(rng, angle_deg, scale, shift):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(angle_deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rotation = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    return Similarity(scale, rotation, np.asarray(shift, float))


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    truth = random_similarity(rng, 30, 1.3, [0.1, -0.2, 0.3])
    source = rng.normal(size=(100, 3))
    fit = umeyama(source, truth.apply(source))
    assert abs(fit.scale - 1.3) < 1e-9
    assert np.allclose(fit.rotation, truth.rotation, atol=1e-9)
    assert np.allclose(fit.translation, truth.translation, atol=1e-9)


def _box_with_bump():
    """An asymmetric shape (a box with a bump) so the alignment is unique."""
    box = trimesh.creation.box([0.4, 0.2, 0.8])
    bump = trimesh.creation.icosphere(2, 0.08)
    bump.apply_translation([0.2, 0.0, 0.3])
    return trimesh.util.concatenate([box.subdivide().subdivide(), bump])


@pytest.mark.parametrize("angle, scale, shift", [
    (4, 1.03, [0.01, -0.008, 0.012]),
    # A result in its own world: metres away and a third smaller (prepare's camera-centred
    # world against the synthetic one); ICP from the identity collapses here.
    (8, 0.6, [0.4, -0.3, 3.0])])
def test_icp_undoes_a_misalignment(angle, scale, shift):
    mesh = _box_with_bump()
    rng = np.random.default_rng(1)
    wrong = random_similarity(rng, angle, scale, shift)
    moved = wrong.apply(mesh.vertices)
    fit = icp_similarity(moved, mesh.faces, MeshProximity(mesh.vertices, mesh.faces), samples=5000)
    back = fit.apply(moved)
    assert np.abs(back - mesh.vertices).max() < 1e-3
