"""Shared fixtures of the prepare tests: one small synthetic clip, prepared once.

The clip comes from `d3human synth` (Cycles through bpy, in a child process so that bpy
and MediaPipe never share an interpreter); prepare sees only its video.mp4, the ground
truth is read only to score.
"""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.helpers import ROOT

CLIP_FRAMES = 8
CLIP_RESOLUTION = 256


def _mediapipe_or_skip():
    from d3human_addon.core.errors import ConfigError
    from d3human_addon.core.prepare.mediapipe_runtime import load_solutions

    try:
        load_solutions()
    except ConfigError as exc:
        pytest.skip(f"MediaPipe unavailable: {exc}")


@pytest.fixture(scope="session")
def mediapipe_ready():
    _mediapipe_or_skip()


@pytest.fixture(scope="session")
def synth_clip(tmp_path_factory):
    """A CLIP_FRAMES-frame tshirt-shorts turn at CLIP_RESOLUTION px (folder with video.mp4)."""
    pytest.importorskip("bpy")
    folder = tmp_path_factory.mktemp("prepare_clip") / "seq"
    cmd = [sys.executable, "-m", "d3human_addon.cli", "synth", str(folder), "--frames",
           str(CLIP_FRAMES), "--resolution", str(CLIP_RESOLUTION), "--samples", "16",
           "--garment", "tshirt-shorts", "--motion", "turn", "--seed", "0"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return folder


@pytest.fixture(scope="session")
def prepared(synth_clip, mediapipe_ready, tmp_path_factory):
    """(sequence folder, report, seconds) of prepare on the clip's video only."""
    from d3human_addon.core.prepare import prepare_sequence

    out = tmp_path_factory.mktemp("prepare_out") / "seq"
    start = time.perf_counter()
    report = prepare_sequence(synth_clip / "video.mp4", out)
    return out, report, time.perf_counter() - start
