"""Procedural garments: open surfaces with hems, looser than the body, not self-intersecting,
and still outside the body once posed."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from d3human_addon.core.geometry.normals import vertex_normals
from d3human_addon.core.geometry.proximity import MeshProximity
from d3human_addon.core.synth import meshops
from d3human_addon.core.synth.garments import GARMENTS, BodyRig, build_garment, chain_coordinate
from d3human_addon.core.synth.motion import NoiseSpec
from d3human_addon.core.synth.sequence import SynthConfig, prepare

LOOPS = {"tshirt-shorts": 7, "longsleeve-pants": 7, "dress": 2, "tank-skirt": 6}


@pytest.fixture(scope="module")
def rig():
    from d3human_addon.core.body import load_body_model

    body = load_body_model("anny")
    verts, joints = body.canonical(body.default_shape())
    return BodyRig(verts.double().numpy(), body.faces.numpy().astype(np.int64),
                   body.skinning_weights().double().numpy(), list(body.bone_names),
                   joints.double().numpy())


@pytest.fixture(scope="module")
def garments(rig):
    return {name: build_garment(rig, name, seed=0) for name in GARMENTS}


def self_intersections(verts, faces):
    """Count (edge, triangle) pairs that cross, ignoring pairs that share a vertex."""
    edges = np.unique(np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    tri = verts[faces]
    centroids = tri.mean(1)
    radius = np.linalg.norm(tri - centroids[:, None], axis=2).max()
    mid = verts[edges].mean(1)
    half = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1).max() / 2
    pairs = cKDTree(mid).query_ball_tree(cKDTree(centroids), radius + half)
    e_idx = np.repeat(np.arange(len(edges)), [len(p) for p in pairs])
    f_idx = np.concatenate([np.asarray(p, int) for p in pairs])
    shared = (faces[f_idx] == edges[e_idx, :1]).any(1) | (faces[f_idx] == edges[e_idx, 1:]).any(1)
    e_idx, f_idx = e_idx[~shared], f_idx[~shared]
    # Moller-Trumbore with the segment parameter in (0, 1).
    o = verts[edges[e_idx, 0]]
    d = verts[edges[e_idx, 1]] - o
    a, b, c = tri[f_idx, 0], tri[f_idx, 1], tri[f_idx, 2]
    e1, e2 = b - a, c - a
    pvec = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = o - a
    u = np.einsum("ij,ij->i", tvec, pvec) * inv
    qvec = np.cross(tvec, e1)
    v = np.einsum("ij,ij->i", d, qvec) * inv
    t = np.einsum("ij,ij->i", e2, qvec) * inv
    hit = ok & (u > 0) & (v > 0) & (u + v < 1) & (t > 0) & (t < 1)
    return int(hit.sum())


def test_self_intersection_counter_sees_a_crossing():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -0.5], [0.3, 0.2, 0.5],
                      [0.2, 0.4, 0.5]], float)
    assert self_intersections(verts, np.array([[0, 1, 2], [3, 4, 5]])) > 0
    apart = verts + np.repeat([[0, 0, 0], [0, 0, 2.0]], 3, axis=0)
    assert self_intersections(apart, np.array([[0, 1, 2], [3, 4, 5]])) == 0


@pytest.mark.parametrize("name", GARMENTS)
def test_open_surface_with_hems(garments, name):
    garment = garments[name]
    assert meshops.boundary_loops(garment.faces) == LOOPS[name]
    assert len(garment.verts) > 1500
    # No unused vertices, no degenerate triangles (DESIGN.md section 6).
    assert len(np.unique(garment.faces)) == len(garment.verts)
    tri = garment.verts[garment.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert area.min() > 1e-9


@pytest.mark.parametrize("name", GARMENTS)
def test_pieces_follow_the_registry(garments, name):
    garment = garments[name]
    count = len(GARMENTS[name].pieces)
    # Piece k is the k-th entry of the registry, one run of vertices per piece.
    assert np.array_equal(np.unique(garment.pieces), np.arange(count))
    assert (np.diff(garment.pieces) >= 0).all()


@pytest.mark.parametrize("name", GARMENTS)
def test_looser_than_the_body_and_outward(garments, rig, name):
    garment = garments[name]
    signed, _, _ = MeshProximity(rig.verts, rig.faces).signed_distance(garment.verts)
    assert signed.min() > 0.003                     # clearance everywhere
    assert 0.008 < np.median(signed) < 0.06         # an ease of a centimetre or more
    # Faces wound outwards: normals point away from the body.
    normals = vertex_normals(garment.verts, garment.faces)
    _, closest, _ = MeshProximity(rig.verts, rig.faces).signed_distance(garment.verts)
    assert np.mean(np.einsum("ij,ij->i", normals, garment.verts - closest) > 0) > 0.95


@pytest.mark.parametrize("name", GARMENTS)
def test_not_self_intersecting(garments, name):
    garment = garments[name]
    assert self_intersections(garment.verts, garment.faces) == 0


def test_tank_skirt_is_an_open_tank_top_over_an_open_skirt(garments, rig):
    garment = garments["tank-skirt"]
    tank, skirt = (garment.verts[garment.pieces == k] for k in (0, 1))
    tank_faces, skirt_faces = (garment.faces[garment.pieces[garment.faces[:, 0]] == k]
                               for k in (0, 1))
    # Neck, two armholes and the hem; the skirt's waistband and hem.
    assert meshops.boundary_loops(tank_faces) == 4
    assert meshops.boundary_loops(skirt_faces) == 2
    shoulder, neck = rig.joint("upperarm01.L"), rig.joint("neck01")
    # Sleeveless: it ends at the armpits, where a T-shirt's sleeves go on down the arms.
    assert np.abs(tank[:, 0]).max() < shoulder[0] + 0.03
    assert np.abs(garments["tshirt-shorts"].verts[:, 0]).max() > shoulder[0] + 0.1
    # Over the shoulders only the two straps: nothing near the midline, nothing on the arm.
    over = tank[tank[:, 2] > shoulder[2] + 0.03]
    side = np.abs(over[:, 0])
    assert (over[:, 0] > 0).any() and (over[:, 0] < 0).any()
    assert side.min() > 0.3 * shoulder[0] and side.max() < shoulder[0]
    # A scoop neckline: the front's midline ends 10 cm or more under the neck joint.
    front = tank[(np.abs(tank[:, 0]) < 0.02) & (tank[:, 1] < neck[1])]
    assert front[:, 2].max() < neck[2] - 0.1
    # The skirt hangs from under the tank's hem to below the knees ...
    hem = tank[:, 2].min()
    assert hem + 0.02 < skirt[:, 2].max() < hem + 0.05
    assert skirt[:, 2].min() < rig.joint("lowerleg01.L")[2] - 0.1
    # ... its waistband nearer the body than the tank's hem over it (9 and 22 mm on average,
    # measured) and the two never cross (test_not_self_intersecting): tucked under.
    signed, _, _ = MeshProximity(rig.verts, rig.faces).signed_distance(
        np.concatenate([skirt[skirt[:, 2] > hem], tank[tank[:, 2] < skirt[:, 2].max()]]))
    band = int(np.count_nonzero(skirt[:, 2] > hem))
    assert signed[:band].mean() + 0.005 < signed[band:].mean()


def test_wrinkles_differ_by_seed(rig, garments):
    other = build_garment(rig, "tshirt-shorts", seed=1)
    same = build_garment(rig, "tshirt-shorts", seed=0)
    assert np.array_equal(same.verts, garments["tshirt-shorts"].verts)
    assert not np.allclose(other.verts, same.verts)


def test_chain_coordinate_along_a_bent_limb():
    chain = [np.zeros(3), np.array([0, 0, -1.0]), np.array([1.0, 0, -1.0])]
    points = np.array([[0.1, 0, -0.5], [0.5, 0.1, -1.0], [2.0, 0, -1.0], [0, 0, 1.0]])
    t, metres = chain_coordinate(points, chain)
    assert np.allclose(t, [0.5, 1.5, 2.0, 0.0])
    assert np.allclose(metres, [0.5, 1.5, 2.0, 0.0])


@pytest.mark.parametrize("name,motion", [("dress", "walk"), ("longsleeve-pants", "dance"),
                                         ("tank-skirt", "walk")])
def test_posed_cloth_stays_outside_and_skirt_weights_are_blended(name, motion):
    data = prepare(SynthConfig(garment=name, frames=6, resolution=64, motion=motion,
                               noise=NoiseSpec(), noise_scale=0.0))
    for body_v, cloth_v in zip(data.body_frames, data.cloth_frames):
        signed, _, _ = MeshProximity(body_v, data.body_faces).signed_distance(cloth_v)
        assert signed.min() > 0.002
    # Skinning stretches and squashes like the body's own skin does (most on top of the
    # shoulder of a raised arm, where the offset cloth amplifies it), nothing like a torn
    # or spiked garment.
    edges = np.unique(np.sort(data.cloth_faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), 1), axis=0)
    rest = np.linalg.norm(np.diff(data.canonical_cloth[edges], axis=1)[:, 0], axis=1)
    for cloth_v in data.cloth_frames:
        posed = np.linalg.norm(np.diff(cloth_v[edges], axis=1)[:, 0], axis=1)
        ratio = posed / rest
        assert 0.25 < ratio.min() and ratio.max() < 2.5
        assert 0.6 < np.percentile(ratio, 0.1) and np.percentile(ratio, 99.9) < 1.6
    if name in ("dress", "tank-skirt"):
        labels = data.bone_labels
        legs = [i for i, b in enumerate(labels) if b.startswith(("upperleg", "lowerleg"))]
        hem = data.canonical_cloth[:, 2] < data.canonical_cloth[:, 2].min() + 0.02
        leg_share = data.cloth_weights[hem][:, legs].sum(1)
        # Hips and legs both move the hem: neither all leg nor all root.
        assert 0.1 < leg_share.mean() < 0.9
