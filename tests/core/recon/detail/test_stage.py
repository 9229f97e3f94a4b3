"""Stage 2 end to end on a tiny synthetic sequence (6 frames, 80 px), over a real stage-1 result.

- a smooth wave injected into the stage-1 clothing template (6 mm along its normals, the kind
  of error the templates have): every output is written with the right shapes and topology,
  the Chamfer distance goes down and the normal-image error does not grow;
- penetrations injected into the clothing (2 mm inside the body) are removed by the
  collision term, and the final exact pass leaves no clothing vertex inside the body;
- determinism and checkpoint round trip (weights_only=True).
The reconstruction never reads ground_truth/; only the test's evaluation does.
"""

import json
import shutil

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.eval.evaluate import evaluate
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.core.geometry.regions import boundary_loops
from d3human_addon.core.geometry.mesh import is_watertight
from d3human_addon.core.geometry.sdf import MeshSDF
from d3human_addon.core.recon.detail.stage import DetailStage
from d3human_addon.core.recon.detail.settings import load_detail_settings
from d3human_addon.core.recon.job import Job
from d3human_addon.core.io.ply import write_ply
from d3human_addon.core.recon.request import make_job

from ..conftest import request, stage_input

STAGE1 = {"resolution": 80, "frames_per_step": 2, "steps": 25,
          "grid": {"cell": 0.03, "margin": 0.09}, "extract": {"previews": 0}}
SAMPLES = 20000


@pytest.fixture(scope="module")
def stage1(small_sequence, tmp_path_factory):
    out = tmp_path_factory.mktemp("detail") / "stage1"
    make_job(request(small_sequence, out, stages="template", overrides=STAGE1,
                     checkpoint_every=0)).run()
    return out


def _copy_with_cloth(stage1, target, move):
    """A copy of the stage-1 result whose clothing template is moved by move(verts, mesh)."""
    shutil.copytree(stage1, target)
    path = target / "template" / "cloth.ply"
    verts, faces = read_mesh(path)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    write_ply(path, verts + move(verts, mesh), faces)
    return target


def _write_frames(stage, folder, offsets=None):
    """Posed frames of `stage` (zero offsets and the stage-1 motion unless given)."""
    n = stage.targets.frames
    for i in range(n):
        f = torch.tensor([i])
        off = offsets or (torch.zeros(1, len(stage.scene.cloth_verts), 3),
                          torch.zeros(1, len(stage.scene.body_verts), 3))
        with torch.no_grad():
            cloth, body, _ = stage.posed(f, off, stage.base_transforms[f])
        write_ply(folder / "frames" / f"cloth_{i:06d}.ply", cloth[0].numpy(),
                  stage.scene.cloth_faces.numpy())
        write_ply(folder / "frames" / f"body_{i:06d}.ply", body[0].numpy(),
                  stage.scene.body_faces.numpy())


def _run(stage, folder):
    job = Job(folder, [("detail", lambda: stage)], checkpoint_every=0)
    job.run()
    return json.loads((folder / "result.json").read_text()), job


IMPROVEMENT = {}


def test_detail_outputs_over_an_injected_wave(stage1, small_sequence, tmp_path):
    def wave(v, mesh):
        amp = 0.006 * np.sin(2 * np.pi * v[:, 0] / 0.25) * np.sin(2 * np.pi * v[:, 2] / 0.25)
        return amp[:, None] * np.asarray(mesh.vertex_normals)

    folder = _copy_with_cloth(stage1, tmp_path / "r", wave)
    settings = load_detail_settings("quick", {"steps": 20})
    stage = DetailStage(folder, stage_input(small_sequence), settings)
    before_dir = tmp_path / "before"
    _write_frames(stage, before_dir)
    before = evaluate(before_dir, small_sequence, samples=SAMPLES, baseline=False)
    result, job = _run(stage, folder)
    after = evaluate(folder, small_sequence, samples=SAMPLES, baseline=False)
    IMPROVEMENT.update(normal=result["detail"]["normal_error_deg"], before=before["cd_mm"],
                       after=after["cd_mm"])
    # Outputs: offsets of every frame, meshes with the templates' topology, the report.
    n = stage.targets.frames
    with np.load(folder / "detail.npz", allow_pickle=False) as z:
        assert z["cloth_offsets"].shape == (n, len(stage.scene.cloth_verts), 3)
        assert z["body_offsets"].shape == (n, len(stage.scene.body_verts), 3)
        assert z["cloth_offsets"].dtype == np.float32
    _, cloth_f = read_mesh(folder / "frames" / f"cloth_{n - 1:06d}.ply")
    _, body_f = read_mesh(folder / "frames" / f"body_{n - 1:06d}.ply")
    assert len(boundary_loops(cloth_f)) == result["meshes"]["cloth"]["boundary_loops"] > 0
    assert is_watertight(body_f)
    assert result["detail"]["collision"]["inside_after"] == 0
    assert result["detail"]["normal_loss"]["kind"] == "mobilenet_v2"
    assert len(result["detail"]["per_frame"]["detail"]["normal_error_deg"]) == n
    assert not [w for w in result["warnings"] if w.startswith("detail:")]
    assert result["timings"]["detail"]["steps"] == 20 and "template" in result["timings"]
    for name in ("detail_errors.png", "detail_losses.png", "detail_normals_000000.png"):
        assert (folder / "previews" / name).is_file()
    assert (folder / "stage_detail.done").is_file()
    # A finished stage is skipped when the job runs again.
    again = Job(folder, [("detail", lambda: pytest.fail("stage rebuilt"))])
    again.run()
    assert any(e.kind == "stage_done" and e.message == "already done" for e in again.drain())


def test_detail_lowers_chamfer_distance_and_keeps_normal_error():
    """Measured here: CD all 12.9 -> 12.4 mm, cloth 20.3 -> 20.0 mm, normal error 20.18 ->
    20.07 deg. The normal error only drops by 0.1 deg (see docs/detail.md, Limits), so it is
    only required not to grow."""
    if not IMPROVEMENT:
        pytest.skip("needs test_detail_outputs_over_an_injected_wave")
    assert IMPROVEMENT["after"]["all"] < IMPROVEMENT["before"]["all"], IMPROVEMENT
    assert IMPROVEMENT["after"]["cloth"] < IMPROVEMENT["before"]["cloth"], IMPROVEMENT
    err = IMPROVEMENT["normal"]
    assert err["detail"] < err["template"] + 0.5, err


def _inside_count(folder, frames):
    total = 0
    for i in range(frames):
        bv, bf = read_mesh(folder / "frames" / f"body_{i:06d}.ply")
        cv, _ = read_mesh(folder / "frames" / f"cloth_{i:06d}.ply")
        total += int((MeshSDF(bv, bf)(cv) < 0).sum())
    return total


def test_collision_removes_injected_penetrations(stage1, small_sequence, tmp_path):
    body_v, body_f = read_mesh(stage1 / "template" / "body.ply")
    sdf = MeshSDF(body_v, body_f)

    def push_in(v, mesh):
        near = sdf.proximity.query(v)
        normal = sdf.pseudo_normals(near.face, near.feature)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        chosen = (near.distance < 0.03) & (v[:, 0] > 0)
        target = near.point - 0.002 * normal                 # 2 mm inside the body
        return np.where(chosen[:, None], target - v, 0.0)

    folder = _copy_with_cloth(stage1, tmp_path / "r", push_in)
    off = {"perceptual": 0.0, "normal": 0.0, "mask": 0.0, "rgb": 0.0}
    # Alone, the term's weight does not matter to Adam; the steps' size does.
    settings = load_detail_settings("quick", {
        "steps": 30, "weights": off, "optim": {"lr_network": 5e-3, "warmup_steps": 5},
        "refine": {"pose": False, "translation": False}})
    stage = DetailStage(folder, stage_input(small_sequence), settings)
    _write_frames(stage, tmp_path / "before")
    injected = _inside_count(tmp_path / "before", stage.targets.frames)
    assert injected > 100
    result, _ = _run(stage, folder)
    collision = result["detail"]["collision"]
    # The optimization alone removes most of them; the exact final pass the rest.
    assert collision["inside_before"] < 0.2 * injected, (injected, collision)
    assert collision["inside_after"] == 0 and collision["min_distance_mm_after"] >= 0.99
    assert _inside_count(folder, stage.targets.frames) == 0


@pytest.mark.parametrize("push_body, normals", [(False, True), (True, True), (True, False)])
def test_collision_moves_the_body_only_when_asked_and_seen(stage1, sequence_copy, tmp_path,
                                                           push_body, normals):
    """No image sees the body under the clothing: the collision term moves it only when asked
    and when normal maps pin the clothing; without normals the motion is not refined either."""
    if not normals:
        shutil.rmtree(sequence_copy / "normals")
    body_v, body_f = read_mesh(stage1 / "template" / "body.ply")
    sdf = MeshSDF(body_v, body_f)
    folder = _copy_with_cloth(stage1, tmp_path / "r",      # every clothing vertex on the skin
                              lambda v, mesh: sdf.proximity.query(v).point - v)
    only = {k: 0.0 for k in ("perceptual", "normal", "mask", "rgb", "normal_consistency",
                             "laplacian", "stretch", "pose_prior", "pose_smoothness")}
    overrides = {"steps": 8, "weights": only, "optim": {"warmup_steps": 0},
                 "collision": {"push_body": push_body}}
    stage = DetailStage(folder, stage_input(sequence_copy),
                        load_detail_settings("quick", overrides))
    assert stage.refining == normals
    assert any(p.requires_grad for p in stage.refiner.rotation_parameters()) == normals
    frames = torch.arange(stage.targets.frames)
    with torch.no_grad():
        cloth_before, body_before = (o.clone() for o in stage.model.offsets(frames))
        motion_before = stage.refiner.all_bone_transforms().clone()
    for i in range(stage.total_steps):
        stage.step(i)
    with torch.no_grad():
        cloth_after, body_after = stage.model.offsets(frames)
        motion_moved = float((stage.refiner.all_bone_transforms() - motion_before).abs().max())
    assert (cloth_after - cloth_before).norm(dim=-1).max() > 1e-4
    body_moved = float((body_after - body_before).norm(dim=-1).max())
    if push_body and normals:
        assert body_moved > 1e-4
    else:
        assert body_moved == 0.0
    if not normals:
        assert motion_moved == 0.0
        # One warning names the missing normals/ and what the stage holds because of it.
        said = [w for w in stage.warnings if "normals/" in w]
        assert len(said) == 1 and "hold_without_normals" in said[0]
        overrides["hold_without_normals"] = False
        assert DetailStage(folder, stage_input(sequence_copy),
                           load_detail_settings("quick", overrides)).refining


def test_detail_is_deterministic_and_resumes_from_a_checkpoint(stage1, small_sequence,
                                                               tmp_path):
    folder = tmp_path / "r"
    shutil.copytree(stage1, folder)
    settings = load_detail_settings("quick", {"steps": 3})
    a = DetailStage(folder, stage_input(small_sequence), settings)
    first = [a.step(i) for i in range(3)]
    b = DetailStage(folder, stage_input(small_sequence), settings)
    b.step(0)
    b.step(1)
    path = tmp_path / "ck.pt"
    torch.save({"stage": b.state_dict()}, path)
    c = DetailStage(folder, stage_input(small_sequence), settings)
    c.load_state_dict(torch.load(path, weights_only=True)["stage"])
    assert c.step(2) == first[2]
    assert b.step(2) == first[2]


def test_shading_learns_a_light_and_resumes_with_it(stage1, small_sequence, tmp_path):
    """With `shading`, the RGB term lights the albedo: the light is learned (it leaves the
    constant it starts at), lowers the RGB term against the albedo alone, and travels with
    the checkpoint."""
    folder = tmp_path / "r"
    shutil.copytree(stage1, folder)
    only = {k: 0.0 for k in ("perceptual", "normal", "mask", "collision", "normal_consistency",
                             "laplacian", "stretch", "pose_prior", "pose_smoothness")}
    settings = load_detail_settings("quick", {"steps": 4, "shading": True, "weights": only,
                                              "optim": {"warmup_steps": 0}})
    a = DetailStage(folder, stage_input(small_sequence), settings)
    first = [a.step(i) for i in range(3)]
    assert float((a.light.coefficients[1:] != 0).sum()) > 0
    unlit = DetailStage(folder, stage_input(small_sequence),
                        load_detail_settings("quick", {"steps": 4, "weights": only,
                                                       "optim": {"warmup_steps": 0}}))
    assert unlit.light is None
    unlit_losses = [unlit.step(i) for i in range(3)]
    assert first[-1]["rgb"] < unlit_losses[-1]["rgb"]
    path = tmp_path / "ck.pt"
    torch.save({"stage": a.state_dict()}, path)
    b = DetailStage(folder, stage_input(small_sequence), settings)
    b.load_state_dict(torch.load(path, weights_only=True)["stage"])
    assert torch.equal(b.light.coefficients, a.light.coefficients)
    assert b.step(3) == a.step(3)


def test_command_line_runs_both_stages_by_default_and_detail_alone(stage1, small_sequence,
                                                                   tmp_path):
    from d3human_addon.cli import main

    job = make_job(request(small_sequence, tmp_path / "default"))
    assert [name for name, _ in job.stages] == ["template", "detail"]
    folder = tmp_path / "r"
    shutil.copytree(stage1, folder)
    assert main(["reconstruct", str(small_sequence), "--out", str(folder), "--device", "cpu",
                 "--stages", "detail", "--set", "detail.steps=2"]) == 0
    result = json.loads((folder / "result.json").read_text())
    assert result["timings"]["detail"]["steps"] == 2
    assert (folder / "detail.npz").is_file() and (folder / "stage_detail.done").is_file()


def test_a_stage_1_from_before_bones_npz_goes_on_to_stage_2(stage1, small_sequence, tmp_path):
    """A result folder without bones.npz (written by an older version): reconstructing it
    again writes the file from its motion.npz, equal to what stage 1 stores now, and stage
    2 runs without redoing stage 1."""
    from d3human_addon.core.errors import InputError
    from d3human_addon.core.io.result import load_result

    folder = tmp_path / "old"
    shutil.copytree(stage1, folder)
    stored = np.load(folder / "bones.npz")["bone_transforms"]
    (folder / "bones.npz").unlink()
    with pytest.raises(InputError, match="bones.npz: not found.*reconstruct"):
        load_result(folder)
    job = make_job(request(small_sequence, folder, overrides=dict(STAGE1, detail={"steps": 2})))
    np.testing.assert_allclose(np.load(folder / "bones.npz")["bone_transforms"], stored,
                               atol=1e-6)
    job.run()
    assert any(e.kind == "stage_done" and e.stage == "template" and e.message == "already done"
               for e in job.drain())
    assert (folder / "stage_detail.done").is_file()


def _flow_term(stage, frames):
    with torch.no_grad():
        transforms, _ = stage._transforms(frames)
        cloth, body, _ = stage.posed(frames, transforms=transforms)
        return float(stage._flow_loss(frames, cloth, body, stage.render(frames, cloth, body)))


def test_the_flow_term_moves_the_clothing_towards_the_video_and_is_off_by_default(
        stage1, small_sequence, tmp_path):
    """With only `weights.flow` on, steps lower the flow term on every frame pair at once
    (its gradient reaches the clothing through both frames' projections and this frame's
    barycentrics); the quick profile leaves it off and computes no flow."""
    folder = tmp_path / "r"
    shutil.copytree(stage1, folder)
    assert DetailStage(folder, stage_input(small_sequence),
                       load_detail_settings("quick", {"steps": 2})).flows is None
    only = {k: 0.0 for k in ("perceptual", "normal", "mask", "rgb", "collision",
                             "normal_consistency", "laplacian", "stretch", "pose_prior",
                             "pose_smoothness")}
    settings = load_detail_settings("quick", {"steps": 30, "weights": {**only, "flow": 1.0},
                                              "optim": {"warmup_steps": 0}})
    stage = DetailStage(folder, stage_input(small_sequence), settings)
    every = torch.arange(stage.targets.frames)
    before = _flow_term(stage, every)
    assert before > 0
    for i in range(30):
        assert "flow" in stage.step(i)
    assert _flow_term(stage, every) < 0.95 * before  # 2.14 -> 1.94 px when measured
