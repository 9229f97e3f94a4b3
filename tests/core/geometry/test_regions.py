"""Connected components, boundary loops and region aggregation (Algorithm 1)."""

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.hmsdf import BODY, CLOTH, split_by_hmsdf
from d3human_addon.core.geometry.regions import (
    aggregate_regions, boundary_loops, connected_components)


def icosphere(subdivisions=4):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return m.vertices, m.faces.astype(np.int64)


def near(verts, faces, point, radius):
    return np.linalg.norm(verts[faces].mean(1) - np.asarray(point), axis=1) < radius


def test_components_of_disjoint_pieces():
    v, f = icosphere(2)
    faces = np.concatenate([f, f + len(v), f + 2 * len(v)])
    count, comp = connected_components(faces)
    assert count == 3 and (comp == np.repeat([0, 1, 2], len(f))).all()
    mask = np.zeros(len(faces), bool)
    mask[: len(f)] = True
    count, comp = connected_components(torch.tensor(faces), torch.tensor(mask))
    assert count == 1 and (comp[mask] == 0).all() and (comp[~mask] == -1).all()
    # Faces touching at a vertex only are not connected (edge adjacency).
    count, _ = connected_components(np.array([[0, 1, 2], [0, 3, 4]]))
    assert count == 2


def test_boundary_loops_of_a_capped_off_sphere():
    v, f = icosphere(3)
    assert boundary_loops(f) == []
    keep = ~near(v, f, [0, 0, 1], 0.3) & ~near(v, f, [0, 0, -1], 0.3)
    loops = boundary_loops(f[keep])
    assert len(loops) == 2
    for loop in loops:
        # Consecutive loop vertices are joined by a boundary edge of the open mesh.
        edges = {tuple(e) for e in np.stack([f[keep], np.roll(f[keep], -1, 1)], 2).reshape(-1, 2)}
        assert all((a, b) in edges for a, b in zip(loop, np.roll(loop, -1)))
        assert len(set(loop.tolist())) == len(loop)


def labelled_sphere():
    """Body caps |z| > 0.5 (2 parts), clothing band between (1 part)."""
    v, f = icosphere(4)
    z = v[f].mean(1)[:, 2]
    return v, f, np.where(np.abs(z) > 0.5, BODY, CLOTH)


def count_parts(faces, labels, label):
    return connected_components(faces, labels == label)[0]


@pytest.mark.parametrize("size", ["vertices", "faces", "area"])
def test_islands_of_both_labels_are_merged_back(size):
    v, f, clean = labelled_sphere()
    noisy = clean.copy()
    noisy[near(v, f, [0, 0, 1], 0.2)] = CLOTH                    # clothing speck on the head
    noisy[near(v, f, [0, 0.6, -0.8], 0.15)] = CLOTH             # and on a foot
    ring = near(v, f, [1, 0, 0], 0.3) & ~near(v, f, [1, 0, 0], 0.12)
    noisy[ring] = BODY                                           # body ring in the garment ...
    inner = near(v, f, [0, -1, 0], 0.2)
    noisy[inner] = BODY                                          # ... and a plain body speck
    assert count_parts(f, noisy, CLOTH) == 4 and count_parts(f, noisy, BODY) == 4
    fixed = aggregate_regions(v, f, noisy, {BODY: 2, CLOTH: 1}, size=size)
    assert count_parts(f, fixed, BODY) == 2 and count_parts(f, fixed, CLOTH) == 1
    np.testing.assert_array_equal(fixed, clean)


def test_torch_labels_come_back_as_torch():
    v, f, clean = labelled_sphere()
    noisy = clean.copy()
    noisy[near(v, f, [1, 0, 0], 0.1)] = BODY
    labels = torch.tensor(noisy, dtype=torch.int32)
    out = aggregate_regions(torch.tensor(v), torch.tensor(f), labels, {BODY: 2, CLOTH: 1})
    assert isinstance(out, torch.Tensor) and out.dtype == torch.int32
    np.testing.assert_array_equal(out.numpy(), clean)


def test_separate_pieces_keep_their_label_and_counts_above_expected_are_fine():
    v, f, labels = labelled_sphere()
    _, small = icosphere(1)
    faces = np.concatenate([f, small + len(v)])
    both = np.concatenate([labels, np.full(len(small), BODY)])  # a small, separate body piece
    out = aggregate_regions(None, faces, both, {BODY: 2, CLOTH: 1})
    np.testing.assert_array_equal(out, both)
    np.testing.assert_array_equal(aggregate_regions(None, f, labels, {BODY: 5, CLOTH: 3}), labels)


def test_split_then_aggregate():
    v, f = icosphere(4)
    rng = np.random.default_rng(0)
    hm = v[:, 2] - 0.2
    far = np.abs(hm) > 0.25                                    # islands away from the cut
    hm = np.where(far & (rng.random(len(v)) < 0.02), -hm, hm)
    split = split_by_hmsdf(torch.tensor(v), torch.tensor(f), torch.tensor(hm))
    labels = split.face_labels
    assert count_parts(split.faces, labels, BODY) > 1 or count_parts(split.faces, labels, CLOTH) > 1
    fixed = aggregate_regions(split.verts, split.faces, labels, {BODY: 1, CLOTH: 1})
    assert count_parts(split.faces, fixed, BODY) == 1 == count_parts(split.faces, fixed, CLOTH)
    centroid_z = split.verts[split.faces].mean(1)[:, 2]
    assert (centroid_z[fixed == CLOTH] > 0.1).all() and (centroid_z[fixed == BODY] < 0.3).all()


def test_bad_inputs():
    v, f, labels = labelled_sphere()
    with pytest.raises(InputError, match="face_labels"):
        aggregate_regions(v, f, labels[:-1], {BODY: 2, CLOTH: 1})
    with pytest.raises(InputError, match="size"):
        aggregate_regions(v, f, labels, {BODY: 2, CLOTH: 1}, size="volume")
    with pytest.raises(InputError, match="faces"):
        connected_components(np.zeros((3, 4), np.int64))
