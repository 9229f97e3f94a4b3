"""Profiles load into frozen dataclasses; typos and bad values are ConfigErrors."""

import dataclasses

import pytest

from d3human_addon.core.errors import ConfigError
from d3human_addon.core.config import merge_overrides, parse_override
from d3human_addon.core.recon.template.settings import load_settings, profile_descriptions


def test_every_profile_loads_and_is_frozen():
    assert list(profile_descriptions()) == ["quick", "standard", "high"]
    quick, standard = load_settings("quick"), load_settings("standard")
    assert quick.profile == "quick" and quick.grid.cell == 0.02 and quick.frames_per_step == 3
    # A profile overrides only some keys; the rest come from [defaults].
    assert standard.grid.cell < quick.grid.cell and standard.weights == quick.weights
    with pytest.raises(dataclasses.FrozenInstanceError):
        quick.steps = 5
    assert quick.to_dict()["grid"]["margin"] == quick.grid.margin


def test_overrides_are_typed_and_nested():
    s = load_settings("quick", merge_overrides(["steps=12", "grid.cell=0.03",
                                                "refine.shape=true", "weights.mask=50"]))
    assert (s.steps, s.grid.cell, s.refine.shape, s.weights.mask) == (12, 0.03, True, 50.0)
    assert parse_override("refine.anny_bones=['head']") == {"refine": {"anny_bones": ["head"]}}


@pytest.mark.parametrize("overrides, message", [
    ({"stepz": 3}, "unknown setting"),
    ({"grid": {"cel": 0.1}}, "unknown setting"),
    ({"steps": "many"}, "must be a int"),
    ({"refine": {"anny_bones": "head"}}, "list of strings"),
    ({"grid": {"margin": 0.001}}, "two cells"),
    ({"weights": {"mask": -1.0}}, "non-negative"),
])
def test_bad_settings_are_config_errors(overrides, message):
    with pytest.raises(ConfigError, match=message):
        load_settings("quick", overrides)


def test_unknown_profile_lists_the_known_ones():
    with pytest.raises(ConfigError, match="quick"):
        load_settings("fastest")


def test_the_profile_file_is_the_one_source_of_every_value(tmp_path):
    """The dataclasses hold no defaults of their own: a key missing from the file's
    [defaults] is an error naming it, not a silently different value."""
    from d3human_addon.core.recon.template.settings import PROFILES_PATH

    text = PROFILES_PATH.read_text()
    assert "\nmax_offset = 0.2" in text
    broken = tmp_path / "profiles.toml"
    broken.write_text(text.replace("\nmax_offset = 0.2", "\n"))
    with pytest.raises(ConfigError, match="grid.max_offset is missing"):
        load_settings("quick", path=broken)
    # The panel's profile menu and its descriptions come from the same file.
    assert all(profile_descriptions().values())
