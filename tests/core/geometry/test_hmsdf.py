"""The hmSDF split: interpolation onto the surface, the cut, the two parts."""

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry import mesh
from d3human_addon.core.geometry.hmsdf import (
    BODY, CLOTH, SPLIT_COUNT, interpolate_on_surface, split_by_hmsdf)
from d3human_addon.core.geometry.marching_tets import marching_tets
from d3human_addon.core.geometry.regions import boundary_loops
from d3human_addon.core.geometry.tetgrid import build_band_grid
from tests.core.geometry.marching_tets_reference import split_areas_reference

R, CENTER = 0.5, np.array([0.011, -0.007, 0.013])


def sphere_surface(cell=0.04):
    sdf_fn = lambda p: np.linalg.norm(p - CENTER, axis=-1) - R
    grid = build_band_grid(sdf_fn, [-0.7] * 3, [0.7] * 3, cell, 2 * cell, use_cache=False)
    verts = grid.verts.to(torch.float64)
    surf, faces, info = marching_tets(verts, torch.tensor(sdf_fn(verts.numpy())), grid)
    return grid, verts, surf, faces, info


def icosphere(subdivisions=3):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    return torch.tensor(m.vertices), torch.tensor(m.faces, dtype=torch.int64)


def test_interpolation_is_exact_for_linear_fields():
    grid, verts, surf, _, info = sphere_surface()
    field = verts @ torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64) + 0.7
    torch.testing.assert_close(interpolate_on_surface(field, info),
                               surf @ torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64) + 0.7)
    both = interpolate_on_surface(torch.stack([field, 2 * field], 1), info)
    assert both.shape == (surf.shape[0], 2)


def test_sphere_cut_by_a_plane():
    grid, verts, surf, faces, info = sphere_surface()
    plane = CENTER[2] + 0.3 * R
    hm = interpolate_on_surface(verts[:, 2] - plane, info)      # hmSDF on the tet grid
    split = split_by_hmsdf(surf, faces, hm)
    v = split.verts.detach().numpy()
    f, labels = split.faces.numpy(), split.face_labels.numpy()
    cloth, body = f[labels == CLOTH], f[labels == BODY]
    # The union is the whole watertight surface again; each part is an open manifold.
    assert mesh.is_watertight(f) and mesh.is_manifold(f) and mesh.is_consistently_oriented(f)
    assert mesh.is_manifold(cloth, allow_boundary=True)
    assert mesh.is_manifold(body, allow_boundary=True)
    assert not mesh.is_watertight(cloth) and not mesh.is_watertight(body)
    # Caps of heights 0.7 R (clothing, above) and 1.3 R (body), with the marching area error.
    scale = mesh.face_areas(surf.numpy(), faces.numpy()).sum() / (4 * np.pi * R ** 2)
    np.testing.assert_allclose(mesh.face_areas(v, cloth).sum(), 2 * np.pi * R * 0.7 * R, rtol=0.02)
    np.testing.assert_allclose(mesh.face_areas(v, body).sum(), 2 * np.pi * R * 1.3 * R, rtol=0.02)
    assert abs(scale - 1) < 0.01
    # One boundary loop, on the plane, shared by both parts (opposite directions).
    cloth_loops, body_loops = boundary_loops(cloth), boundary_loops(body)
    assert len(cloth_loops) == len(body_loops) == 1
    assert set(cloth_loops[0]) == set(body_loops[0])
    assert np.abs(v[cloth_loops[0], 2] - plane).max() < 1e-5
    assert mesh.face_areas(v, f).min() > 1e-12
    assert (v[cloth.reshape(-1), 2] >= plane - 1e-9).all()
    assert (v[body.reshape(-1), 2] <= plane + 1e-9).all()


def test_parts_are_compact_meshes_sharing_the_cut():
    _, verts, surf, faces, info = sphere_surface(cell=0.08)
    split = split_by_hmsdf(surf, faces, surf[:, 0] - CENTER[0])
    cv, cf, cidx = split.cloth()
    bv, bf, bidx = split.body()
    assert cf.max() < cv.shape[0] and bf.max() < bv.shape[0]
    assert len(np.unique(cf.numpy())) == cv.shape[0]
    shared = set(cidx.tolist()) & set(bidx.tolist())
    n_surf = surf.shape[0]
    assert {i for i in shared if i >= n_surf} == set(range(n_surf, split.verts.shape[0]))
    torch.testing.assert_close(cv, split.verts[cidx])
    flipped = torch.where(split.face_labels == CLOTH, BODY, CLOTH)
    assert split.cloth(flipped)[1].shape == bf.shape
    assert split.cloth(flipped.numpy())[1].shape == bf.shape
    with pytest.raises(InputError):
        split.part(CLOTH, flipped[:-1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_the_clipping_reference(seed):
    verts, faces = icosphere(2)
    rng = np.random.default_rng(seed)
    hm = torch.tensor(rng.normal(size=verts.shape[0]))
    split = split_by_hmsdf(verts, faces, hm, snap=0.0)
    ref = split_areas_reference(verts.numpy(), faces.numpy(), hm.numpy())
    areas = mesh.face_areas(split.verts.numpy(), split.faces.numpy())
    for col, label in ((0, BODY), (1, CLOTH)):
        mine = np.bincount(split.face_parent.numpy()[split.face_labels.numpy() == label],
                           weights=areas[split.face_labels.numpy() == label],
                           minlength=faces.shape[0])
        np.testing.assert_allclose(mine, ref[:, col], atol=1e-12)
    assert mesh.is_watertight(split.faces) and mesh.is_consistently_oriented(split.faces)


def test_exact_zeros_and_near_zeros_make_no_degenerate_faces():
    verts, faces = icosphere(3)
    hm = verts[:, 2].clone()
    hm[hm.abs() < 0.05] = 0.0                  # a band of exact zeros
    hm[::7] *= 1e-9                            # and cuts that would hug a vertex
    split = split_by_hmsdf(verts, faces, hm)
    f = split.faces.numpy()
    assert (f[:, 0] != f[:, 1]).all() and (f[:, 1] != f[:, 2]).all() and (f[:, 2] != f[:, 0]).all()
    assert mesh.face_areas(split.verts.numpy(), f).min() > 1e-8
    assert mesh.is_watertight(f) and mesh.is_consistently_oriented(f)
    assert ((split.cut_weight >= 1e-4) & (split.cut_weight <= 1 - 1e-4)).all()
    # A vertex with hm (nearly) 0 is on the cut: it may be used by both parts, never cut.
    hm_face = split.vert_hm[split.faces]
    assert (hm_face[split.face_labels == CLOTH] >= -1e-9).all()
    assert (hm_face[split.face_labels == BODY] <= 1e-9).all()
    zero = (hm == 0).nonzero().squeeze(1)
    used_by = [set(split.face_labels[(split.faces == i).any(1)].tolist()) for i in zero[:50]]
    assert any(u == {BODY, CLOTH} for u in used_by)


def test_one_sided_and_all_zero_fields():
    verts, faces = icosphere(1)
    for hm, label in ((torch.ones(verts.shape[0]), CLOTH), (-torch.ones(verts.shape[0]), BODY),
                      (torch.zeros(verts.shape[0]), CLOTH)):
        split = split_by_hmsdf(verts, faces, hm.double())
        assert torch.equal(split.faces, faces) and (split.face_labels == label).all()
        assert split.verts.shape == verts.shape


def test_split_table_sizes():
    # Per sign pattern: mixed without zero -> 3, mixed through a corner -> 2, else 1.
    for code in range(27):
        signs = [code // 3 ** i % 3 - 1 for i in range(3)]
        expected = 3 if (1 in signs and -1 in signs and 0 not in signs) else \
            2 if (1 in signs and -1 in signs) else 1
        assert SPLIT_COUNT[code] == expected


def test_gradients_match_finite_differences():
    rng = np.random.default_rng(0)
    verts, faces = icosphere(0)
    verts = (verts + 0.1 * torch.tensor(rng.normal(size=verts.shape))).requires_grad_(True)
    hm = torch.tensor(rng.choice([-1, 1], verts.shape[0]) * rng.uniform(0.2, 1, verts.shape[0]),
                      requires_grad=True)
    assert split_by_hmsdf(verts, faces, hm).cut_edges.shape[0] > 0
    torch.autograd.gradcheck(lambda v, h: split_by_hmsdf(v, faces, h).verts, (verts, hm),
                             eps=1e-6, atol=1e-6)


def test_end_to_end_gradients_reach_sdf_offsets_and_hm():
    grid, verts, surf, faces, info = sphere_surface(cell=0.1)
    offsets = torch.zeros_like(verts, requires_grad=True)
    sdf = torch.tensor(np.linalg.norm(verts.numpy() - CENTER, axis=1) - R, requires_grad=True)
    hm_grid = (verts[:, 2] - 0.137).clone().requires_grad_(True)
    surf, faces, info = marching_tets(verts + offsets, sdf, grid)
    split = split_by_hmsdf(surf, faces, interpolate_on_surface(hm_grid, info))
    split.verts.square().sum().backward()
    for t in (offsets, sdf, hm_grid):
        assert t.grad is not None and t.grad.abs().sum() > 0


def test_bad_inputs():
    verts, faces = icosphere(0)
    hm = torch.ones(verts.shape[0], dtype=torch.float64)
    with pytest.raises(InputError, match="hm"):
        split_by_hmsdf(verts, faces, hm[:-1])
    with pytest.raises(InputError, match="int64"):
        split_by_hmsdf(verts, faces.int(), hm)
    with pytest.raises(InputError, match="snap"):
        split_by_hmsdf(verts, faces, hm, snap=0.5)
    with pytest.raises(InputError, match="index"):
        split_by_hmsdf(verts, faces + 100, hm)
