"""Connected components, boundary loops and region aggregation (Algorithm 1)."""

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.hmsdf import BODY, CLOTH, split_by_hmsdf
from d3human_addon.core.geometry.mesh import (
    is_consistently_oriented, is_manifold, is_watertight, signed_volume)
from d3human_addon.core.geometry.regions import (
    aggregate_regions, boundary_loops, connected_components, fill_loops, stray_openings)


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


def latitude_labels(verts, faces, body_bands):
    """CLOTH everywhere but where a face's centre lies in one of `body_bands` ((lo, hi)
    degrees from the +Z pole): BODY."""
    centres = verts[faces].mean(1)
    polar = np.degrees(np.arccos(centres[:, 2] / np.linalg.norm(centres, axis=1)))
    labels = np.full(len(faces), CLOTH)
    for lo, hi in body_bands:
        labels[(polar >= lo) & (polar < hi)] = BODY
    return labels


def loop_polar(verts, loop):
    p = verts[loop]
    return float(np.degrees(np.arccos(p[:, 2] / np.linalg.norm(p, axis=1))).mean())


def test_a_body_part_met_twice_makes_its_shorter_loop_stray():
    """A 0.1 m sphere: a body band between 10 and 50 degrees from the pole (a part the
    garment meets at two loops, about 11 and 48 cm round: the longer is where the garment
    ends, the shorter a tunnel's mouth) and a body cap below 150 degrees (a part met once,
    31 cm round: a hand in its sleeve, never stray however short)."""
    verts, faces = icosphere(5)
    verts = verts * 0.1
    labels = latitude_labels(verts, faces, [(10, 50), (150, 181)])
    stray = stray_openings(verts, faces, labels, CLOTH, BODY, max_perimeter=0.2)
    assert len(stray) == 1 and abs(loop_polar(verts, stray[0]) - 10) < 3
    assert stray_openings(verts, faces, labels, CLOTH, BODY, max_perimeter=0.05) == []
    # The cap alone is met once: nothing is stray, even with a generous bound.
    alone = latitude_labels(verts, faces, [(150, 181)])
    assert stray_openings(verts, faces, alone, CLOTH, BODY, max_perimeter=1.0) == []


def test_filled_loops_close_the_surface_wound_like_it():
    verts, faces = icosphere(4)
    labels = latitude_labels(verts, faces, [(0, 20), (160, 181)])
    cloth = faces[labels == CLOTH]
    loops = boundary_loops(cloth)
    assert len(loops) == 2
    filled_v, filled_f = fill_loops(verts, cloth, loops)
    assert len(filled_v) == len(verts) + 2
    assert is_watertight(filled_f) and is_consistently_oriented(filled_f)
    assert is_manifold(filled_f)
    # Two flat caps cut off a unit sphere: the volume lost is that of the two segments.
    height = 1 - np.cos(np.radians(20))
    segment = np.pi * height ** 2 * (3 - height) / 3
    assert signed_volume(filled_v, filled_f) == pytest.approx(4 / 3 * np.pi - 2 * segment,
                                                              rel=0.02)
    # One loop filled, one left open.
    one_v, one_f = fill_loops(verts, cloth, loops[:1])
    assert len(boundary_loops(one_f)) == 1 and is_manifold(one_f, allow_boundary=True)
