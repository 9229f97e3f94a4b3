"""Prepare from Video in the Input panel: a raw clip becomes a valid sequence folder, through
the same job poller as the reconstruction; bad input becomes a clear error."""

import bpy
import cv2
import numpy as np
import pytest


@pytest.fixture(scope="module")
def mediapipe_ready():
    from d3human_addon.core.errors import ConfigError
    from d3human_addon.core.prepare.mediapipe_runtime import load_solutions

    try:
        load_solutions()
    except ConfigError as exc:
        pytest.skip(f"MediaPipe unavailable: {exc}")


@pytest.fixture(scope="module")
def clip(mediapipe_ready, tmp_path_factory):
    from d3human_addon import cli

    folder = tmp_path_factory.mktemp("clip") / "synth"
    assert cli.main(["synth", str(folder), "--frames", "6", "--resolution", "256",
                     "--samples", "4"]) == 0
    return folder / "video.mp4"


def test_prepare_operator_makes_a_valid_sequence(addon_module, clip, tmp_path):
    import json

    settings = bpy.context.scene.d3human
    settings.sequence_dir = str(tmp_path / "prepared")
    assert bpy.ops.d3human.prepare_video(filepath=str(clip), fov=45.0) == {'FINISHED'}
    assert settings.job_status.startswith("done: 6 frames"), settings.job_status
    assert settings.job_step == settings.job_total == 1000
    assert settings.sequence_valid, settings.validation_report
    report = json.loads((tmp_path / "prepared" / "prepare_report.json").read_text())
    assert report["summary"]["frames_out"] == 6


def test_prepare_operator_reports_a_video_without_a_person(addon_module, mediapipe_ready,
                                                           tmp_path):
    video = tmp_path / "empty.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (128, 96))
    for i in range(6):
        writer.write(np.full((96, 128, 3), 30 + 20 * i, np.uint8))
    writer.release()
    settings = bpy.context.scene.d3human
    settings.sequence_dir = str(tmp_path / "prepared")
    # In background mode an operator's error report is raised by bpy.ops.
    with pytest.raises(RuntimeError, match="no person found"):
        bpy.ops.d3human.prepare_video(filepath=str(video))
    assert settings.job_status == "error" and "person" in settings.job_error, settings.job_error
    assert not (tmp_path / "prepared").exists()
