"""SMPL-format loader and LBS on small synthetic model files (.npz and .pkl)."""

import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from d3human_addon.core.body import load_body_model
from d3human_addon.core.body.rotations import axis_angle_to_matrix
from d3human_addon.core.body.smpl_backend import SMPL_BONES, SMPL_TO_WORLD, SMPLBody
from d3human_addon.core.errors import InputError
from tests.core.body.body_reference import SMPL_PARENTS, make_smpl_arrays, smpl_reference


@pytest.fixture
def fake_chumpy(monkeypatch):
    """A `chumpy.ch.Ch` class importable by pickle, holding its array as `x` (like chumpy)."""
    chumpy, ch = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x)
            self._dirty_vars = set()

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch.Ch, chumpy.ch, chumpy.Ch = Ch, ch, Ch
    monkeypatch.setitem(sys.modules, "chumpy", chumpy)
    monkeypatch.setitem(sys.modules, "chumpy.ch", ch)
    return Ch


def write_npz(path, arrays):
    np.savez(path, **arrays)
    return path


def write_pkl(path, arrays, ch_class, protocol=2):
    data = dict(arrays)
    data["J_regressor"] = sp.csc_matrix(arrays["J_regressor"])
    for key in ("v_template", "shapedirs", "posedirs"):
        data[key] = ch_class(arrays[key])
    data["bs_style"] = "lbs"
    path.write_bytes(pickle.dumps(data, protocol=protocol))
    return path


def test_zero_pose_is_template_plus_shape_blend(tmp_path):
    arrays = make_smpl_arrays()
    body = SMPLBody(write_npz(tmp_path / "m.npz", arrays), z_up=False)
    betas = torch.tensor([0.5, -1.0, 2.0])
    out = body.forward(betas, torch.zeros(2, 4, 3))
    want = arrays["v_template"] + arrays["shapedirs"][:, :, :3] @ betas.numpy()
    assert np.abs(out.verts.numpy() - want).max() < 1e-6
    assert out.verts.dtype == torch.float32 and out.bone_transforms.shape == (2, 4, 4, 4)


def test_lbs_matches_reference(tmp_path):
    arrays = make_smpl_arrays(seed=3)
    body = SMPLBody(write_npz(tmp_path / "m.npz", arrays), z_up=False)
    rng = np.random.default_rng(0)
    betas, trans = rng.normal(size=5), rng.normal(size=3)
    for _ in range(3):
        pose = rng.normal(size=(4, 3)) * 0.8
        ours = body.forward(torch.tensor(betas, dtype=torch.float32),
                            torch.tensor(pose[None], dtype=torch.float32),
                            torch.tensor(trans[None], dtype=torch.float32)).verts[0].numpy()
        assert np.abs(ours - smpl_reference(arrays, betas, pose, trans)).max() < 1e-5


@pytest.mark.parametrize("z_up", [False, True])
def test_global_rotation_rotates_whole_mesh(tmp_path, z_up):
    arrays = make_smpl_arrays(seed=1)
    body = SMPLBody(write_npz(tmp_path / "m.npz", arrays), z_up=z_up)
    betas = torch.tensor([0.3, 0.1, -0.2, 0.0, 0.4])
    pose = torch.randn(1, 4, 3, generator=torch.Generator().manual_seed(0)) * 0.5
    pose[:, 0] = 0
    turned = pose.clone()
    turned[:, 0] = torch.tensor([0.4, 1.0, -0.3])
    v0, v1 = body.forward(betas, pose).verts[0], body.forward(betas, turned).verts[0]
    c = SMPL_TO_WORLD if z_up else torch.eye(3)
    r = c @ axis_angle_to_matrix(turned[0, 0]) @ c.T
    root = c @ (torch.tensor(arrays["J_regressor"], dtype=torch.float32)
                @ body._shaped(betas)[0])[0]
    assert ((v0 - root) @ r.T + root - v1).abs().max() < 1e-5


def test_canonical_and_transforms(tmp_path):
    arrays = make_smpl_arrays(parents=SMPL_PARENTS, n_verts=60, seed=2)
    body = SMPLBody(write_npz(tmp_path / "SMPL_NEUTRAL.npz", arrays))
    assert body.bone_names == SMPL_BONES
    betas = torch.tensor([0.2, -0.3])
    verts, joints = body.canonical(betas)
    rest = body.forward(betas, body.rest_pose(1))
    assert (rest.verts[0] - verts).abs().max() < 1e-6
    assert (rest.bone_transforms - torch.eye(4)).abs().max() < 1e-6
    # Legs spread in canonical space: the hips turn the knees outward.
    knee = body.bone_names.index("left_knee")
    zero = body.forward(betas, torch.zeros(1, 24, 3)).joints[0]
    assert (joints[knee] - zero[knee]).norm() > 1e-3
    # Without pose blend shapes and leg spread, skinning canonical points reproduces the
    # model's verts exactly (with a spread, LBS of an LBS'd mesh differs where weights mix).
    flat = SMPLBody(tmp_path / "SMPL_NEUTRAL.npz", leg_spread_deg=0.0)
    flat.posedirs.zero_()
    verts, _ = flat.canonical(betas)
    pose = torch.randn(2, 24, 3, generator=torch.Generator().manual_seed(1)) * 0.3
    out = flat.forward(betas, pose, torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]))
    skinned = flat.skin(verts, flat.skinning_weights(), out.bone_transforms)
    assert (skinned - out.verts).abs().max() < 1e-5


def test_pkl_roundtrip_equals_npz(tmp_path, fake_chumpy):
    arrays = make_smpl_arrays(seed=4)
    npz_body = SMPLBody(write_npz(tmp_path / "m.npz", arrays))
    betas, pose = torch.tensor([1.0, 0.5]), torch.randn(3, 4, 3) * 0.5
    want = npz_body.forward(betas, pose).verts
    for protocol in (1, 2, 4):
        path = write_pkl(tmp_path / f"m{protocol}.pkl", arrays, fake_chumpy, protocol)
        got = SMPLBody(path).forward(betas, pose).verts
        assert (got - want).abs().max() < 1e-6


def test_motion_params_smpl(tmp_path):
    arrays = make_smpl_arrays(parents=SMPL_PARENTS, n_verts=60, seed=5)
    path = write_npz(tmp_path / "SMPL_NEUTRAL.npz", arrays)
    body = load_body_model("smpl", model_path=tmp_path)  # folder + gender resolves the file
    assert body is load_body_model("smpl", model_path=path)
    poses = np.random.default_rng(0).normal(size=(5, 72)).astype(np.float32) * 0.2
    motion = {"body_model": np.array("smpl"), "betas": np.zeros(3, np.float32),
              "poses": poses, "trans": np.zeros((5, 3), np.float32)}
    params = body.params_from_motion(motion)
    assert body.forward(**params).verts.shape == (5, 60, 3)
    with pytest.raises(InputError, match="betas"):
        body.check_motion(dict(motion, betas=np.zeros(20, np.float32)))


def test_bad_model_files_name_the_file(tmp_path):
    arrays = make_smpl_arrays()
    del arrays["posedirs"]
    path = write_npz(tmp_path / "broken.npz", arrays)
    with pytest.raises(InputError, match="broken.npz.*posedirs"):
        SMPLBody(path)
    arrays = make_smpl_arrays()
    arrays["weights"] = arrays["weights"][:, :3]
    with pytest.raises(InputError, match="weights"):
        SMPLBody(write_npz(tmp_path / "w.npz", arrays))
    np.savez(tmp_path / "obj.npz", **dict(make_smpl_arrays(), f=np.array([object()])))
    with pytest.raises(InputError, match="obj.npz.*'f'"):
        SMPLBody(tmp_path / "obj.npz")
    with pytest.raises(InputError, match="pose"):
        SMPLBody(write_npz(tmp_path / "ok.npz", make_smpl_arrays())).forward(
            torch.zeros(2), torch.zeros(1, 5, 3))


def test_smplx_motion_with_expression(tmp_path):
    parents = SMPL_PARENTS[:22] + [15, 15, 15] + [20] * 15 + [21] * 15
    arrays = make_smpl_arrays(parents=parents, n_verts=80, n_shape=20, seed=6)
    body = load_body_model("smplx", model_path=write_npz(tmp_path / "SMPLX_NEUTRAL.npz", arrays))
    assert body.num_bones == 55 and body.shapedirs.shape[2] == 10 and body.exprdirs.shape[2] == 10
    n = 3
    rng = np.random.default_rng(1)
    motion = {"body_model": np.array("smplx"), "betas": np.zeros(10, np.float32),
              "global_orient": np.zeros((n, 3), np.float32),
              "body_pose": rng.normal(size=(n, 63)).astype(np.float32) * 0.2,
              "left_hand_pose": rng.normal(size=(n, 45)).astype(np.float32) * 0.2,
              "transl": np.zeros((n, 3), np.float32),
              "expression": np.zeros((n, 10), np.float32)}
    params = body.params_from_motion(motion)
    assert params["pose"].shape == (n, 55, 3)
    neutral = body.forward(**params).verts
    params["expression"] = params["expression"] + 1.0
    assert (body.forward(**params).verts - neutral).abs().max() > 1e-3
    with pytest.raises(InputError, match="body_model"):
        body.check_motion(dict(motion, body_model=np.array("smpl")))
