"""An outfit reconstructed as one surface is cut into its garments where its colours
change, and each piece is named by what it covers."""

import cv2
import numpy as np
import pytest

from d3human_addon.core.body.skeleton_layout import skeleton_layout
from d3human_addon.core.body import garment_pieces as pieces
from d3human_addon.core.geometry.regions import connected_components

# A small skeleton, z up: root, spine, chest, head; two arms off the chest; two legs off
# the root. Heights: feet -0.8, hips 0, shoulders 0.45, head 0.65.
NAMES = ["root", "spine", "chest", "head", "shoulder_l", "elbow_l", "hand_l",
         "shoulder_r", "elbow_r", "hand_r", "hip_l", "knee_l", "foot_l",
         "hip_r", "knee_r", "foot_r"]
PARENTS = np.array([-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 0, 13, 14])
JOINTS = np.array([[0, 0, 0], [0, 0, 0.25], [0, 0, 0.45], [0, 0, 0.65],
                   [0.18, 0, 0.45], [0.35, 0, 0.3], [0.45, 0, 0.15],
                   [-0.18, 0, 0.45], [-0.35, 0, 0.3], [-0.45, 0, 0.15],
                   [0.1, 0, 0], [0.1, 0, -0.4], [0.1, 0, -0.8],
                   [-0.1, 0, 0], [-0.1, 0, -0.4], [-0.1, 0, -0.8]], np.float64)


def tube(radius, bottom, top, centre=(0.0, 0.0), segments=48, rings=70):
    """An open cylinder along z: (V, 3) vertices, (F, 3) triangles."""
    angle = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    z = np.linspace(bottom, top, rings)
    verts = np.stack([centre[0] + radius * np.cos(angle)[None].repeat(rings, 0),
                      centre[1] + radius * np.sin(angle)[None].repeat(rings, 0),
                      z[:, None].repeat(segments, 1)], axis=-1).reshape(-1, 3)
    ring, seg = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    a = ring * segments + seg
    b = ring * segments + (seg + 1) % segments
    c, d = a + segments, b + segments
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                            np.stack([a, d, c], -1).reshape(-1, 3)])
    return verts, faces


def trunk_weights(verts):
    """Below the hips (z < -0.05) skinned to the hip bones, above to the spine."""
    weights = np.zeros((len(verts), len(NAMES)))
    legs = verts[:, 2] < -0.05
    weights[legs & (verts[:, 0] >= 0), NAMES.index("hip_l")] = 1
    weights[legs & (verts[:, 0] < 0), NAMES.index("hip_r")] = 1
    weights[~legs, NAMES.index("spine")] = 1
    return weights


def lab_samples(rgb_per_face):
    """`face_colours` of a texture holding one pixel per face."""
    count = len(rgb_per_face)
    image = np.asarray(rgb_per_face, np.uint8)[None]
    u = (np.arange(count) + 0.5) / count
    uvs = np.stack([np.repeat(u, 3), np.full(3 * count, 0.5)], axis=1)
    return pieces.face_colours(uvs, image)


def two_piece_colours(verts, faces, seam):
    """Red/white stripes above `seam`, blue/yellow checks below (2 cm cells)."""
    centre = verts[faces].mean(axis=1)
    stripe = (np.floor(centre[:, 2] / 0.02) % 2).astype(bool)
    angle = np.arctan2(centre[:, 1], centre[:, 0])
    check = ((np.floor(centre[:, 2] / 0.02) + np.floor(angle / 0.15)) % 2).astype(bool)
    top = np.where(stripe[:, None], [200, 30, 30], [235, 235, 235])
    bottom = np.where(check[:, None], [30, 50, 190], [220, 200, 40])
    return np.where((centre[:, 2] >= seam)[:, None], top, bottom)


LAYOUT = skeleton_layout(NAMES, PARENTS, JOINTS)


def split(verts, faces, colours=None):
    return pieces.split_outfit(verts, faces, trunk_weights(verts), NAMES, PARENTS, JOINTS,
                               colours)


def kind_of(verts, faces):
    sides = pieces.limb_sides(LAYOUT)
    limb = pieces._vertex_limbs(trunk_weights(verts), sides)
    return pieces.guess_kind(verts, faces, limb, pieces._figure(LAYOUT, JOINTS), JOINTS)


def test_limb_sides_follow_the_hierarchy():
    sides = pieces.limb_sides(LAYOUT)
    expect = {n: pieces.TRUNK for n in ("root", "spine", "chest", "head")}
    expect.update({n: pieces.UPPER for n in NAMES if n[:-2] in ("shoulder", "elbow", "hand")})
    expect.update({n: pieces.LOWER for n in NAMES if n[:-2] in ("hip", "knee", "foot")})
    assert [sides[NAMES.index(n)] for n in NAMES] == [expect[n] for n in NAMES]


def test_face_colours_read_the_texture_in_lab():
    rgb = np.array([[255, 0, 0], [0, 0, 255]])
    samples = lab_samples(rgb)
    expected = cv2.cvtColor(rgb.astype(np.uint8)[None], cv2.COLOR_RGB2LAB)[0]
    assert samples.shape == (2, 4, 3)
    assert np.array_equal(samples, np.repeat(expected[:, None], 4, axis=1))


def test_a_connected_two_piece_outfit_is_cut_at_its_seam():
    verts, faces = tube(0.15, -0.25, 0.45)
    assert connected_components(faces)[0] == 1
    seam = 0.1
    colours = lab_samples(two_piece_colours(verts, faces, seam))
    out = split(verts, faces, colours)
    assert out.count == 2 and out.seam_distance > pieces.SEAM_DISTANCE
    centre = verts[faces].mean(axis=1)[:, 2]
    top = out.labels[np.argmax(centre)]
    # Every face more than one cut step (1 cm) from the seam is on its own side.
    far = np.abs(centre - seam) > 0.011
    assert np.array_equal((out.labels == top)[far], (centre >= seam)[far])
    assert out.kinds[top] == "shirt" and out.kinds[1 - top] == "skirt"


def test_a_one_colour_garment_stays_whole():
    verts, faces = tube(0.15, -0.25, 0.45)
    colours = lab_samples(two_piece_colours(verts, faces, seam=1.0))  # stripes all over
    out = split(verts, faces, colours)
    assert out.count == 1 and out.seam_distance < pieces.SEAM_DISTANCE
    assert out.kinds == ["dress"]


def test_without_colours_pieces_are_the_connected_parts():
    a, fa = tube(0.15, 0.05, 0.45)
    b, fb = tube(0.16, -0.25, 0.0)
    verts, faces = np.concatenate([a, b]), np.concatenate([fa, fb + len(a)])
    out = split(verts, faces)
    assert out.count == 2
    assert set(out.labels[:len(fa)]) == {0} and set(out.labels[len(fa):]) == {1}


@pytest.mark.parametrize("bottom, kind", [(-0.3, "shorts"), (-0.75, "trousers")])
def test_legs_in_tubes_are_shorts_or_trousers_by_length(bottom, kind):
    left, fl = tube(0.07, bottom, -0.02, centre=(0.1, 0.0))
    right, fr = tube(0.07, bottom, -0.02, centre=(-0.1, 0.0))
    verts, faces = np.concatenate([left, right]), np.concatenate([fl, fr + len(left)])
    assert kind_of(verts, faces) == kind


def test_a_loose_hem_is_a_skirt_even_when_split_between_the_legs():
    """Two openings, each 13 cm from the leg bones: a skirt closed between the legs (how
    a reconstruction can come out), not shorts."""
    left, fl = tube(0.13, -0.3, -0.02, centre=(0.1, 0.0))
    right, fr = tube(0.13, -0.3, -0.02, centre=(-0.1, 0.0))
    verts, faces = np.concatenate([left, right]), np.concatenate([fl, fr + len(left)])
    assert kind_of(verts, faces) == "skirt"


def test_a_skirt_with_tunnels_round_the_legs_is_still_a_skirt():
    """A loose hem 25 cm from the middle plus the tunnels' openings hugging each leg (how
    a reconstruction under a skirt can come out): the longest opening is the hem."""
    parts = [tube(0.25, -0.45, -0.02), tube(0.075, -0.35, -0.2, centre=(0.1, 0.0)),
             tube(0.075, -0.35, -0.2, centre=(-0.1, 0.0))]
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    verts = np.concatenate([v for v, _ in parts])
    faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets)])
    assert kind_of(verts, faces) == "skirt"
    # The same tunnels without the skirt are two trouser legs' worth of tight openings.
    legs = np.concatenate([v for v, _ in parts[1:]])
    leg_faces = np.concatenate([parts[1][1], parts[2][1] + len(parts[1][0])])
    assert kind_of(legs, leg_faces) != "skirt"


def test_a_skeleton_without_limbs_gives_the_connected_parts_unnamed():
    verts, faces = tube(0.15, -0.25, 0.45)
    colours = lab_samples(two_piece_colours(verts, faces, 0.1))
    names, parents = ["root", "spine"], np.array([-1, 0])
    joints = np.array([[0, 0, 0], [0, 0, 0.5]])
    out = pieces.split_outfit(verts, faces, np.ones((len(verts), 2)) / 2, names, parents,
                              joints, colours)
    assert out.count == 1 and out.kinds == [None]
