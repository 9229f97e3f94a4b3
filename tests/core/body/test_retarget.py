"""Retargeting math: rest to rest (and matched rests), parents carried along, root
displacement since the first frame, standing on the reference's floor."""

import numpy as np

from d3human_addon.core.body.retarget import (frame_from, retarget, rotation_between,
                                              skinned, stand_like)


def rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def rot_x(deg):
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def angle(a, b):
    cos = np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


UPRIGHT = (frame_from(np.array([0, 0, 1.0]), np.array([1.0, 0, 0])),) * 2


def test_rotation_between_maps_directions_including_opposite():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        R = rotation_between(a, b)
        assert np.allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-9)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    R = rotation_between(np.array([1.0, 0, 0]), np.array([-1.0, 0, 0]))
    assert np.allclose(R @ [1, 0, 0], [-1, 0, 0]) and np.isclose(np.linalg.det(R), 1)


def chain_source(frames_rot):
    """Source: root at the origin, one 'arm' bone at (0.2, 0, 1) pointing +X (Y axis of its
    matrix), rotated per frame by frames_rot about its head."""
    rest = np.tile(np.eye(4), (2, 1, 1))
    rest[1, :3, :3] = rot_z(-90)  # bone Y axis -> +X
    rest[1, :3, 3] = [0.2, 0, 1.0]
    world = np.tile(rest, (len(frames_rot), 1, 1, 1))
    for n, R in enumerate(frames_rot):
        world[n, 1, :3, :3] = R @ rest[1, :3, :3]
    return world, rest


def test_with_matched_rests_an_a_posed_target_follows_a_t_posed_source():
    world, rest = chain_source([np.eye(3), rot_z(90)])
    # Target: root + an arm hanging 45 degrees down (A-pose) + a hand following it.
    heads = np.array([[0, 0, 0.0], [0.2, 0, 1.0], [0.5, 0, 0.7]])
    dirs = np.array([[0, 0, 1.0], [1, 0, -1.0], [1, 0, -1.0]]) / [[1], [2 ** 0.5], [2 ** 0.5]]
    parents = np.array([-1, 0, 1])
    frames = (frame_from(np.array([0, 0, 1.0]), np.array([1.0, 0, 0])),) * 2
    T = retarget(world, rest, 0, heads, dirs, parents, {0: 0, 1: 1}, frames, 1.0,
                 match_rest=True)
    arm_dir = lambda n: T[n, 1, :3, :3] @ dirs[1]  # noqa: E731
    assert np.allclose(arm_dir(0), [1, 0, 0], atol=1e-9)  # lifted into the T-pose
    assert np.allclose(arm_dir(1), [0, 1, 0], atol=1e-9)  # then swung forward with it
    # The unmapped hand turns with its parent and stays attached to it.
    assert np.allclose(T[:, 2, :3, :3], T[:, 1, :3, :3])
    hand_head = np.einsum("nrc,c->nr", T[:, 1, :3, :3], heads[2]) + T[:, 1, :3, 3]
    assert np.allclose(np.einsum("nrc,c->nr", T[:, 2, :3, :3], heads[2]) + T[:, 2, :3, 3],
                       hand_head)
    # Heads of mapped bones stay where the parent carries them (root did not move).
    assert np.allclose(np.einsum("nrc,c->nr", T[:, 1, :3, :3], heads[1]) + T[:, 1, :3, 3],
                       heads[1])


def test_root_displacement_is_scaled_and_facing_aligned():
    world, rest = chain_source([np.eye(3), np.eye(3)])
    world[1, 0, :3, 3] = [0.0, 1.0, 0.0]  # the source walks 1 m along +Y
    heads = np.array([[0, 0, 0.0], [0.2, 0, 1.0]])
    dirs = np.array([[0, 0, 1.0], [1, 0, 0.0]])
    # The source faces the opposite way: our rest must turn 180 degrees to match it.
    frames = (frame_from(np.array([0, 0, 1.0]), np.array([-1.0, 0, 0])),
              frame_from(np.array([0, 0, 1.0]), np.array([1.0, 0, 0])))
    T = retarget(world, rest, 0, heads, dirs, np.array([-1, 0]), {0: 0, 1: 1}, frames, 0.5)
    assert np.allclose(T[0, 0, :3, :3], rot_z(180), atol=1e-9)
    assert np.allclose(T[1, 0, :3, 3] - T[0, 0, :3, 3], [0, 0.5, 0], atol=1e-9)


def leg_source(thigh_tilt, swing):
    """Source: hips at 1 m, a left thigh whose rest points down, tilted `thigh_tilt`
    degrees outwards (about Y); frame 0 is the rest pose, frame 1 swings the thigh forward
    by `swing` degrees about X. Bone direction = Y axis of each matrix."""
    rest = np.tile(np.eye(4), (2, 1, 1))
    rest[0, :3, 3] = [0, 0, 1.0]
    down = rot_y(thigh_tilt) @ np.array([0, 0, -1.0])
    rest[1, :3, :3] = rotation_between(np.array([0, 1.0, 0]), down)
    rest[1, :3, 3] = [0.1, 0, 1.0]
    world = np.stack([rest, rest])
    world[1, 1, :3, :3] = rot_x(swing) @ rest[1, :3, :3]
    return world, rest


def test_a_rest_frame_gives_the_targets_rest_pose_whatever_the_source_rest():
    world, rest = leg_source(thigh_tilt=9.0, swing=30.0)
    heads = np.array([[0, 0, 0.9], [0.1, 0, 0.9]])
    thigh = np.array([0, 0, -1.0])  # ours hangs straight down
    dirs = np.array([[0, 0, 1.0], thigh])
    T = retarget(world, rest, 0, heads, dirs, np.array([-1, 0]), {0: 0, 1: 1}, UPRIGHT, 1.0)
    assert angle(T[0, 1, :3, :3] @ thigh, thigh) < 1.0
    assert np.allclose(T[0, :, :3, :3], np.eye(3), atol=1e-9)
    # The swing is made from our own rest: 30 degrees from straight down, forwards.
    swung = T[1, 1, :3, :3] @ thigh
    assert abs(angle(swung, thigh) - 30.0) < 1e-6 and swung[1] > 0
    # Matching the rests instead keeps the source's 9 degrees at its rest frame.
    matched = retarget(world, rest, 0, heads, dirs, np.array([-1, 0]), {0: 0, 1: 1},
                       UPRIGHT, 1.0, match_rest=True)
    assert abs(angle(matched[0, 1, :3, :3] @ thigh, thigh) - 9.0) < 1e-6


def test_the_root_moves_by_its_displacement_since_the_first_frame():
    """CMU-style: rest root at the origin, the hip height in the position channels."""
    world, rest = chain_source([np.eye(3)] * 3)
    rest[0, :3, 3] = 0.0
    world[:, 0, :3, 3] = [[0, 0, 0.95], [0.2, 0, 0.95], [0.2, 0, 1.05]]
    heads = np.array([[0, 0, 0.2], [0.2, 0, 1.0]])
    dirs = np.array([[0, 0, 1.0], [1, 0, 0.0]])
    T = retarget(world, rest, 0, heads, dirs, np.array([-1, 0]), {0: 0, 1: 1}, UPRIGHT, 0.5)
    root = np.einsum("nrc,c->nr", T[:, 0, :3, :3], heads[0]) + T[:, 0, :3, 3]
    assert np.allclose(root, [[0, 0, 0.2], [0.1, 0, 0.2], [0.1, 0, 0.25]], atol=1e-9)


def two_bone_body():
    """A body of 4 vertices: two on the root bone (the hips), two on the leg bone."""
    verts = np.array([[0.1, 0, 1.0], [-0.1, 0, 1.0], [0.1, 0, 0.0], [0.1, 0.05, 0.02]])
    weights = np.array([[1.0, 0], [1, 0], [0, 1], [0.2, 0.8]])
    return verts, weights


def translated(offset, turn=np.eye(3)):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = turn, offset
    return T


def test_stand_like_puts_the_first_frame_on_the_references_floor():
    verts, weights = two_bone_body()
    root_head = np.array([0, 0, 1.0])
    # The reconstruction stood 3 m along x, its feet at z = 0.8 (e.g. a raised floor).
    reference = np.stack([translated([3, 1, 0.8]), translated([3, 1, 0.8])])
    # The new motion: its first frame 0.8 m too low and elsewhere, the leg swung; then
    # 0.5 m further along y and 0.1 m up.
    first = np.stack([translated([0, 0, 0.0]), translated([0.1, 0, 0.4], rot_x(40))])
    later = first.copy()
    later[:, :3, 3] += [0, 0.5, 0.1]
    out = stand_like(np.stack([first, later]), reference, verts, weights, root_head)
    floor = skinned(reference, verts, weights)[:, 2].min()
    assert np.isclose(skinned(out[0], verts, weights)[:, 2].min(), floor, atol=1e-12)
    assert np.allclose(out[0, 0, :2, 3], [3, 1])
    assert np.allclose(out[1, :, :3, 3] - out[0, :, :3, 3], [0, 0.5, 0.1])
    assert np.allclose(out[..., :3, :3], np.stack([first, later])[..., :3, :3])


def test_stand_like_measures_the_floor_on_the_reference_verts():
    verts, weights = two_bone_body()
    reference = np.stack([np.eye(4)] * 2)
    lowered = verts - [0, 0, 0.03]  # e.g. frame 0's detail
    out = stand_like(reference[None], reference, verts, weights, np.zeros(3), lowered)
    assert np.isclose(skinned(out[0], verts, weights)[:, 2].min(), -0.03)


def test_skinned_matches_a_per_vertex_blend():
    rng = np.random.default_rng(1)
    verts, weights = rng.normal(size=(5, 3)), rng.dirichlet(np.ones(3), size=5)
    T = np.stack([translated(rng.normal(size=3), rot_x(a)) for a in (10, 50, -30)])
    expected = [sum(w[j] * (T[j] @ np.append(v, 1))[:3] for j in range(3))
                for v, w in zip(verts, weights)]
    assert np.allclose(skinned(T, verts, weights), expected)
