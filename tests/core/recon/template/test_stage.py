"""Stage 1 end to end on a tiny synthetic sequence: accuracy a broken pipeline cannot reach,
open clothing, watertight body, cancel/resume, events and failures."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.body.lbs import linear_blend_skinning, sparse_skin_weights
from d3human_addon.core.errors import InputError, OptimizationError
from d3human_addon.core.eval.evaluate import evaluate
from d3human_addon.core.geometry.mesh import is_manifold, is_watertight
from d3human_addon.core.geometry.regions import boundary_loops
from d3human_addon.core.geometry.sdf import MeshSDF
from d3human_addon.core.recon.job import Job
from d3human_addon.core.tasks import Cancelled
from d3human_addon.core.recon.request import make_job
from d3human_addon.core.recon.template.extract import grow_faces
from d3human_addon.core.recon.template.settings import load_settings
from d3human_addon.core.recon.template.stage import TemplateStage

from ..conftest import SMALL, request, stage_input

E2E_STEPS = 150


def read(path):
    mesh = trimesh.load(path, process=False, force="mesh")
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@pytest.fixture(scope="module")
def e2e_result(small_sequence, tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "result"
    job = make_job(request(small_sequence, out, stages="template",
                           overrides=dict(SMALL, steps=E2E_STEPS)))
    job.run()
    return out, job.drain()


def test_end_to_end_beats_the_input_body_and_gives_open_cloth_and_closed_body(
        e2e_result, small_sequence):
    out, _ = e2e_result
    scores = evaluate(out, small_sequence, samples=4000)
    cd, base = scores["cd_mm"], scores["baseline_cd_mm"]
    assert cd["all"] < 0.7 * base["all"], (cd, base)
    assert cd["cloth"] < 0.7 * base["cloth"], (cd, base)
    cloth_v, cloth_f = read(out / "template" / "cloth.ply")
    body_v, body_f = read(out / "template" / "body.ply")
    assert len(boundary_loops(cloth_f)) >= 3 and is_manifold(cloth_f, allow_boundary=True)
    assert is_watertight(body_f) and is_manifold(body_f)
    # No clothing vertex inside the body (canonical space; exact signed distance), and the
    # final push out of the body only touched a few vertices (it is not what separates them).
    assert MeshSDF(body_v, body_f)(cloth_v).min() > 0
    # At this 3 cm grid the piecewise-linear body crosses the garment in tight creases by up
    # to ~cell^2 / (8 radius) (7.9 and 14.8 mm measured; 2.3 mm at the quick profile's 2 cm);
    # a body completed outside the garment would push most vertices, and by centimetres.
    cloth = json.loads((out / "result.json").read_text())["meshes"]["cloth"]
    assert cloth["pushed_out_of_body"] <= 0.05 * len(cloth_v), cloth
    assert cloth["largest_push_mm"] < 1000 * SMALL["grid"]["cell"], cloth


def test_result_folder_follows_the_contract(e2e_result, small_sequence):
    out, _ = e2e_result
    result = json.loads((out / "result.json").read_text())
    assert result["format"] == "d3human-result" and result["frames"] == 6
    timings = result["timings"]["template"]
    assert {"setup_s", "optimize_s", "extract_s", "write_s", "total_s"} <= set(timings)
    assert result["config"]["template"]["steps"] == E2E_STEPS
    assert result["final_losses"]["template"]["mask"] < 0.05
    with np.load(out / "skin.npz", allow_pickle=False) as skin:
        cloth_v, _ = read(out / "template" / "cloth.ply")
        assert skin["cloth_weights"].shape == (len(cloth_v), len(skin["bone_names"]))
        np.testing.assert_allclose(skin["cloth_weights"].sum(1), 1.0, atol=1e-4)
    with np.load(out / "motion.npz", allow_pickle=False) as motion:
        assert motion["pose"].shape == (6, 104, 4, 4)
    for i in range(6):
        assert (out / "frames" / f"cloth_{i:06d}.ply").is_file()
        assert (out / "frames" / f"body_{i:06d}.ply").is_file()
    assert (out / "previews" / "losses.png").is_file()
    assert list((out / "previews").glob("overlay_*.png"))


def test_events_are_monotone_and_end_with_done(e2e_result):
    out, events = e2e_result
    steps = [e.step for e in events if e.kind == "progress"]
    assert steps == list(range(1, E2E_STEPS + 1))
    assert any(e.kind == "preview" for e in events)
    assert events[-1].kind == "done" and events[-1].path == str(out)


class CancelAt:
    """A TemplateStage whose step `at` asks the job to cancel (as a user would mid-step)."""

    def __init__(self, stage, job_box, at):
        self._stage, self._box, self._at = stage, job_box, at

    def __getattr__(self, name):
        return getattr(self._stage, name)

    def step(self, index):
        if index == self._at:
            self._box[0].cancel()
        return self._stage.step(index)


def test_cancel_stops_within_one_step_and_resume_matches(small_sequence, tmp_path):
    import torch

    settings = load_settings("quick", dict(SMALL, steps=8))
    reference = tmp_path / "reference"
    Job(reference, [("template", lambda: TemplateStage(stage_input(small_sequence), settings))],
        checkpoint_every=0).run()

    out = tmp_path / "resumed"
    box = []
    job = Job(out, [("template", lambda: CancelAt(TemplateStage(stage_input(small_sequence), settings),
                                                  box, at=3))], checkpoint_every=0)
    box.append(job)
    with pytest.raises(Cancelled):
        job.run()
    events = job.drain()
    assert events[-1].kind == "cancelled"
    assert max(e.step for e in events if e.kind == "progress") == 4  # step 3 finished, no more
    checkpoint = torch.load(out / "checkpoint_template.pt", weights_only=True)
    assert checkpoint["next_step"] == 4
    Job(out, [("template", lambda: TemplateStage(stage_input(small_sequence), settings))]).run()
    # The same meshes: the same faces, vertices within 1e-6 m (a wrong step count or a lost
    # optimizer state moves them by millimetres; a different thread split of a reduction on
    # a loaded machine can change a last digit).
    for name in ("template/cloth.ply", "template/body.ply"):
        got = trimesh.load(out / name, process=False)
        want = trimesh.load(reference / name, process=False)
        assert np.array_equal(got.faces, want.faces), name
        assert np.abs(got.vertices - want.vertices).max() < 1e-6, name


def test_bad_folder_fails_before_any_optimization(sequence_copy, tmp_path):
    shutil.rmtree(sequence_copy / "masks")
    with pytest.raises(InputError, match="masks"):
        make_job(request(sequence_copy, tmp_path / "out"))


def test_camera_that_misses_the_masks_is_an_error_event(sequence_copy, tmp_path):
    camera = json.loads((sequence_copy / "camera.json").read_text())
    # A camera from another shot: the person lands a metre to the side of the masks.
    world_to_camera = np.asarray(camera["world_to_camera"], float)
    world_to_camera[0, 3] += 1.0
    camera["world_to_camera"] = world_to_camera.tolist()
    (sequence_copy / "camera.json").write_text(json.dumps(camera))
    job = make_job(request(sequence_copy, tmp_path / "out", stages="template",
                           overrides=dict(SMALL, steps=5)))
    job.start()
    job.wait(600)
    events = job.drain()
    assert events[-1].kind == "error"
    assert "masks" in events[-1].message and "camera" in events[-1].message


def test_a_vanished_surface_names_the_likely_cause(small_sequence):
    import torch

    stage = TemplateStage(stage_input(small_sequence),
                          load_settings("quick", dict(SMALL, steps=3)))
    with torch.no_grad():
        stage.field.sdf.fill_(0.05)          # nothing inside: no zero level anywhere
    with pytest.raises(OptimizationError, match="masks and the camera"):
        stage.step(0)


def test_command_line_reports_bad_input_and_unknown_settings(small_sequence, tmp_path, capsys):
    from d3human_addon.cli import main

    assert main(["reconstruct", str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 1
    assert "not a valid sequence folder" in capsys.readouterr().err
    assert main(["reconstruct", str(small_sequence), "--out", str(tmp_path / "r"),
                 "--set", "grid.cel=0.1"]) == 1
    assert "unknown setting" in capsys.readouterr().err
    assert main(["reconstruct", str(small_sequence), "--out", str(tmp_path / "r"),
                 "--set", "detail.stepz=3"]) == 1
    assert "unknown setting(s) detail.stepz" in capsys.readouterr().err
    assert main(["reconstruct", str(small_sequence), "--out", str(tmp_path / "r"),
                 "--set", "detail.perceptual.weights_path=w.pth"]) == 1
    assert "--perceptual-weights" in capsys.readouterr().err
    assert main(["reconstruct", str(small_sequence), "--out", str(tmp_path / "r"),
                 "--stages", "template,wrinkles"]) == 1
    assert "unknown stage 'wrinkles'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_command_line_runs_and_resumes_a_finished_result(small_sequence, tmp_path, capsys):
    from d3human_addon.cli import main

    out = tmp_path / "r"
    args = ["reconstruct", str(small_sequence), "--out", str(out), "--device", "cpu",
            "--stages", "template",
            "--set", "steps=3", "--set", "resolution=80", "--set", "frames_per_step=2",
            "--set", "grid.cell=0.03", "--set", "grid.margin=0.09"]
    assert main(args) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["config"]["template"]["steps"] == 3
    assert "step 3/3" in capsys.readouterr().out
    assert main(args) == 0                   # the finished stage is skipped
    assert "already done" in capsys.readouterr().err


def test_hull_room_and_start_follow_the_masks(small_sequence, tmp_path):
    """With the room on, the grid gains vertices beyond the band and each lies in the person
    masks when the input motion poses it; with the start on (a turning sequence goes round),
    vertices outside the body start inside the surface; off, the grid is the plain band."""
    data = stage_input(small_sequence)
    plain = TemplateStage(data, load_settings("quick", dict(
        SMALL, steps=1, grid=dict(SMALL["grid"], hull_reach=0.0))), tmp_path)
    room = {"hull_reach": 0.2, "hull_frames": 6, "hull_init_clearance": 0.0}
    grown = TemplateStage(data, load_settings("quick", dict(
        SMALL, steps=1, grid=dict(SMALL["grid"], hull_init=False, **room))), tmp_path)
    started = TemplateStage(data, load_settings("quick", dict(
        SMALL, steps=1, grid=dict(SMALL["grid"], hull_init=True, hull_init_room=0.0, **room))),
        tmp_path)
    # With the default gate, a tight outfit (shirt and shorts) starts from the band: its hull
    # reaches beyond the band by a sliver only.
    gated = TemplateStage(data, load_settings("quick", dict(
        SMALL, steps=1, grid=dict(SMALL["grid"], hull_init=True, hull_frames=6))), tmp_path)
    assert gated.grid_stats["started_inside"] == 0 and gated.loose_share < 0.01
    # Masks that stand 10 px (about 25 cm at 80 px) beyond the figure, as a wide skirt would,
    # open the gate.
    wide = stage_input(small_sequence)
    targets = wide.targets(SMALL["resolution"])
    wider = torch.nn.functional.max_pool2d(targets.person_u8[:, None].float(), 21, 1, 10)
    wide._targets = (SMALL["resolution"], dataclasses.replace(
        targets, person_u8=wider[:, 0].to(targets.person_u8.dtype)))
    loose = TemplateStage(wide, load_settings("quick", dict(
        SMALL, steps=1, grid=dict(SMALL["grid"], hull_init=True, hull_frames=6))), tmp_path)
    assert loose.loose_share > 0.1 and loose.grid_stats["started_inside"] > 0
    assert plain.grid_stats["hull_vertices"] == 0 and plain.grid_stats["started_inside"] == 0
    assert grown.grid_stats["tet_vertices"] > plain.grid_stats["tet_vertices"]
    assert started.grid_stats["started_inside"] > 0
    assert started._view_coverage() > 270
    assert int((grown.grid.sdf > SMALL["grid"]["margin"] + 2 * SMALL["grid"]["cell"]).sum()) \
        == grown.grid_stats["hull_vertices"] > 0
    # The hull holds the body (inside the person masks in every frame) and not the points
    # 25 cm above the head (outside the person in every view).
    canon, _ = grown.body.canonical(grown.refiner.shape())
    verts = canon.detach().numpy()
    idx, w = sparse_skin_weights(grown.body.skinning_weights().detach(), 8)
    on_body = grown._in_hull(verts[::20], verts, idx, w)
    top = verts[verts[:, 2] > verts[:, 2].max() - 0.05]
    above = grown._in_hull(top + np.array([0.0, 0.0, 0.25], np.float32), verts, idx, w)
    assert on_body.mean() > 0.95 and not above.any(), (on_body.mean(), above.mean())
    # The start only fills what the masks hold: a filled vertex is outside the body model.
    filled = (started.grid.sdf < 0) & (torch.as_tensor(
        started.body_sdf(started.grid.verts.numpy())) > 0)
    assert int(filled.sum()) == started.grid_stats["started_inside"]


def test_long_clip_template_frames_then_motion_steps_over_every_frame(small_sequence):
    """With template_frames the template steps draw only from that many diverse frames; the
    motion steps then draw every frame equally often, leave the field as it was and move
    the motion of the frames the template never saw, towards their masks."""
    settings = load_settings("quick", dict(SMALL, steps=40, template_frames=3,
                                           motion_steps=24))
    stage = TemplateStage(stage_input(small_sequence), settings)
    chosen = stage.template_frames.tolist()
    assert len(chosen) == 3 and chosen == sorted(set(chosen)) and stage.total_steps == 64
    drawn = []
    render = stage._render

    def recording(surf, posed, frames):
        drawn.append(frames.tolist())
        return render(surf, posed, frames)

    stage._render = recording
    unseen = torch.tensor([f for f in range(6) if f not in chosen])

    @torch.no_grad()
    def mask_error(frames):
        surf = stage.field.surface()
        posed = linear_blend_skinning(surf.verts, surf.skin_w,
                                      stage.refiner.bone_transforms(frames), surf.skin_idx)
        images = render(surf, posed, frames)
        return float(((images["silhouette"] - stage.targets.batch(frames)["person"]) ** 2)
                     .mean())

    for i in range(40):
        stage.step(i)
    assert {f for step in drawn for f in step} <= set(chosen)
    sdf = stage.field.sdf.detach().clone()
    residual = stage.refiner.rotation_residual(unseen).detach().clone()
    before = mask_error(unseen)
    drawn.clear()
    for i in range(40, 64):
        losses = stage.step(i)
    assert "eikonal" not in losses and "mask" in losses
    assert np.bincount(np.ravel(drawn), minlength=6).tolist() == [8] * 6
    torch.testing.assert_close(stage.field.sdf.detach(), sdf)
    assert float((stage.refiner.rotation_residual(unseen).detach() - residual).abs().max()) > 1e-3
    assert mask_error(unseen) < 0.9 * before, (mask_error(unseen), before)


def test_face_views_count_the_frames_that_see_a_face_on_the_person(small_sequence):
    """A face turned away from the camera in every frame is never seen (on a closed surface
    something nearer covers it); most of a turning figure is seen; off the person masks
    nothing is."""
    stage = TemplateStage(stage_input(small_sequence), load_settings("quick", dict(SMALL,
                                                                                   steps=1)))
    surf = stage.field.surface()
    faces = surf.faces
    counts = stage._face_views(surf, faces)
    frames = torch.arange(stage.targets.frames)
    posed = linear_blend_skinning(surf.verts, surf.skin_w, stage.refiner.bone_transforms(frames),
                                  surf.skin_idx).detach()
    a, b, c = (posed[:, faces[:, k]] for k in range(3))
    normal = torch.linalg.cross(b - a, c - a)
    centre = torch.linalg.inv(stage.targets.camera.world_to_camera)[:, None, :3, 3]
    facing = ((centre - a) * normal).sum(-1) > 0  # (N, F): front-facing in that frame
    assert counts.shape == (len(faces),) and counts.max() <= stage.targets.frames
    assert (counts[~facing.any(0).numpy()] == 0).all()
    assert (counts <= facing.sum(0).numpy()).all()
    # At 80 px most faces are smaller than a pixel; grown by two rings the seen faces cover
    # most of the figure.
    area = torch.linalg.cross(b[0] - a[0], c[0] - a[0]).norm(dim=-1).numpy()
    seen = grow_faces(faces.numpy(), counts > 0, 2)
    assert area[seen].sum() > 0.7 * area.sum(), area[seen].sum() / area.sum()
    stage.targets = dataclasses.replace(stage.targets,
                                        person_u8=torch.zeros_like(stage.targets.person_u8))
    assert not stage._face_views(surf, faces).any()


def test_skin_term_brings_an_inflated_template_back_to_the_body_model(small_sequence):
    """The template started 1 cm outside the body everywhere and labelled body (the hmSDF
    starts at 0, neither side, and the term holds only the body side); with the skin term
    the only loss, it returns towards the body model's surface; with it off, the same
    steps leave the field alone."""
    off = {name: 0.0 for name in ("mask", "rgb", "normal", "hmsdf", "eikonal", "hole_opening",
                                  "hole_regularization", "pose_prior")}

    def skin_gap(weight):
        settings = load_settings("quick", dict(SMALL, steps=30, seed=0,
                                               weights=dict(off, skin=weight)))
        stage = TemplateStage(stage_input(small_sequence), settings)
        with torch.no_grad():
            stage.field.sdf -= 0.01
            stage.field.hmsdf.fill_(-0.1)

        def gap():
            surf = stage.field.surface()
            body = (surf.hm < 0).numpy()
            return float(np.median(np.abs(stage.body_sdf(surf.verts.detach().numpy()[body]))))

        before = gap()
        for i in range(30):
            losses = stage.step(i)
        return before, gap(), losses

    before, after, losses = skin_gap(1.0)
    assert losses["skin"] > 0
    assert before > 0.008 and after < 0.5 * before, (before, after)
    before, after, losses = skin_gap(0.0)
    assert "skin" not in losses and after == pytest.approx(before, abs=1e-6)


def test_flow_term_pulls_the_motion_towards_the_video_and_is_off_by_default(small_sequence):
    """With only `weights.flow` on, steps lower the flow term over every frame pair at once
    (its gradient reaches the motion residuals and the field through both frames'
    projections); the quick profile computes no flow."""
    assert TemplateStage(stage_input(small_sequence),
                         load_settings("quick", dict(SMALL, steps=2))).flows is None
    off = {name: 0.0 for name in ("mask", "rgb", "normal", "hmsdf", "eikonal", "hole_opening",
                                  "hole_regularization", "pose_prior")}
    stage = TemplateStage(stage_input(small_sequence),
                          load_settings("quick", dict(SMALL, steps=30, seed=0,
                                                      weights=dict(off, flow=1.0))))
    every = torch.arange(stage.targets.frames)

    def flow_term():
        with torch.no_grad():
            surf = stage.field.surface()
            posed = linear_blend_skinning(surf.verts, surf.skin_w,
                                          stage.refiner.bone_transforms(every), surf.skin_idx)
            frags = stage._render(surf, posed, every)["frags"]
            return float(stage._flow_loss(surf, posed, frags, every))

    before = flow_term()
    assert before > 0
    for i in range(30):
        assert "flow" in stage.step(i)
    assert flow_term() < 0.95 * before
