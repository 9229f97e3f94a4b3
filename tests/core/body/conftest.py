"""Shared fixtures of the body tests: one anny instance per module (cached per process)."""

import copy

import pytest
import torch

from d3human_addon.core.body import load_body_model


@pytest.fixture(scope="module")
def anny_body():
    return load_body_model("anny")


@pytest.fixture(scope="module")
def anny64(anny_body):
    """anny's own model in float64: an independent forward (its own kinematics and LBS)."""
    return copy.deepcopy(anny_body._anny).to(torch.float64)
