"""TetGrid and the narrow-band Kuhn grid builder."""


import numpy as np
import pytest
import torch

from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.tetgrid import (
    KUHN_CUBE_TETS, TET_EDGE_PAIRS, TetGrid, build_band_grid)


def sphere_sdf(center=(0.01, -0.02, 0.015), radius=0.3):
    center = np.asarray(center)
    return lambda p: np.linalg.norm(p - center, axis=1) - radius


def tet_volumes(verts, tets):
    x = verts[tets]
    return np.einsum("ij,ij->i", x[:, 1] - x[:, 0],
                     np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 0])) / 6


def test_kuhn_cube_split_fills_the_cube_with_positive_tets():
    corners = np.array([[b & 1, b >> 1 & 1, b >> 2 & 1] for b in range(8)], dtype=float)
    vols = tet_volumes(corners, KUHN_CUBE_TETS)
    np.testing.assert_allclose(vols, 1 / 6)
    # Each tet joins corner 000 to corner 111: the shared main diagonal of the split.
    assert all({0, 7} <= set(t) for t in KUHN_CUBE_TETS.tolist())


def full_grid(n=3, cell=0.1):
    """All tets of an n^3-cube box (the margin covers every lattice point)."""
    return build_band_grid(lambda p: np.full(len(p), 0.01, np.float32) - 1e-9 * p[:, 0],
                           [0, 0, 0], [n * cell] * 3, cell, margin=1.0, use_cache=False)


def test_full_grid_is_conforming_and_fills_the_box():
    n, cell = 3, 0.1
    grid = full_grid(n, cell)
    verts, tets = grid.verts.numpy().astype(np.float64), grid.tets.numpy()
    assert grid.num_verts == (n + 1) ** 3 and grid.num_tets == 6 * n ** 3
    vols = tet_volumes(verts, tets)
    assert (vols > 0).all()
    np.testing.assert_allclose(vols.sum(), (n * cell) ** 3, rtol=1e-5)
    faces = np.sort(tets[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() == 2                       # every interior face shared by exactly 2
    assert (counts == 1).sum() == 6 * n * n * 2    # the box surface, 2 triangles per square


def test_edges_are_unique_and_tet_edges_index_them():
    grid = full_grid(2)
    edges, tets, tet_edges = grid.edges.numpy(), grid.tets.numpy(), grid.tet_edges.numpy()
    assert (edges[:, 0] < edges[:, 1]).all()
    assert len(np.unique(edges, axis=0)) == len(edges)
    for k, (a, b) in enumerate(TET_EDGE_PAIRS):
        expect = np.sort(tets[:, [a, b]], axis=1)
        np.testing.assert_array_equal(edges[tet_edges[:, k]], expect)
    assert len(np.unique(tet_edges)) == len(edges)
    # Kuhn lattice: 7 edge directions per vertex (3 axes, 3 face and 1 cube diagonal).
    n = 2
    assert len(edges) == 3 * n * (n + 1) ** 2 + 3 * n * n * (n + 1) + n ** 3


def test_band_keeps_exactly_the_tets_near_or_across_the_surface():
    sdf, cell, margin = sphere_sdf(), 0.05, 0.06
    lo, hi = np.array([-0.4] * 3), np.array([0.4] * 3)
    band = build_band_grid(sdf, lo, hi, cell, margin, use_cache=False)
    everything = build_band_grid(sdf, lo, hi, cell, margin=10.0, use_cache=False)
    # Brute force over every lattice tet, with our own evaluation of the sdf.
    verts = everything.verts.numpy()
    s = sdf(verts.astype(np.float64))[everything.tets.numpy()]
    keep = (np.abs(s) <= margin).any(1) | ((s < 0).any(1) & (s >= 0).any(1))

    def as_set(grid_verts, tets):
        return {tuple(sorted(map(tuple, np.round(grid_verts[t] / cell).astype(int))))
                for t in tets}

    expected = as_set(verts, everything.tets.numpy()[keep])
    assert as_set(band.verts.numpy(), band.tets.numpy()) == expected
    assert len(np.unique(band.tets.numpy())) == band.num_verts          # no unused verts
    np.testing.assert_allclose(band.sdf.numpy(), sdf(band.verts.numpy()), atol=1e-6)


def test_cache_round_trip(tmp_path):
    sdf, args = sphere_sdf(), ([-0.4] * 3, [0.4] * 3, 0.05, 0.06)
    first = build_band_grid(sdf, *args, cache_dir=tmp_path, cache_key="sphere-a")
    assert len(list(tmp_path.glob("*.npz"))) == 1

    def must_not_run(points):
        raise AssertionError("a cached grid with a cache_key must not evaluate the sdf")

    again = build_band_grid(must_not_run, *args, cache_dir=tmp_path, cache_key="sphere-a")
    for name in ("verts", "tets", "edges", "tet_edges", "sdf"):
        assert torch.equal(getattr(first, name), getattr(again, name))
    assert again.cell == first.cell
    # Without a key, the sdf samples name the grid: same sdf -> same file, new margin -> new.
    build_band_grid(sdf, *args, cache_dir=tmp_path)
    build_band_grid(sdf, *args, cache_dir=tmp_path)
    build_band_grid(sdf, *args[:3], 0.08, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 3
    assert not list(tmp_path.glob(".*"))                                  # no temp leftovers


def test_corrupt_cache_file_is_rebuilt(tmp_path):
    sdf, args = sphere_sdf(), ([-0.4] * 3, [0.4] * 3, 0.05, 0.06)
    grid = build_band_grid(sdf, *args, cache_dir=tmp_path, cache_key="k")
    path, = tmp_path.glob("*.npz")
    path.write_bytes(b"not an npz")
    again = build_band_grid(sdf, *args, cache_dir=tmp_path, cache_key="k")
    assert torch.equal(grid.tets, again.tets)


def test_torch_points_and_torch_results():
    seen = []

    def sdf(points):
        seen.append(type(points))
        return points.norm(dim=1) - 0.3

    grid = build_band_grid(sdf, [-0.4] * 3, [0.4] * 3, 0.1, 0.1, use_cache=False,
                           torch_points=True)
    assert grid.num_tets > 0 and seen and all(t is torch.Tensor for t in seen)


@pytest.mark.parametrize("kwargs, message", [
    (dict(bbox_min=[0, 0, 0], bbox_max=[0, 1, 1]), "bbox"),
    (dict(cell=0.0), "positive"),
    (dict(margin=-1.0), "positive"),
    (dict(sdf_fn=lambda p: np.zeros(3)), "returned 3 values"),
    (dict(sdf_fn=lambda p: np.full(len(p), np.nan)), "NaN"),
    (dict(sdf_fn=lambda p: np.full(len(p), 5.0)), "no tetrahedra"),
])
def test_bad_inputs_raise_input_error(kwargs, message):
    args = dict(sdf_fn=sphere_sdf(), bbox_min=[-0.4] * 3, bbox_max=[0.4] * 3, cell=0.1,
                margin=0.1, use_cache=False)
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        build_band_grid(**args)


def test_from_tets_validates_and_moves():
    with pytest.raises(InputError):
        TetGrid.from_tets(np.zeros((3, 3)), [[0, 1, 2, 3]], 1.0)
    with pytest.raises(InputError):
        TetGrid.from_tets(np.zeros((4, 2)), [[0, 1, 2, 3]], 1.0)
    grid = TetGrid.from_tets(np.eye(4, 3), [[0, 1, 2, 3]], 1.0)
    assert grid.num_edges == 6 and grid.to("cpu").tet_edges.tolist() == [[0, 1, 2, 3, 4, 5]]


def test_grow_adds_the_lattice_points_it_keeps_and_has_its_own_cache_entry(tmp_path):
    sdf, args = sphere_sdf(), ([-0.5] * 3, [0.5] * 3, 0.05, 0.06)
    plain = build_band_grid(sdf, *args, cache_dir=tmp_path, cache_key="sphere")
    seen = []

    def grow(points, values):  # beyond the band on the +x side only, up to 10 cm further
        seen.append(values)
        return (points[:, 0] > 0.1) & (values <= 0.16)

    grown = build_band_grid(sdf, *args, cache_dir=tmp_path, cache_key="sphere", grow=grow)
    assert (seen[0] > 0.06).all()                       # called on points beyond the band only
    distance = sdf(grown.verts.numpy().astype(np.float64))
    extra = grown.verts.numpy()[distance > 0.06 + 0.05 * 3 ** 0.5]   # not a band tet's corner
    assert len(extra) > 0 and (extra[:, 0] > 0.1 - 0.05).all()
    assert grown.num_verts > plain.num_verts
    # The plain grid's cache entry is not the grown one's, in either order.
    again = build_band_grid(sdf, *args, cache_dir=tmp_path, cache_key="sphere")
    assert torch.equal(again.tets, plain.tets)
    grown_again = build_band_grid(sdf, *args, cache_dir=tmp_path, cache_key="sphere", grow=grow)
    assert torch.equal(grown_again.tets, grown.tets)
    assert len(list(tmp_path.glob("*.npz"))) == 2
