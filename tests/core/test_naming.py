"""Blender-style unique names."""

from d3human_addon.core.naming import unique_name


def test_unique_name_numbers_a_taken_name_from_001():
    assert unique_name("toe", set()) == "toe"
    assert unique_name("toe", {"toe"}) == "toe.001"
    assert unique_name("toe", ["toe", "toe.001", "toe.003"]) == "toe.002"
    assert unique_name("toe.001", {"toe.001"}) == "toe.001.001"
