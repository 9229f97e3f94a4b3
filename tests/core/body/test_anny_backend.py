"""anny backend: our LBS against anny's own forward, poses, helpers, motion.npz."""

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.body import load_body_model, load_motion, save_motion
from d3human_addon.core.body.anny_backend import PHENOTYPE_LABELS
from d3human_addon.core.body.rotations import axis_angle_to_matrix
from d3human_addon.core.errors import InputError


def random_case(body, seed, batch=3, scale=0.4):
    gen = torch.Generator().manual_seed(seed)
    shape = torch.rand(6, generator=gen)
    aa = torch.randn(batch, body.num_bones, 3, generator=gen) * scale
    pose = body.pose_from_axis_angle(aa, torch.randn(batch, 3, generator=gen), shape)
    return shape, pose


def test_conventions(anny_body):
    assert anny_body.phenotype_labels == list(PHENOTYPE_LABELS)
    assert anny_body.num_bones == 104 and anny_body.bone_names[0] == "root"
    assert anny_body.parents[0] == -1 and bool((anny_body.parents[1:] < torch.arange(1, 104)).all())
    w = anny_body.skinning_weights()
    assert w.shape == (13718, 104) and w.dtype == torch.float32
    assert torch.allclose(w.sum(1), torch.ones(13718), atol=1e-5) and w.min() >= 0
    verts, joints = anny_body.canonical(anny_body.default_shape())
    assert verts.dtype == torch.float32 and joints.shape == (104, 3)
    # Z up, facing -Y, left on +X.
    head = joints[anny_body.bone_index("head")]
    left = joints[anny_body.bone_index("upperarm01.L")]
    assert head[2] > 0.5 and left[0] > 0.1 and joints[anny_body.bone_index("eye.L"), 1] < -0.1
    shell = anny_body.shell_faces()
    mesh = trimesh.Trimesh(verts.numpy(), shell.numpy(), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0.03


def test_our_lbs_matches_anny_forward(anny_body, anny64):
    for seed in range(3):
        shape, pose = random_case(anny_body, seed)
        ours = anny_body.forward(shape, pose).verts
        theirs = anny64(pose.double(), phenotype_kwargs=shape[None].double())["vertices"]
        assert (ours.double() - theirs).abs().max() < 1e-5


def test_rest_pose_gives_canonical(anny_body):
    for shape in (anny_body.default_shape(), torch.tensor([0.0, 0.1, 1.0, 0.9, 0.0, 1.0])):
        out = anny_body.forward(shape, anny_body.rest_pose(2, shape))
        verts, joints = anny_body.canonical(shape)
        assert (out.verts - verts).abs().max() < 1e-5
        assert (out.joints - joints).abs().max() < 1e-5
        assert (out.bone_transforms - torch.eye(4)).abs().max() < 1e-5
        zero = anny_body.pose_from_axis_angle(torch.zeros(1, 104, 3), None, shape)
        assert (zero - anny_body.rest_pose(1, shape)).abs().max() < 1e-6


def test_translation_and_transforms_move_points_like_verts(anny_body):
    shape, pose = random_case(anny_body, 5, batch=2)
    t = torch.tensor([[0.1, -0.2, 1.0], [0.0, 0.5, 0.0]])
    out = anny_body.forward(shape, pose, t)
    base = anny_body.forward(shape, pose)
    assert (out.verts - base.verts - t[:, None]).abs().max() < 1e-5
    verts, _ = anny_body.canonical(shape)
    skinned = anny_body.skin(verts, anny_body.skinning_weights(), out.bone_transforms)
    assert (skinned - out.verts).abs().max() < 1e-5


def test_root_rotation_rotates_whole_body(anny_body):
    shape, _ = random_case(anny_body, 1)
    gen = torch.Generator().manual_seed(2)
    aa = torch.randn(1, 104, 3, generator=gen) * 0.3
    aa[:, 0] = 0
    turned = aa.clone()
    turned[:, 0] = torch.tensor([0.3, -0.5, 1.2])
    v0 = anny_body.forward(shape, anny_body.pose_from_axis_angle(aa, None, shape)).verts
    v1 = anny_body.forward(shape, anny_body.pose_from_axis_angle(turned, None, shape)).verts
    head = anny_body.canonical(shape)[1][0]
    r = axis_angle_to_matrix(turned[0, 0])
    assert ((v0 - head) @ r.T + head - v1).abs().max() < 1e-5


def test_single_bone_rotation_moves_only_its_subtree(anny_body):
    shape = anny_body.default_shape()
    bone = anny_body.bone_index("lowerarm01.R")
    pose = anny_body.pose_from_euler({"lowerarm01.R": (0, 0, 60)}, shape=shape)
    verts, joints = anny_body.canonical(shape)
    moved = (anny_body.forward(shape, pose).verts[0] - verts).norm(dim=1) > 1e-5
    parents = anny_body.parents.tolist()
    subtree = [c for c in range(104) if bone in _ancestors(parents, c)]
    weight = anny_body.skinning_weights()[:, subtree].sum(1)
    assert moved.any() and not (moved & (weight == 0)).any()
    # World Z axis at rest: the elbow head stays, the forearm turns about Z.
    out = anny_body.forward(shape, pose)
    assert (out.joints[0, bone] - joints[bone]).norm() < 1e-5
    child = anny_body.bone_index("wrist.R")
    before, after = joints[child] - joints[bone], out.joints[0, child] - joints[bone]
    assert abs(before[2] - after[2]) < 1e-5 and torch.isclose(before.norm(), after.norm(), atol=1e-5)
    with pytest.raises(InputError, match="no bone"):
        anny_body.pose_from_euler({"lowerarm.R": (0, 0, 1)})


def _ancestors(parents, c):
    out = []
    while c >= 0:
        out.append(c)
        c = parents[c]
    return out


def test_batch_matches_single_and_gradients(anny_body):
    shape, pose = random_case(anny_body, 7, batch=3)
    batched = anny_body.forward(shape, pose).verts
    for i in range(3):
        single = anny_body.forward(shape, pose[i:i + 1]).verts
        assert (single[0] - batched[i]).abs().max() < 1e-6
    shape = shape.clone().requires_grad_()
    aa = (torch.randn(2, 104, 3) * 0.2).requires_grad_()
    out = anny_body.forward(shape, anny_body.pose_from_axis_angle(aa, None, shape))
    out.verts.square().sum().backward()
    assert torch.isfinite(shape.grad).all() and shape.grad.abs().sum() > 0
    assert torch.isfinite(aa.grad).all() and aa.grad.abs().sum() > 0


def test_bad_inputs_raise(anny_body):
    with pytest.raises(InputError, match="shape"):
        anny_body.forward(torch.zeros(5), anny_body.rest_pose())
    with pytest.raises(InputError, match="pose"):
        anny_body.forward(anny_body.default_shape(), torch.zeros(1, 10, 4, 4))


def test_motion_roundtrip_and_check(anny_body, tmp_path):
    shape, pose = random_case(anny_body, 3, batch=4)
    path = tmp_path / "motion.npz"
    save_motion(path, "anny", bone_labels=anny_body.bone_names, phenotype=shape, pose=pose)
    raw = np.load(path, allow_pickle=False)
    assert raw["bone_labels"].dtype.kind == "U" and raw["body_model"].dtype.kind == "U"
    motion = load_motion(path)
    params = anny_body.params_from_motion(motion, str(path))
    out = anny_body.forward(**params)
    assert (out.verts - anny_body.forward(shape, pose).verts).abs().max() < 1e-6
    labels = list(anny_body.bone_names)
    labels[10] = "wrong"
    bad = dict(motion, bone_labels=np.array(labels))
    with pytest.raises(InputError, match="index 10"):
        anny_body.check_motion(bad, "seq/motion.npz")


def test_registry_caches_and_refuses(anny_body):
    assert load_body_model("anny") is anny_body
    with pytest.raises(InputError, match="unknown body model"):
        load_body_model("star")
    with pytest.raises(InputError, match="model file"):
        load_body_model("smpl")
    with pytest.raises(InputError, match="not found"):
        load_body_model("smplx", model_path="/nonexistent/SMPLX_NEUTRAL.npz")


def test_standing_translation(anny_body):
    shape = anny_body.default_shape()
    t = anny_body.standing_translation(shape)
    out = anny_body.forward(shape, anny_body.rest_pose(1, shape), t[None])
    assert abs(out.verts[0, :, 2].min()) < 1e-6
