"""Rotation conversions against scipy, and smooth gradients at zero."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from d3human_addon.core.body.rotations import (axis_angle_to_matrix, euler_to_matrix,
                                               invert_rigid, matrix_to_axis_angle, rigid)


def test_axis_angle_both_ways():
    rng = np.random.default_rng(0)
    aa = rng.normal(size=(500, 3))
    aa[:5] *= 1e-5
    aa[5:10] *= (np.pi - 1e-4) / np.linalg.norm(aa[5:10], axis=1, keepdims=True)
    mats = axis_angle_to_matrix(torch.tensor(aa))
    assert np.abs(mats.numpy() - Rotation.from_rotvec(aa).as_matrix()).max() < 1e-12
    back = matrix_to_axis_angle(mats)
    assert (axis_angle_to_matrix(back) - mats).abs().max() < 1e-9


def test_euler_is_blender_extrinsic():
    ang = np.random.default_rng(1).uniform(-3, 3, (50, 3))
    for order in ("XYZ", "ZYX", "YXZ"):
        ref = Rotation.from_euler(order.lower(), ang[:, ["XYZ".index(a) for a in order]])
        got = euler_to_matrix(torch.tensor(ang), order)
        assert np.abs(got.numpy() - ref.as_matrix()).max() < 1e-12


def test_gradcheck_at_zero_and_rigid_inverse():
    x = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (x,))
    x = torch.randn(2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (x,))
    t = rigid(axis_angle_to_matrix(torch.randn(4, 3)), torch.randn(4, 3))
    assert (invert_rigid(t) @ t - torch.eye(4)).abs().max() < 1e-5
