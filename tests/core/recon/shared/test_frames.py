"""Frame choice: balanced schedules and diverse subsets against hand-made poses."""

import numpy as np
import torch

from d3human_addon.core.body.rotations import axis_angle_to_matrix
from d3human_addon.core.recon.shared.frames import (diverse_frames, frame_schedule,
                                                    pose_view_features)


def test_schedule_uses_every_frame_equally_often():
    schedule = frame_schedule(7, steps=14, per_step=3, seed=2)
    assert schedule.shape == (14, 3)
    assert np.bincount(schedule.reshape(-1).numpy(), minlength=7).tolist() == [6] * 7
    torch.testing.assert_close(schedule, frame_schedule(7, 14, 3, 2))
    assert frame_schedule(7, 0, 3, 2).shape == (0, 3)       # no steps: an empty schedule


def test_diverse_frames_keep_the_pose_that_occurs_once():
    # 20 frames of one pose, one frame of another, 10 of a third (slightly jittered).
    rng = np.random.default_rng(0)
    features = np.concatenate([np.zeros((20, 4)), [[3.0, 0, 0, 0]],
                               np.tile([[0, 2.0, 0, 0]], (10, 1))])
    features += rng.normal(0, 0.01, features.shape)
    chosen = diverse_frames(features, 3)
    assert chosen.tolist() == sorted(chosen.tolist()) and len(set(chosen.tolist())) == 3
    assert 20 in chosen and (chosen < 20).sum() == 1 and (chosen > 20).sum() == 1
    # Evenly spaced frames would miss it.
    assert 20 not in np.linspace(0, 30, 3).round().astype(int)
    assert diverse_frames(features, 40).tolist() == list(range(31))


def _two_bone_frames(turns, arm_angles):
    """Root turning about the vertical by `turns`, a child bone 0.5 m along the root's x
    then swung by `arm_angles` about the root's y; root placed 3 m in front of the camera."""
    n = len(turns)
    transforms = torch.eye(4).repeat(n, 2, 1, 1)
    root = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, t] for t in turns]))
    swing = axis_angle_to_matrix(torch.tensor([[0.0, a, 0.0] for a in arm_angles]))
    transforms[:, 0, :3, :3] = root
    transforms[:, 0, :3, 3] = torch.tensor([0.0, 3.0, 0.0])
    transforms[:, 1, :3, :3] = root @ swing
    transforms[:, 1, :3, 3] = transforms[:, 0, :3, 3] + (root @ swing @ torch.tensor(
        [0.5, 0.0, 0.0]))
    return transforms, torch.eye(4).repeat(n, 1, 1)


def test_pose_view_features_see_the_view_and_the_pose_not_the_place():
    transforms, cameras = _two_bone_frames([0.0, np.pi, 0.0, 0.0], [0.0, 0.0, 1.2, 0.0])
    moved = transforms.clone()
    moved[3, :, :3, 3] += torch.tensor([1.0, 0.5, 0.0])     # the same pose elsewhere
    features = pose_view_features(moved, cameras, torch.tensor([1]))
    assert features.shape == (4, 12)
    np.testing.assert_allclose(features[3], features[0], atol=1e-5)
    turned = np.linalg.norm(features[1] - features[0])
    raised = np.linalg.norm(features[2] - features[0])
    assert turned > 2.0 and raised > 0.3
