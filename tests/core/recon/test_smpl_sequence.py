"""An SMPL sequence end to end: a stand-in SMPL model file (tests/smpl_standin.py), a small
sequence rendered from it, both stages with the quick profile made tiny, and the same
sequence without the model file refused before any work."""

import json
import shutil

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.body import load_body_model
from d3human_addon.core.body.motion import load_motion
from d3human_addon.core.body.smpl_backend import SMPL_BONES
from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.mesh import is_manifold, is_watertight
from d3human_addon.core.io.sequence import load_sequence, validate
from tests.smpl_standin import SMPL_JOINTS, make_smpl_sequence, write_standin_model

FRAMES = 5
# Both stages, CI-sized: 96 px (the images' size), a coarse grid, few steps.
TINY = {"resolution": 96, "frames_per_step": 2, "steps": 40,
        "grid": {"cell": 0.03, "margin": 0.09}, "extract": {"previews": 1},
        "detail": {"steps": 4, "previews": 1}}


def reconstruct_job(sequence, out, body_model_path=None, overrides=TINY):
    """The one place these tests build a reconstruction (core.recon.request's interface)."""
    from d3human_addon.core.recon.request import ReconstructRequest, make_job

    return make_job(ReconstructRequest(sequence=sequence, out=out, profile="quick",
                                       device="cpu", overrides=overrides,
                                       body_model_path=body_model_path, checkpoint_every=0))


@pytest.fixture(scope="session")
def smpl_model(tmp_path_factory):
    return write_standin_model(tmp_path_factory.mktemp("smpl_model") / "SMPL_NEUTRAL.npz")


@pytest.fixture(scope="session")
def smpl_sequence(smpl_model, tmp_path_factory):
    return make_smpl_sequence(tmp_path_factory.mktemp("smpl_seq") / "seq", smpl_model,
                              frames=FRAMES)


@pytest.fixture(scope="module")
def smpl_result(smpl_sequence, smpl_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("smpl_result") / "result"
    job = reconstruct_job(smpl_sequence, out, smpl_model)
    job.run()
    return out, job.drain()


def read(path):
    mesh = trimesh.load(path, process=False, force="mesh")
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_standin_is_an_upright_closed_smpl_body(smpl_model):
    body = load_body_model("smpl", smpl_model)
    assert body.bone_names == SMPL_BONES
    arrays = np.load(smpl_model)
    np.testing.assert_allclose(arrays["J_regressor"] @ arrays["v_template"], SMPL_JOINTS,
                               atol=1e-9)
    assert (arrays["J_regressor"] >= 0).all()
    verts, joints = (t.numpy() for t in body.canonical(body.default_shape()))
    faces = body.shell_faces().numpy()
    assert len(faces) == len(body.faces) and is_watertight(faces) and is_manifold(faces)
    height = verts[:, 2].max() - verts[:, 2].min()
    assert 1.6 < height < 1.9 and len(verts) < 10000
    head, pelvis = joints[SMPL_BONES.index("head")], joints[0]
    left_foot = joints[SMPL_BONES.index("left_foot")]
    assert head[2] > pelvis[2] + 0.5 > left_foot[2] + 1.0          # Z up
    assert joints[SMPL_BONES.index("left_hand")][0] > 0.6          # person's left is +X
    assert left_foot[1] < joints[SMPL_BONES.index("left_ankle")][1]  # toes point to -Y


def test_sequence_is_valid_and_its_masks_lie_under_the_projected_joints(smpl_sequence,
                                                                         smpl_model):
    assert not validate(smpl_sequence).errors
    seq = load_sequence(smpl_sequence)
    body = load_body_model("smpl", smpl_model)
    params = body.params_from_motion(load_motion(smpl_sequence / "motion.npz"))
    with torch.no_grad():
        joints = body.forward(**params).joints.numpy()               # (N, 24, 3) world
    names = {"pelvis": 2, "spine2": 2, "head": 1}
    for i, frame in enumerate(seq):
        # Plain pinhole projection (docs/conventions.md), independent of the rasterizer.
        for name, label in names.items():
            x = frame.world_to_camera[:3, :3] @ joints[i, SMPL_BONES.index(name)] \
                + frame.world_to_camera[:3, 3]
            u, v, _ = frame.K @ (x / x[2])
            assert frame.mask[int(round(v)), int(round(u))] == label, (i, name)
        shin = 0.5 * (joints[i, SMPL_BONES.index("left_knee")]
                      + joints[i, SMPL_BONES.index("left_ankle")])
        x = frame.world_to_camera[:3, :3] @ shin + frame.world_to_camera[:3, 3]
        u, v, _ = frame.K @ (x / x[2])
        assert frame.mask[int(round(v)), int(round(u))] == 1, i


def _silhouette_iou(result_dir, seq, frame):
    from d3human_addon.core.render.camera import Camera
    from d3human_addon.core.render.shading import rasterize_mesh

    body_v, body_f = read(result_dir / "frames" / f"body_{frame:06d}.ply")
    cloth_v, cloth_f = read(result_dir / "frames" / f"cloth_{frame:06d}.ply")
    verts = torch.tensor(np.concatenate([body_v, cloth_v]), dtype=torch.float32)
    faces = torch.tensor(np.concatenate([body_f, cloth_f + len(body_v)]), dtype=torch.int64)
    f = seq[frame]
    camera = Camera(torch.tensor(f.K), torch.tensor(f.world_to_camera), seq.width, seq.height)
    with torch.no_grad():
        covered = rasterize_mesh(camera, verts, faces).mask[0].numpy()
    person = f.mask > 0
    return (covered & person).sum() / (covered | person).sum()


def test_both_stages_reconstruct_an_smpl_sequence(smpl_result, smpl_sequence):
    out, events = smpl_result
    assert events[-1].kind == "done"
    info = json.loads((out / "result.json").read_text())
    assert info["body_model"] == "smpl" and info["frames"] == FRAMES
    assert {"template", "detail"} <= set(info["timings"])
    meshes = info["meshes"]
    assert meshes["body"]["watertight"] and meshes["body"]["manifold"], meshes
    assert meshes["cloth"]["manifold"] and meshes["cloth"]["boundary_loops"] >= 1, meshes
    body_v, body_f = read(out / "template" / "body.ply")
    cloth_v, cloth_f = read(out / "template" / "cloth.ply")
    assert is_watertight(body_f) and len(cloth_f) > 0
    with np.load(out / "skin.npz", allow_pickle=False) as skin:
        assert [str(n) for n in skin["bone_names"]] == SMPL_BONES
        assert skin["rest_joints"].shape == (24, 3)
        assert skin["body_weights"].shape == (len(body_v), 24)
        assert skin["cloth_weights"].shape == (len(cloth_v), 24)
    with np.load(out / "motion.npz", allow_pickle=False) as motion:
        assert str(motion["body_model"]) == "smpl"
        assert motion["poses"].shape == (FRAMES, 72) and motion["trans"].shape == (FRAMES, 3)
        assert motion["betas"].shape == (10,)
    assert (out / "detail.npz").is_file()
    seq = load_sequence(smpl_sequence)
    for i in range(FRAMES):
        assert (out / "frames" / f"body_{i:06d}.ply").is_file()
    # The posed result covers the person: the SMPL motion, the camera and the skinning agree.
    ious = [_silhouette_iou(out, seq, i) for i in range(FRAMES)]
    assert min(ious) > 0.7, ious


def test_without_the_model_file_the_run_is_refused_naming_the_setting(smpl_sequence,
                                                                       tmp_path):
    with pytest.raises(InputError) as err:
        reconstruct_job(smpl_sequence, tmp_path / "result").run()
    message = str(err.value)
    # Both ways to give the file: the CLI flag and the add-on preference (by its label).
    assert "--body-model-path" in message and "SMPL Model" in message, message
    assert not (tmp_path / "result" / "template").exists()




def test_the_motion_gender_picks_the_file_inside_a_model_folder(smpl_model, smpl_sequence,
                                                                tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(smpl_sequence, seq)
    motion = dict(np.load(seq / "motion.npz", allow_pickle=False))
    motion["gender"] = np.array("female")
    np.savez(seq / "motion.npz", **motion)
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(smpl_model, models / "SMPL_FEMALE.npz")
    assert reconstruct_job(seq, tmp_path / "result", models) is not None
    (models / "SMPL_FEMALE.npz").rename(models / "SMPL_NEUTRAL.npz")
    with pytest.raises(InputError, match="SMPL_FEMALE"):
        reconstruct_job(seq, tmp_path / "result", models)
