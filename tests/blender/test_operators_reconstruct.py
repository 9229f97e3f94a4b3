"""Input and reconstruct operators: validation in the panel, a responsive poller, cancel."""

import sys
import time

import bpy
import cv2
import numpy as np

from d3human_addon.core.recon.job import Job


class SlowStage:
    """A real, tiny optimization whose steps take a while, standing in for the real
    reconstruction only where that would be too slow for the poller test."""

    name = "slow"
    total_steps = 200

    def __init__(self):
        import torch

        self.x = torch.zeros(3, requires_grad=True)
        self.optimizer = torch.optim.SGD([self.x], lr=0.1)

    def step(self, index):
        time.sleep(0.02)
        loss = ((self.x - 1) ** 2).sum()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return {"fit": loss.item()}

    def reduce_learning_rate(self, factor):
        pass

    def state_dict(self):
        return {"x": self.x.detach().clone()}

    def load_state_dict(self, state):
        self.x.data.copy_(state["x"])

    def finish(self, result_dir, emit):
        pass


def test_validate_operator_lists_problems(addon_module, tmp_path):
    settings = bpy.context.scene.d3human
    settings.sequence_dir = str(tmp_path / "missing")
    assert bpy.ops.d3human.validate_sequence() == {'FINISHED'}
    assert not settings.sequence_valid
    assert "missing" in settings.validation_report
    assert not bpy.ops.d3human.reconstruct.poll()


def test_import_video_operator_creates_the_sequence(addon_module, tmp_path):
    video = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (64, 48))
    for i in range(6):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    settings = bpy.context.scene.d3human
    settings.sequence_dir = str(tmp_path / "seq")
    assert bpy.ops.d3human.import_video(filepath=str(video), frames="0:6:2") == {'FINISHED'}
    assert sorted(p.name for p in (tmp_path / "seq" / "images").iterdir()) == [
        "000000.png", "000001.png", "000002.png"]
    assert not settings.sequence_valid  # no masks or motion yet: listed in the report
    assert "masks" in settings.validation_report


def test_poller_returns_quickly_while_the_job_runs_and_cancel_stops_it(addon_module,
                                                                       tmp_path):
    # The installed extension's own module, the one its operators use.
    reconstruct = sys.modules[addon_module + ".operators.reconstruct"]
    settings = bpy.context.scene.d3human
    job = Job(tmp_path / "result", [("slow", SlowStage)], checkpoint_every=50)
    reconstruct.start_job(job, synchronous=False)
    assert settings.job_running
    steps, slowest = [], 0.0
    deadline = time.time() + 20
    while (len(steps) < 5 or steps[-1] == 0) and time.time() < deadline:
        time.sleep(0.05)
        started = time.perf_counter()
        assert reconstruct.poll_job() == reconstruct.POLL_INTERVAL_S
        slowest = max(slowest, time.perf_counter() - started)
        steps.append(settings.job_step)
    assert slowest < 0.05
    assert steps == sorted(steps) and steps[-1] > 0
    assert 0 < settings.job_step < SlowStage.total_steps
    assert bpy.ops.d3human.cancel_reconstruction() == {'FINISHED'}
    assert job.wait(5)
    assert reconstruct.poll_job() is None
    assert not settings.job_running
    assert settings.job_status.startswith("cancelled")
    assert (tmp_path / "result" / "checkpoint_slow.pt").exists()


def test_reconstruct_operator_runs_a_real_job_in_background_mode(addon_module, clean_scene,
                                                                  tmp_path):
    """Both stages, CI-sized, through the panel's settings; then the scene is built from it."""
    import json

    from d3human_addon import cli

    seq, result = tmp_path / "seq", tmp_path / "result"
    assert cli.main(["synth", str(seq), "--frames", "4", "--resolution", "64",
                     "--samples", "4"]) == 0
    settings = bpy.context.scene.d3human
    settings.sequence_dir, settings.result_dir = str(seq), str(result)
    settings.device, settings.stages = "cpu", {"template", "detail"}
    settings.template_steps = settings.detail_steps = settings.resolution = 0
    settings.grid_cell = 0.0
    settings.overrides = ("steps=12 resolution=64 frames_per_step=2 grid.cell=0.03 "
                          "grid.margin=0.09 extract.previews=1 detail.steps=3")
    assert bpy.ops.d3human.validate_sequence() == {'FINISHED'} and settings.sequence_valid
    assert bpy.app.background
    assert bpy.ops.d3human.reconstruct() == {'FINISHED'}   # synchronous under -b
    assert settings.job_status == "done" and not settings.job_running, settings.job_error
    assert settings.job_step == settings.job_total == 3    # the last stage's steps
    report = json.loads((result / "result.json").read_text())
    assert report["config"]["template"]["steps"] == 12
    assert report["timings"]["detail"]["steps"] == 3
    assert (result / "detail.npz").is_file()
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    kinds = sorted(obj.type for obj in bpy.data.objects)
    assert "ARMATURE" in kinds and kinds.count("MESH") >= 2
