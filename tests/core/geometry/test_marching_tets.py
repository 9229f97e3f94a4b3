"""Marching tetrahedra: the 16 cases, analytic surfaces, the slow twin, gradients."""

import numpy as np
import pytest
import torch

from d3human_addon.core.errors import InputError, OptimizationError
from d3human_addon.core.geometry import mesh
from d3human_addon.core.geometry.marching_tets import marching_tets
from d3human_addon.core.geometry.tetgrid import TET_EDGE_PAIRS, TetGrid, build_band_grid
from tests.core.geometry.marching_tets_reference import area_vector, marching_tets_reference

UNIT_TET = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)


@pytest.mark.parametrize("code", range(16))
def test_single_tet_all_sign_configurations(code):
    rng = np.random.default_rng(code)
    grid = TetGrid.from_tets(UNIT_TET, [[0, 1, 2, 3]], 1.0)
    inside = np.array([code >> c & 1 for c in range(4)], dtype=bool)
    sdf = np.where(inside, -1, 1) * rng.uniform(0.2, 1.0, 4)
    verts = torch.tensor(UNIT_TET)
    surf, faces, info = marching_tets(verts, torch.tensor(sdf), grid)
    n_in = int(inside.sum())
    assert faces.shape[0] == {0: 0, 1: 1, 2: 2, 3: 1, 4: 0}[n_in]
    assert surf.shape[0] == n_in * (4 - n_in)            # one vertex per crossing edge
    # Each vertex sits on its edge where the linear sdf is zero.
    for v, (a, b) in zip(surf.numpy(), info.edge_verts.numpy()):
        assert inside[a] != inside[b]
        t = sdf[a] / (sdf[a] - sdf[b])
        np.testing.assert_allclose(v, UNIT_TET[a] + t * (UNIT_TET[b] - UNIT_TET[a]), atol=1e-12)
    # Outward: normals point from the inside corners' centroid to the outside ones'.
    if faces.shape[0]:
        out_dir = UNIT_TET[~inside].mean(0) - UNIT_TET[inside].mean(0)
        p = surf.numpy()[faces.numpy()]
        normals = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        assert (normals @ out_dir > 0).all()
        assert mesh.is_consistently_oriented(faces)  # the quad's halves agree
        assert (info.face_tet == 0).all()


def random_grid(n=3, seed=0, jitter=0.3, dtype=torch.float64):
    """A small full Kuhn grid with jittered vertices and a random sdf away from zero."""
    rng = np.random.default_rng(seed)
    grid = build_band_grid(lambda p: np.full(len(p), 0.5, np.float32), [0, 0, 0], [n] * 3,
                           1.0, margin=1.0, use_cache=False)
    verts = grid.verts.to(dtype) + torch.tensor(rng.uniform(-jitter, jitter, (grid.num_verts, 3)),
                                                dtype=dtype)
    sdf = torch.tensor(rng.choice([-1, 1], grid.num_verts) * rng.uniform(0.1, 1, grid.num_verts),
                       dtype=dtype)
    return grid, verts, sdf


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_the_per_tet_reference(seed):
    grid, verts, sdf = random_grid(seed=seed)
    surf, faces, info = marching_tets(verts, sdf, grid)
    ref = marching_tets_reference(verts.numpy(), sdf.numpy(), grid.tets.numpy())
    p = surf.numpy()[faces.numpy()]
    face_tet = info.face_tet.numpy()
    assert set(face_tet.tolist()) == set(ref)
    for t, tris in ref.items():
        mine = p[face_tet == t]
        assert len(mine) == len(tris)
        np.testing.assert_allclose(area_vector(mine), area_vector(tris), atol=1e-12)
        np.testing.assert_allclose(np.sort(mine.reshape(-1, 3), axis=0),
                                   np.sort(np.concatenate(tris), axis=0), atol=1e-12)
    # No duplicate vertices: every crossing edge appears once.
    assert len(np.unique(info.edge_idx.numpy())) == surf.shape[0]
    assert mesh.is_consistently_oriented(faces)


def sphere(p, c=np.array([0.011, -0.007, 0.013]), r=0.5):
    return np.linalg.norm(p - c, axis=-1) - r


def torus(p, c=np.array([0.009, 0.004, -0.012]), big=0.5, small=0.2):
    q = p - c
    return np.hypot(np.hypot(q[:, 0], q[:, 1]) - big, q[:, 2]) - small


SHAPES = {
    "sphere": (sphere, lambda: 4 / 3 * np.pi * 0.5 ** 3, lambda: 4 * np.pi * 0.5 ** 2, 0.04),
    "torus": (torus, lambda: 2 * np.pi ** 2 * 0.5 * 0.2 ** 2,
              lambda: 4 * np.pi ** 2 * 0.5 * 0.2, 0.03),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_analytic_surfaces(name):
    sdf_fn, volume, area, cell = SHAPES[name]
    grid = build_band_grid(sdf_fn, [-0.8] * 3, [0.8] * 3, cell, 2 * cell, use_cache=False)
    verts = grid.verts.to(torch.float64)
    sdf = torch.tensor(sdf_fn(verts.numpy()))
    surf, faces, _ = marching_tets(verts, sdf, grid)
    v, f = surf.numpy(), faces.numpy()
    assert np.abs(sdf_fn(v)).max() < cell / 4
    assert mesh.is_watertight(f) and mesh.is_manifold(f) and mesh.is_consistently_oriented(f)
    assert mesh.signed_volume(v, f) > 0
    np.testing.assert_allclose(mesh.signed_volume(v, f), volume(), rtol=0.01)
    np.testing.assert_allclose(mesh.face_areas(v, f).sum(), area(), rtol=0.01)
    assert len(np.unique(np.round(v, 9), axis=0)) == len(v)
    assert mesh.face_areas(v, f).min() > 0


def test_gradients_match_finite_differences():
    grid, verts, sdf = random_grid(n=2, seed=3)
    verts.requires_grad_(True)
    sdf.requires_grad_(True)
    # The topology depends only on the signs, which tiny perturbations keep.
    torch.autograd.gradcheck(lambda v, s: marching_tets(v, s, grid)[0], (verts, sdf),
                             eps=1e-6, atol=1e-6)


def test_weights_reproduce_the_vertices():
    grid, verts, sdf = random_grid(seed=5)
    surf, _, info = marching_tets(verts, sdf, grid)
    a, b = info.edge_verts[:, 0], info.edge_verts[:, 1]
    w = info.weight.unsqueeze(1)
    torch.testing.assert_close(surf, (1 - w) * verts[a] + w * verts[b])
    assert ((info.weight >= 0) & (info.weight <= 1)).all()
    torch.testing.assert_close(grid.edges[info.edge_idx], info.edge_verts)


def test_no_sign_change_gives_an_empty_surface():
    grid, verts, sdf = random_grid()
    surf, faces, info = marching_tets(verts, sdf.abs(), grid)
    assert surf.shape == (0, 3) and faces.shape == (0, 3) and info.face_tet.numel() == 0


def test_wrong_shapes_raise_input_error():
    grid, verts, sdf = random_grid()
    with pytest.raises(InputError, match="verts"):
        marching_tets(verts[:-1], sdf, grid)
    with pytest.raises(InputError, match="sdf"):
        marching_tets(verts, sdf[:, None], grid)
    with pytest.raises(InputError, match="torch"):
        marching_tets(verts.numpy(), sdf, grid)
    with pytest.raises(OptimizationError, match="NaN"):
        marching_tets(verts, torch.where(sdf > 0.5, torch.nan, sdf), grid)


def test_table_edge_order_is_the_documented_one():
    assert TET_EDGE_PAIRS.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
