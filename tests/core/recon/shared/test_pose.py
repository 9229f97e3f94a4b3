"""Motion residuals of the refiner, and the sparse skinning the clothed field poses with."""

import numpy as np
import pytest
import torch

from d3human_addon.core.body import BodyModel, load_body_model
from d3human_addon.core.body.lbs import linear_blend_skinning, sparse_skin_weights
from d3human_addon.core.body.rotations import axis_angle_to_matrix
from d3human_addon.core.body.smpl_backend import SMPLBody
from d3human_addon.core.errors import ConfigError
from d3human_addon.core.recon.shared.pose import (FREE_PRIOR, FREE_SCALE, TRANSLATION_SIGMA,
                                              MotionRefiner)
from tests.core.body.body_reference import make_smpl_arrays


@pytest.fixture(scope="module")
def anny():
    return load_body_model("anny")


def motion(body, frames=4):
    shape = body.default_shape()
    pose = body.pose_from_euler({"upperarm01.L": (0, -40, 10), "lowerleg01.R": (20, 0, 0),
                                 "root": (0, 0, 30)}, root_translation=(0.1, 0.0, 1.0))
    return {"shape": shape, "pose": pose.expand(frames, -1, -1, -1).clone(),
            "translation": torch.zeros(frames, 3)}


def test_zero_residuals_reproduce_the_input_motion(anny):
    params = motion(anny)
    refiner = MotionRefiner(anny, params, ("spine03", "upperarm01.L"))
    pose, trans = refiner.pose(torch.arange(4))
    assert torch.allclose(pose, params["pose"], atol=1e-5)
    expected = anny.forward(params["shape"], params["pose"]).bone_transforms
    assert torch.allclose(refiner.bone_transforms(torch.arange(4)), expected, atol=1e-5)


def test_a_residual_undoes_an_estimator_error(anny):
    """Noise composed on the left of a bone's rotation is cancelled by the inverse residual."""
    params = motion(anny, 1)
    bone = anny.bone_names.index("upperarm01.L")
    error = torch.zeros(1, anny.num_bones, 3)
    error[0, bone] = torch.tensor([0.05, -0.03, 0.04])
    rot = axis_angle_to_matrix(error)
    noisy = dict(params, pose=anny.pose_from_rotations(rot, None, params["shape"],
                                                       params["pose"]))
    refiner = MotionRefiner(anny, noisy, ("upperarm01.L",))
    with torch.no_grad():
        refiner.rotation[0, 1] = -error[0, bone]
    exact = anny.forward(params["shape"], params["pose"]).bone_transforms
    assert torch.allclose(refiner.bone_transforms(torch.arange(1)), exact, atol=1e-4)
    # Gradients reach the residuals of the frames used, and only those.
    refiner.bone_transforms(torch.arange(1)).sum().backward()
    assert refiner.rotation.grad[0].abs().sum() > 0 and refiner.translation.grad.abs().sum() > 0


def test_unknown_refine_bone_is_a_config_error(anny):
    with pytest.raises(ConfigError, match="elbow"):
        MotionRefiner(anny, motion(anny), ("elbow.L",))


def test_sparse_skinning_matches_dense_lbs(anny):
    params = motion(anny, 2)
    transforms = anny.forward(params["shape"], params["pose"]).bone_transforms
    verts, _ = anny.canonical(params["shape"])
    dense = anny.skinning_weights()
    idx, w = sparse_skin_weights(dense, k=8)
    kept = torch.zeros_like(dense).scatter_(1, idx, w)
    reference = BodyModel.skin(verts, kept, transforms)
    assert torch.allclose(linear_blend_skinning(verts, w, transforms, idx), reference,
                          atol=1e-5)
    # 8 bones already reproduce the full weights to well under a millimetre.
    full = BodyModel.skin(verts, dense, transforms)
    sparse = linear_blend_skinning(verts, w, transforms, idx)
    assert (sparse - full).norm(dim=-1).max() < 1e-3
    np.testing.assert_allclose(w.sum(1).numpy(), 1.0, atol=1e-6)


def turning(body, frames=7, jitter_frame=None, jitter=None):
    """A steady turn (15 degrees a frame about +Z) walking forward at 2 cm a frame, the arm
    raised; optionally one frame's upper arm jittered by `jitter` (axis-angle, radians)."""
    shape = body.default_shape()
    poses = []
    for t in range(frames):
        poses.append(body.pose_from_euler({"root": (0, 0, 15 * t), "upperarm01.L": (0, -40, 0)},
                                          root_translation=(0.0, 0.02 * t, 1.0)))
    pose = torch.cat(poses)
    if jitter is not None:
        rot = torch.eye(3).expand(frames, body.num_bones, 3, 3).clone()
        rot[jitter_frame, body.bone_names.index("upperarm01.L")] = axis_angle_to_matrix(jitter)
        pose = body.pose_from_rotations(rot, None, shape, pose)
    return {"shape": shape, "pose": pose, "translation": torch.zeros(frames, 3)}


def test_smoothness_is_zero_on_a_steady_turn_and_removes_jitter(anny):
    def value(refiner):
        return float(refiner.smoothness(0.02, 0.005).detach())

    steady = MotionRefiner(anny, turning(anny), ("upperarm01.L",))
    assert value(steady) == pytest.approx(0.0, abs=1e-6)
    # Joint positions of the same turn do accelerate (towards the axis): a smoothness of
    # positions would pull a real turn off, one of rotations does not.
    heads = steady.bone_transforms(torch.arange(7)).detach()[:, :, :3, 3]
    assert float((heads[2:] - 2 * heads[1:-1] + heads[:-2]).norm(dim=-1).max()) > 0.005

    jitter = torch.tensor([0.03, -0.02, 0.04])                     # about 3 degrees
    noisy = MotionRefiner(anny, turning(anny, jitter_frame=3, jitter=jitter), ("upperarm01.L",))
    # One frame off by angle a gives angular accelerations a, 2a, a around it: 6 a^2 over
    # 5 accelerations and 2 bones (the root and the arm).
    expected = 6 * float(jitter.norm()) ** 2 / (5 * 2) / 0.02 ** 2
    assert value(noisy) == pytest.approx(expected, rel=0.05)
    # Minimized with the residuals' prior (as in stage 2), the jittered frame moves back
    # to the steady turn and its neighbours stay on it.
    opt = torch.optim.Adam([noisy.rotation], lr=0.005)
    for _ in range(300):
        opt.zero_grad()
        (noisy.smoothness(0.02, 0.005) + 0.01 * noisy.prior()).backward()
        opt.step()
    exact = anny.forward(anny.default_shape(), turning(anny)["pose"]).bone_transforms
    arm = anny.bone_names.index("upperarm01.L")
    with torch.no_grad():
        before = (MotionRefiner(anny, turning(anny, jitter_frame=3, jitter=jitter),
                                ("upperarm01.L",)).bone_transforms(torch.arange(7))[:, arm]
                  - exact[:, arm])[:, :3, :3].norm(dim=(-2, -1))
        after = (noisy.bone_transforms(torch.arange(7))[:, arm]
                 - exact[:, arm])[:, :3, :3].norm(dim=(-2, -1))
    assert float(before[3]) > 0.05 and float(after[3]) < 0.3 * float(before[3])
    assert float(after.max()) < 0.5 * float(before[3])


def test_smoothness_of_an_axis_angle_motion(tmp_path):
    """SMPL-family motions (local axis-angle): a steady turn of the root with a bent joint
    scores 0, and one frame of jitter scores the angular accelerations a, 2a, a around it."""
    path = tmp_path / "m.npz"
    np.savez(path, **make_smpl_arrays())
    body = SMPLBody(path, z_up=False)
    frames = 7
    pose = torch.zeros(frames, 4, 3)
    pose[:, 0, 1] = 0.1 * torch.arange(frames)                     # root turns 0.1 rad a frame
    pose[:, 2] = torch.tensor([0.4, -0.2, 0.3])                     # a bent joint, held
    params = {"shape": torch.zeros(5), "pose": pose, "translation": torch.zeros(frames, 3)}
    steady = MotionRefiner(body, params, ("joint_02",))
    assert float(steady.smoothness(0.02, 0.005).detach()) == pytest.approx(0.0, abs=1e-6)

    jitter = torch.tensor([0.03, -0.02, 0.04])
    noisy = MotionRefiner(body, params, ("joint_02",))
    with torch.no_grad():
        noisy.rotation[3, 1] = jitter                               # the residual of joint_02
    expected = 6 * float(jitter.norm()) ** 2 / (5 * 2) / 0.02 ** 2
    assert float(noisy.smoothness(0.02, 0.005).detach()) == pytest.approx(expected, rel=0.05)
    # A root translation jump of 1 cm at one frame: accelerations 1, 2, 1 cm over 5 frames.
    with torch.no_grad():
        noisy.rotation.zero_()
        noisy.translation[3, 0] = 0.01
    assert float(noisy.smoothness(0.02, 0.005).detach()) == pytest.approx(
        6 * 0.01 ** 2 / 5 / 0.005 ** 2, rel=1e-4)


def test_spline_basis_is_a_partition_of_unity_with_local_support():
    from d3human_addon.core.recon.shared.pose import spline_basis

    basis = spline_basis(23, 4.0)
    assert basis.shape == (23, 23 // 4 + 4)
    assert torch.allclose(basis.sum(1), torch.ones(23))
    assert ((basis > 0).sum(1) <= 4).all() and (basis >= 0).all()
    # A spline through control values on a line reproduces the line (cubic B-splines
    # reproduce linear functions): knot c sits at frame spacing * (c - 1).
    line = 4.0 * (torch.arange(basis.shape[1], dtype=torch.float32) - 1)
    assert torch.allclose(basis @ line, torch.arange(23, dtype=torch.float32), atol=1e-4)


@pytest.mark.parametrize("spacing", [0.0, 4.0])
def test_a_smooth_error_is_removed_on_frames_never_drawn(anny, spacing):
    """A slow drift of the arm over 21 frames, fitted on the even frames only: with a spline
    the odd frames, never drawn, are corrected as well; per-frame residuals leave them."""
    frames = 21
    params = motion(anny, frames)
    bone = anny.bone_names.index("upperarm01.L")
    phase = torch.linspace(0, np.pi, frames)
    error = torch.zeros(frames, anny.num_bones, 3)
    error[:, bone] = torch.stack([0.15 * torch.sin(phase), 0.1 * torch.cos(phase),
                                  torch.zeros(frames)], dim=1)
    noisy = dict(params, pose=anny.pose_from_rotations(axis_angle_to_matrix(error), None,
                                                       params["shape"], params["pose"]))
    exact = anny.forward(params["shape"], params["pose"]).bone_transforms[..., :3, 3]
    refiner = MotionRefiner(anny, noisy, ("upperarm01.L",), refine_translation=False,
                            knot_spacing=spacing)
    every = torch.arange(frames)

    def joint_error(which):
        with torch.no_grad():
            got = refiner.bone_transforms(which)[..., :3, 3]
        return (got - exact[which]).norm(dim=-1).mean().item()

    odd, even = every[1::2], every[0::2]
    before = joint_error(odd)
    optimiser = torch.optim.Adam(refiner.rotation_parameters(), lr=0.01)
    for _ in range(150):
        optimiser.zero_grad()
        # In centimetres, with the stages' prior: it moves the correction into the spline.
        loss = ((refiner.bone_transforms(even)[..., :3, 3] - exact[even]) * 100) ** 2
        (loss.sum(-1).mean() + 0.01 * refiner.prior()).backward()
        optimiser.step()
    assert joint_error(even) < 0.25 * before  # the drawn frames are fitted either way
    if spacing:
        assert joint_error(odd) < 0.25 * before
    else:
        assert joint_error(odd) == pytest.approx(before, rel=1e-4)


def test_knots_per_second_become_frames_between_knots():
    from d3human_addon.core.recon.shared.pose import knot_spacing

    assert knot_spacing(7.5, 30.0) == 4.0
    assert knot_spacing(7.5, 3.0) == 1.0        # a sparse clip: a knot every frame
    assert knot_spacing(0.0, 30.0) == 0.0       # no spline


def test_body_bone_set_is_found_from_the_hierarchy(anny):
    """"body": every weighted bone of the skeleton's body, the major list's among them, and
    no finger, toe or face bone; "major": the profile's list."""
    from d3human_addon.core.recon.shared.pose import refined_bones
    from d3human_addon.core.recon.template.settings import load_settings

    major = load_settings("quick", {"refine": {"bone_set": "major"}}).refine
    assert refined_bones(anny, major) == major.anny_bones
    body = refined_bones(anny, load_settings("quick", {"refine": {"bone_set": "body"}}).refine)
    assert set(major.anny_bones) < set(body) and anny.bone_names[0] not in body
    assert {"spine04", "spine02", "neck02", "upperarm02.L", "lowerleg02.R"} <= set(body)
    assert not any(n.startswith(("toe", "finger", "metacarpal", "jaw", "eye", "tongue"))
                   for n in body), body
    weights = anny.skinning_weights().detach().sum(0)
    assert all(weights[anny.bone_names.index(n)] > 0 for n in body)


@pytest.mark.parametrize("spacing", [0.0, 2.0])
def test_the_prior_holds_the_clip_mean_and_charges_the_spread_by_frame_prior(anny, spacing):
    """Residuals with a clip mean m and a spread s around it cost (m^2 + frame_prior s^2)
    per component, in units of the sigmas; frame_prior 1 is the plain mean square."""
    frames = 6
    depth = torch.tensor([0.03, -0.01, 0.02, 0.0, -0.02, 0.04])        # metres, mean 0.01
    costs = {}
    for share in (1.0, 0.25, 0.0):
        refiner = MotionRefiner(anny, motion(anny, frames), ("upperarm01.L",),
                                knot_spacing=spacing, frame_prior=share)
        with torch.no_grad():
            # Only the per-frame part (stored divided by FREE_SCALE under a spline).
            refiner.translation[:, 1] = depth / (FREE_SCALE if spacing else 1.0)
        costs[share] = float(refiner.prior().detach())
    mean_square = float((depth / TRANSLATION_SIGMA).pow(2).mean()) / 3      # 3 components
    mean, spread = 1.0 / 3, mean_square - 1.0 / 3        # (0.01 / sigma)^2 / 3 components
    free = FREE_PRIOR * mean_square if spacing else 0.0  # the per-frame part's own price
    assert costs[1.0] == pytest.approx(mean_square + free, rel=1e-5)
    assert costs[0.25] == pytest.approx(mean + 0.25 * (spread + free), rel=1e-5)
    assert costs[0.0] == pytest.approx(mean, rel=1e-5)
