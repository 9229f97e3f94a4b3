"""The rig table: what `build-blend --rig` and the panel's Rig menu offer, read light."""

import pytest

from d3human_addon import cli
from d3human_addon.core.errors import InputError
from d3human_addon.core.rig_kinds import DEFAULT_RIG, RIG_KINDS, rig_kind
from tests.helpers import run_python


def test_the_rigs_and_the_default():
    assert list(RIG_KINDS) == ["body", "mixamo", "unreal", "rigify"]
    assert DEFAULT_RIG == "body" and rig_kind("unreal").label == "Unreal Names"
    parser, _ = cli.build_parser()
    args = parser.parse_args(["build-blend", "result", "--out", "x.blend"])
    assert args.rig == DEFAULT_RIG
    assert parser.parse_args(["build-blend", "r", "--out", "x.blend", "--rig",
                              "rigify"]).rig == "rigify"


def test_an_unknown_rig_lists_the_choices():
    with pytest.raises(InputError) as err:
        rig_kind("Mixamo")
    assert str(err.value) == "unknown rig 'Mixamo'; choose one of body, mixamo, unreal, rigify"


def test_the_table_imports_nothing_heavy():
    result = run_python("""
        import sys
        import d3human_addon.core.rig_kinds
        import d3human_addon.commands.build_blend
        heavy = [m for m in ("numpy", "torch", "bpy") if m in sys.modules]
        assert not heavy, heavy
        print("ok")
    """)
    assert result.returncode == 0, result.stderr
    assert "ok" in result.stdout
