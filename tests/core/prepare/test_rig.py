"""The fit's own kinematics equal anny's (`AnnyBody.pose_from_rotations` + `forward`)."""

import pytest
import torch

from d3human_addon.core.body import load_body_model
from d3human_addon.core.body.rotations import axis_angle_to_matrix
from d3human_addon.core.prepare.fit import ACTIVE_BONES
from d3human_addon.core.prepare.landmarks import DIRECTIONS, NAMES, landmark_regressor, mirror_index
from d3human_addon.core.prepare.rig import FitRig, ShapeBasis


@pytest.fixture(scope="module")
def body():
    return load_body_model("anny")


@pytest.fixture(scope="module")
def rig(body):
    return FitRig(body, ACTIVE_BONES)


def test_kinematics_match_anny(body, rig):
    torch.manual_seed(0)
    shape = torch.tensor([0.3, 0.6, 0.4, 0.55, 0.7, 0.45])
    verts, heads = body.canonical(shape)
    rotations = axis_angle_to_matrix(torch.randn(3, rig.num_active, 3) * 0.4)
    translation = torch.randn(3, 3)
    pose = body.pose_from_rotations(rig.full_rotations(rotations), translation, shape=shape)
    ref = body.forward(shape, pose)
    T = rig.kinematics(rotations, translation, heads)
    assert torch.allclose(rig.verts(T, verts), ref.verts, atol=1e-5)
    everything = torch.arange(body.num_bones)
    assert torch.allclose(rig.joints(T, heads, everything), ref.joints, atol=1e-5)
    regressed = torch.einsum("lv,bvd->bld", landmark_regressor(body), ref.verts)
    assert torch.allclose(rig.landmarks(T, verts), regressed, atol=1e-5)


def test_landmarks_sit_on_the_right_side(body):
    verts, _ = body.canonical(body.default_shape())
    points = landmark_regressor(body) @ verts
    for i, name in enumerate(NAMES):
        if name.startswith("left_"):
            assert points[i, 0] > 0.02, name          # anny's +X is the person's left
        if name.startswith("right_"):
            assert points[i, 0] < -0.02, name
    mirror = mirror_index()
    assert (mirror[mirror] == torch.arange(len(NAMES)).numpy()).all()
    assert DIRECTIONS.shape[1] == len(NAMES)
    # Every direction row is a difference: its weights sum to zero.
    assert abs(DIRECTIONS.sum(axis=1)).max() < 1e-6


def test_shape_basis_is_exact_at_its_centre(body):
    centre = torch.tensor([0.4, 0.5, 0.6, 0.5, 0.45, 0.5])
    basis = ShapeBasis.linearize(body, centre)
    verts, heads = basis.rest(centre)
    ref_v, ref_h = body.canonical(centre)
    assert torch.allclose(verts, ref_v, atol=1e-6) and torch.allclose(heads, ref_h, atol=1e-6)
    moved = centre + torch.tensor([0.0, 0.0, 0.0, 0.0, 0.04, 0.0])   # a little taller
    lin, _ = basis.rest(moved)
    exact, _ = body.canonical(moved)
    assert (lin - exact).norm(dim=1).max() < 0.01
