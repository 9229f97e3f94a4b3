"""A tiny synthetic sequence, rendered once per test session (Cycles through bpy)."""

import shutil

import pytest

from d3human_addon.cli import main as cli_main

# CI-sized reconstruction: coarse grid, small images, few steps (the quick profile's
# structure, sized to run in well under a minute on two cores).
SMALL = {"resolution": 80, "frames_per_step": 2,
         "grid": {"cell": 0.03, "margin": 0.09}}


@pytest.fixture(scope="session")
def small_sequence(tmp_path_factory):
    """6 frames of tshirt-shorts at 80 px, default (noisy) motion, with ground truth."""
    pytest.importorskip("bpy")
    folder = tmp_path_factory.mktemp("recon") / "seq"
    code = cli_main(["synth", str(folder), "--garment", "tshirt-shorts", "--frames", "6",
                     "--resolution", "80", "--samples", "4", "--motion", "turn"])
    assert code == 0
    return folder


@pytest.fixture
def sequence_copy(small_sequence, tmp_path):
    """A private copy a test may break."""
    target = tmp_path / "seq"
    shutil.copytree(small_sequence, target)
    return target
