"""The UV layout: a sphere, a tube of long thin triangles, a noisy sphere (xatlas alone makes
hundreds of tiny charts there) and a 5 mm sphere (xatlas alone drops faces under FLT_EPSILON
of area) unwrap into few islands, no zero-area UV triangle, no overlap and a bound on the
square used. UVs unwrapped in child processes (Build Scene's worker: xatlas holds the GIL)
are the ones unwrapped here; a cancel kills the children; a child that cannot run falls
back."""

import logging
import sys
import time

import numpy as np
import pytest
import trimesh

from d3human_addon.core.render.texture import unwrap, unwrap_in_subprocesses
from d3human_addon.core.tasks import Cancelled


def islands(loop_uvs: np.ndarray) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    _, vid = np.unique(np.round(loop_uvs.astype(np.float64) * 2 ** 22), axis=0,
                       return_inverse=True)
    vid = vid.ravel()
    rows = np.repeat(np.arange(len(vid) // 3), 3)
    incidence = coo_matrix((np.ones(len(vid)), (rows, vid))).tocsr()
    return connected_components(incidence @ incidence.T, directed=False)[0]


def uv_areas(loop_uvs: np.ndarray) -> np.ndarray:
    t = loop_uvs.astype(np.float64).reshape(-1, 3, 2)
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    return np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / 2


def texels_overlapped(loop_uvs: np.ndarray, size: int = 512) -> int:
    """Texel centres of a size x size grid inside more than one UV triangle."""
    count = np.zeros((size, size), np.int32)
    for tri in loop_uvs.astype(np.float64).reshape(-1, 3, 2) * size - 0.5:
        lo = np.floor(tri.min(0)).astype(int).clip(0, size - 1)
        hi = np.ceil(tri.max(0)).astype(int).clip(0, size - 1)
        x, y = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        p = np.stack([x.ravel(), y.ravel()], 1).astype(np.float64)
        a, b, c = tri
        cross = [(q[1][0] - q[0][0]) * (p[:, 1] - q[0][1]) - (q[1][1] - q[0][1]) *
                 (p[:, 0] - q[0][0]) for q in ((a, b), (b, c), (c, a))]
        inside = np.all(np.stack(cross) > 1e-9, 0) | np.all(np.stack(cross) < -1e-9, 0)
        np.add.at(count, (p[inside, 1].astype(int), p[inside, 0].astype(int)), 1)
    return int((count > 1).sum())


def test_xatlas_alone_makes_tiny_charts_on_a_noisy_sphere():
    """The noisy sphere below is a hard case (so its bound means something)."""
    import xatlas

    verts, faces = noisy_sphere()
    vmapping, indices, uvs = xatlas.parametrize(verts.astype(np.float32),
                                                faces.astype(np.uint32))
    loop_uvs = uvs[indices].reshape(-1, 2)
    assert islands(loop_uvs) > 200
    assert 0 < texels_overlapped(loop_uvs) <= 20   # folded faces: xatlas overlaps a few


def noisy_sphere():
    sphere = trimesh.creation.icosphere(4)
    noise = np.random.default_rng(0).normal(0, 0.002, sphere.vertices.shape)
    return np.asarray(sphere.vertices) * 0.1 + noise, np.asarray(sphere.faces)


def tube():
    mesh = trimesh.creation.cylinder(radius=0.05, height=0.5, sections=64)
    mesh = mesh.subdivide().subdivide()   # 1:100 triangles along the tube
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def sphere(radius):
    mesh = trimesh.creation.icosphere(4)
    return np.asarray(mesh.vertices) * radius, np.asarray(mesh.faces)


@pytest.mark.parametrize("make, most_islands, least_used, overlapped", [
    (lambda: sphere(0.1), 12, 0.55, 0), (tube, 30, 0.6, 0), (noisy_sphere, 100, 0.5, 20),
    (lambda: sphere(0.005), 12, 0.55, 0)], ids=["sphere", "tube", "noisy-sphere", "5mm-sphere"])
def test_a_known_shape_unwraps_into_few_islands_with_no_zero_area_triangle(
        make, most_islands, least_used, overlapped):
    verts, faces = make()
    loop_uvs = unwrap(verts, faces)
    assert loop_uvs.shape == (3 * len(faces), 2) and loop_uvs.dtype == np.float32
    assert loop_uvs.min() >= 0 and loop_uvs.max() <= 1
    assert islands(loop_uvs) <= most_islands
    area = uv_areas(loop_uvs)
    assert area.min() > 1e-9
    assert area.sum() >= least_used
    assert texels_overlapped(loop_uvs) <= overlapped


def test_zero_area_faces_get_a_point_inside_an_island():
    verts, faces = sphere(0.1)
    faces = np.concatenate([faces, [[0, 0, 1], [5, 5, 5]]])
    loop_uvs = unwrap(verts, faces)
    area = uv_areas(loop_uvs)
    assert area[-2:].max() == 0 and area[:-2].min() > 1e-9
    corners = loop_uvs.reshape(-1, 3, 2)
    assert 0 <= corners[-2:].min() and corners[-2:].max() <= 1
    placed = {tuple(uv) for uv in corners[:-2].reshape(-1, 2).tolist()}
    assert all(tuple(uv) in placed for uv in corners[-2:].reshape(-1, 2).tolist())


def meshes():
    return [(np.asarray(m.vertices), np.asarray(m.faces))
            for m in (trimesh.creation.icosphere(2), trimesh.creation.box())]


def test_children_give_the_uvs_unwrapped_here():
    pairs = meshes()
    got = unwrap_in_subprocesses(pairs)
    assert len(got) == len(pairs)
    for uvs, (verts, faces) in zip(got, pairs):
        assert uvs.dtype == np.float32 and np.array_equal(uvs, unwrap(verts, faces))


def test_cancel_kills_the_children_at_once():
    started = time.perf_counter()
    with pytest.raises(Cancelled, match="unwrapping UVs"):
        unwrap_in_subprocesses(meshes(), cancelled=lambda: True)
    assert time.perf_counter() - started < 5  # not waiting for the children to finish


@pytest.mark.parametrize("python", ["/nonexistent/python", sys.executable + "-missing",
                                    "false"], ids=["no-file", "no-such-python", "fails"])
def test_a_child_that_cannot_run_falls_back_to_unwrapping_here(monkeypatch, caplog, python):
    import shutil

    if python == "false":
        python = shutil.which("false") or pytest.skip("no `false` command")
    monkeypatch.setattr(sys, "executable", python)
    pairs = meshes()[:1]
    with caplog.at_level(logging.WARNING, logger="d3human"):
        (uvs,) = unwrap_in_subprocesses(pairs)
    assert np.array_equal(uvs, unwrap(*pairs[0]))
    assert "unwrapping here" in caplog.text
