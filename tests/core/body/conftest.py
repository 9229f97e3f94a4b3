"""Shared fixtures of the body tests: one anny instance per module (cached per process)."""

import pytest

from d3human_addon.core.body import load_body_model


@pytest.fixture(scope="module")
def anny_body():
    return load_body_model("anny")
