"""Bad input to `prepare`: each case a clear InputError, and nothing left on disk."""

import threading

import cv2
import numpy as np
import pytest

from d3human_addon.core.errors import ConfigError, InputError
from d3human_addon.core.prepare import FitSettings, PrepareSettings, prepare_sequence
from d3human_addon.core.tasks import Cancelled


def _write_video(path, frames, fps=30):
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def _nothing_left(parent, name="seq"):
    return not (parent / name).exists() and not [p for p in parent.iterdir()
                                                 if p.name.startswith(f".{name}.")]


def test_corrupt_file(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 255, 4000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="cannot open"):
        prepare_sequence(bad, tmp_path / "seq")
    assert _nothing_left(tmp_path)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        prepare_sequence(tmp_path / "nope.mp4", tmp_path / "seq")
    assert _nothing_left(tmp_path)


def test_no_person(tmp_path, mediapipe_ready):
    rng = np.random.default_rng(1)
    frames = [np.clip(150 + rng.normal(0, 3, (128, 128, 3)), 0, 255).astype(np.uint8)
              for _ in range(6)]
    video = _write_video(tmp_path / "empty.mp4", frames)
    with pytest.raises(InputError, match="no person found"):
        prepare_sequence(video, tmp_path / "seq")
    assert _nothing_left(tmp_path)


def _leaving_video(clip, path, frames=10):
    """The clip's person walks out to the right from frame 4 on (30 px per frame)."""
    out = []
    for i in range(frames):
        image = cv2.imread(str(clip / "images" / f"{i % 8:06d}.png"))
        shift = max(0, i - 3) * 40
        background = tuple(int(v) for v in image[0, 0])
        out.append(cv2.warpAffine(image, np.float32([[1, 0, shift], [0, 1, 0]]),
                                  image.shape[1::-1], borderValue=background))
    return _write_video(path, out)


def test_person_leaving_the_view(tmp_path, synth_clip, mediapipe_ready):
    video = _leaving_video(synth_clip, tmp_path / "leaving.mp4")
    with pytest.raises(InputError, match="leaves the view|cut off"):
        prepare_sequence(video, tmp_path / "seq")
    assert _nothing_left(tmp_path)
    # With --drop-flagged the frames the person is in make a valid, shorter sequence.
    quick = FitSettings(pose_steps=120, silhouette_steps=10)
    report = prepare_sequence(video, tmp_path / "seq", PrepareSettings(
        drop_flagged=True, previews=False, fit=quick))
    summary = report["summary"]
    assert 2 <= summary["frames_out"] < summary["frames_in"] == 10
    assert set(summary["dropped_source_frames"]) >= {8, 9}
    from d3human_addon.core.io.sequence import validate
    assert validate(tmp_path / "seq").ok


def test_existing_output_is_refused(tmp_path):
    (tmp_path / "seq").mkdir()
    with pytest.raises(InputError, match="already exists"):
        prepare_sequence(tmp_path / "x.mp4", tmp_path / "seq")


def test_bad_settings():
    with pytest.raises(ConfigError):
        PrepareSettings(fov_deg=0).check()
    with pytest.raises(ConfigError):
        PrepareSettings(frames=(5, 2, 1)).check()


def test_cancel_leaves_nothing(tmp_path, synth_clip, mediapipe_ready):
    stop = threading.Event()
    stages = []

    def progress(stage, step, total, fraction, message):
        stages.append(stage)
        assert 0.0 <= fraction <= 1.0
        if stage == "fit":
            stop.set()

    with pytest.raises(Cancelled):
        prepare_sequence(synth_clip / "video.mp4", tmp_path / "seq", progress=progress,
                         cancel=stop)
    assert _nothing_left(tmp_path)
    assert stages[:2] == ["frames", "detect"]


def test_prepare_job_reports_progress_and_cancels_like_a_reconstruction(tmp_path, synth_clip,
                                                                         mediapipe_ready):
    """The add-on's view of prepare: monotone progress events out of 1000, then
    "cancelled" when cancelled in the background, and nothing left behind."""
    import time

    from d3human_addon.core.prepare.job import PrepareJob

    job = PrepareJob(synth_clip / "video.mp4", tmp_path / "seq").start()
    events, deadline = [], time.monotonic() + 300
    while time.monotonic() < deadline and not any(e.kind == "progress" and e.step > 200
                                                  for e in events):
        time.sleep(0.05)
        events += job.drain()
    job.cancel()
    assert job.wait(120)
    events += job.drain()
    steps = [e.step for e in events if e.kind == "progress"]
    assert events[0].kind == "started" and events[-1].kind == "cancelled"
    assert steps == sorted(steps) and all(e.total == 1000 for e in events
                                          if e.kind == "progress")
    assert isinstance(job.error, Cancelled)
    assert _nothing_left(tmp_path)
