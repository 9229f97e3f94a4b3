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


def request(sequence, out, **fields):
    """A CPU ReconstructRequest (tests run where CUDA may exist but is not wanted)."""
    from d3human_addon.core.recon.request import ReconstructRequest

    return ReconstructRequest(sequence=sequence, out=out, **dict({"device": "cpu"}, **fields))


def stage_input(sequence):
    """The SequenceInput a stage takes, for a validated sequence folder, on the CPU."""
    import torch

    from d3human_addon.core.io.sequence import load_sequence
    from d3human_addon.core.recon.shared.targets import SequenceInput

    return SequenceInput(load_sequence(sequence), torch.device("cpu"))
