"""Mesh utilities against trimesh and hand-made cases."""

import numpy as np
import torch
import trimesh

from d3human_addon.core.geometry import mesh


def icosphere():
    m = trimesh.creation.icosphere(subdivisions=2)
    return m, m.vertices, m.faces.astype(np.int64)


def test_closed_sphere():
    m, v, f = icosphere()
    assert mesh.is_watertight(f) and mesh.is_manifold(f) and mesh.is_consistently_oriented(f)
    np.testing.assert_allclose(mesh.signed_volume(v, f), m.volume, rtol=1e-12)
    np.testing.assert_allclose(mesh.face_areas(v, f), m.area_faces, rtol=1e-12)
    assert mesh.signed_volume(v, f[:, ::-1]) < 0
    assert not mesh.is_consistently_oriented(np.concatenate([f[:1, ::-1], f[1:]]))
    tv = torch.tensor(v, requires_grad=True)
    mesh.signed_volume(tv, torch.tensor(f)).backward()
    assert tv.grad.abs().sum() > 0
    torch.testing.assert_close(mesh.face_areas(tv, f), torch.tensor(m.area_faces))


def test_open_and_non_manifold_meshes():
    _, v, f = icosphere()
    assert not mesh.is_watertight(f[1:])
    assert not mesh.is_manifold(f[1:]) and mesh.is_manifold(f[1:], allow_boundary=True)
    # Two closed tetrahedra touching at one vertex: edge-manifold, not vertex-manifold.
    tet = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    bowtie = np.concatenate([tet, np.where(tet == 0, 0, tet + 3)])
    assert mesh.is_watertight(bowtie) and not mesh.is_manifold(bowtie)
    assert mesh.is_manifold(tet)
    fin = np.concatenate([tet, [[1, 2, 7]]])                      # an edge with 3 faces
    assert not mesh.is_manifold(fin, allow_boundary=True) and not mesh.is_watertight(fin)
    assert not mesh.is_watertight(np.zeros((0, 3), np.int64))


def test_remove_unused_vertices_numpy_and_torch():
    v = np.arange(18, dtype=float).reshape(6, 3)
    f = np.array([[5, 1, 3]])
    nv, nf, idx = mesh.remove_unused_vertices(v, f)
    assert nf.tolist() == [[2, 0, 1]] and idx.tolist() == [1, 3, 5]
    np.testing.assert_array_equal(nv, v[[1, 3, 5]])
    tv = torch.tensor(v, requires_grad=True)
    nv, nf, idx = mesh.remove_unused_vertices(tv, torch.tensor(f))
    assert nf.tolist() == [[2, 0, 1]] and nv.requires_grad
