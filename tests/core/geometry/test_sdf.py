"""Mesh SDF: analytic box and sphere, anny's skin against brute-force references."""

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.body import load_body_model
from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.sdf import MeshSDF
from tests.core.geometry.proximity_reference import closest_distance_bruteforce, winding_number


def box_sdf(p, half):
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def test_box_is_exact():
    half = np.array([0.3, 0.2, 0.5])
    mesh = trimesh.creation.box(extents=2 * half)
    p = np.random.default_rng(0).uniform(-1, 1, (20000, 3))
    assert np.abs(MeshSDF(mesh.vertices, mesh.faces)(p) - box_sdf(p, half)).max() < 1e-9


def test_sphere_within_faceting():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    p = np.random.default_rng(1).uniform(-1, 1, (20000, 3))
    ref = np.linalg.norm(p, axis=1) - 0.5
    got = MeshSDF(mesh.vertices, mesh.faces)(p)
    assert np.abs(got - ref).max() < 2e-4  # the icosphere's faceting
    assert np.all(((got < 0) == (ref < 0))[np.abs(ref) > 2e-4])


@pytest.fixture(scope="module")
def anny_sdf():
    anny = load_body_model("anny")
    verts, _ = anny.canonical(anny.default_shape())
    faces = anny.shell_faces()
    return verts.numpy().astype(np.float64), faces.numpy(), MeshSDF(verts, faces)


def test_anny_sign_matches_winding_number(anny_sdf):
    verts, faces, sdf = anny_sdf
    rng = np.random.default_rng(2)
    p = verts[rng.integers(0, len(verts), 400)] + rng.normal(size=(400, 3)) * 0.02
    inside = winding_number(verts, faces, p) > 0.5
    got = sdf(p)
    assert np.array_equal(got < 0, inside)


def test_anny_distance_matches_bruteforce(anny_sdf):
    verts, faces, sdf = anny_sdf
    rng = np.random.default_rng(3)
    p = verts[rng.integers(0, len(verts), 150)] + rng.normal(size=(150, 3)) * 0.03
    p[:20] = rng.uniform(-1, 1, (20, 3))
    assert np.abs(np.abs(sdf(p)) - closest_distance_bruteforce(verts, faces, p)).max() < 1e-5


def test_band_and_tensor_io(anny_sdf):
    verts, _, sdf = anny_sdf
    lo, hi = verts.min(0) - 0.1, verts.max(0) + 0.1
    grid = np.stack(np.meshgrid(*[np.linspace(lo[i], hi[i], 24) for i in range(3)],
                                indexing="ij"), -1).reshape(-1, 3)
    banded = sdf(torch.tensor(grid, dtype=torch.float32), band=0.05)
    assert banded.dtype == torch.float32 and banded.shape == (len(grid),)
    exact = np.clip(sdf(grid.astype(np.float32).astype(np.float64)), -0.05, 0.05)
    assert np.abs(banded.numpy() - exact).max() < 1e-6


def test_open_mesh_refused():
    mesh = trimesh.creation.box()
    with pytest.raises(InputError, match="not closed"):
        MeshSDF(mesh.vertices, mesh.faces[:-1])
