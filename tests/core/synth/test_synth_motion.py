"""Procedural motions and the estimator-like noise of motion.npz."""

import numpy as np
import pytest
import torch

from d3human_addon.core.errors import InputError
from d3human_addon.core.synth.motion import (MAJOR_BONES, MOTIONS, NoiseSpec, add_noise,
                                             axis_angle_matrix, build_rotations, rotation_matrix)


@pytest.fixture(scope="module")
def body():
    from d3human_addon.core.body import load_body_model

    return load_body_model("anny")


def angle_deg(rotations):
    trace = np.trace(rotations, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1)))


def test_rotation_helpers_agree():
    assert np.allclose(rotation_matrix("z", np.pi / 2) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(axis_angle_matrix(np.array([0, 0, np.pi / 2])), rotation_matrix("z", np.pi / 2))
    assert np.allclose(axis_angle_matrix(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("motion", MOTIONS)
def test_every_motion_turns_once_around(body, motion):
    frames = 8
    rotations, offset = build_rotations(body.bone_names, frames, motion)
    assert rotations.shape == (frames, 104, 3, 3) and offset.shape == (frames, 3)
    assert np.allclose(rotations @ np.swapaxes(rotations, -1, -2), np.eye(3), atol=1e-9)
    yaw = np.degrees(np.arctan2(rotations[:, 0, 1, 0], rotations[:, 0, 0, 0])) % 360
    assert np.allclose(yaw, np.arange(frames) * 360 / frames)
    limbs = [body.bone_names.index(b) for b in ("upperarm01.L", "upperleg01.R")]
    assert angle_deg(rotations[:, limbs]).max() > 3.0       # the limbs move
    assert angle_deg(rotations[:, limbs]).max() < 60.0      # but stay moderate


def test_turn_faces_the_camera_then_turns_left(body):
    shape = body.default_shape()
    rotations, offset = build_rotations(body.bone_names, 4, "turn")
    root = body.standing_translation(shape)[None] + torch.as_tensor(offset, dtype=torch.float32)
    pose = body.pose_from_rotations(torch.as_tensor(rotations, dtype=torch.float32), root, shape=shape)
    with torch.no_grad():
        verts = body.forward(shape, pose).verts.numpy()
    head = np.flatnonzero(verts[0, :, 2] > verts[0, :, 2].max() - 0.2)
    nose = head[verts[0, head, 1].argmin()]                 # frontmost head vertex (-Y)
    assert abs(verts[0, :, 2].min()) < 0.02                 # standing on z = 0
    # A quarter turn later the same vertex points along +X (turned to the person's left).
    direction = verts[1, nose, :2] - verts[1, head, :2].mean(0)
    assert direction[0] > 0.05 and abs(direction[1]) < 0.05


def test_unknown_motion_is_a_user_error(body):
    with pytest.raises(InputError, match="unknown motion"):
        build_rotations(body.bone_names, 4, "moonwalk")


def test_noise_is_a_few_degrees_and_a_centimetre(body):
    rotations, offset = build_rotations(body.bone_names, 200, "walk")
    phenotype = np.full(6, 0.5)
    rng = np.random.default_rng(0)
    noisy, noisy_offset, noisy_shape = add_noise(rotations, offset, phenotype, body.bone_names,
                                                 NoiseSpec(), rng)
    error = angle_deg(np.swapaxes(rotations, -1, -2) @ noisy)     # (N, J)
    major = [body.bone_names.index(b) for b in MAJOR_BONES]
    assert 1.5 < error[:, major].mean() < 6.0
    others = sorted(set(range(104)) - set(major) - {0})
    assert np.allclose(error[:, others], 0.0, atol=1e-4)          # fingers, toes stay exact
    translation = np.linalg.norm(noisy_offset - offset, axis=1).mean()
    assert 0.004 < translation < 0.02
    assert 0 < np.abs(noisy_shape - phenotype).max() < 0.15
    same = add_noise(rotations, offset, phenotype, body.bone_names, NoiseSpec().scaled(0.0), rng)
    assert np.allclose(same[0], rotations) and np.allclose(same[1], offset)
