"""Retargeting math: rest alignment, parents carried along, root displacement."""

import numpy as np

from d3human_addon.core.body.retarget import frame_from, retarget, rotation_between


def rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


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


def test_a_posed_target_follows_a_t_posed_source():
    world, rest = chain_source([np.eye(3), rot_z(90)])
    # Target: root + an arm hanging 45 degrees down (A-pose) + a hand following it.
    heads = np.array([[0, 0, 0.0], [0.2, 0, 1.0], [0.5, 0, 0.7]])
    dirs = np.array([[0, 0, 1.0], [1, 0, -1.0], [1, 0, -1.0]]) / [[1], [2 ** 0.5], [2 ** 0.5]]
    parents = np.array([-1, 0, 1])
    frames = (frame_from(np.array([0, 0, 1.0]), np.array([1.0, 0, 0])),) * 2
    T = retarget(world, rest, 0, heads, dirs, parents, {0: 0, 1: 1}, frames, 1.0)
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
