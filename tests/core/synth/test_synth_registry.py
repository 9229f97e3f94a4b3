"""The garment registry and the two plain-data tables drive the command line; they stay
light enough to read before numpy, torch or bpy load."""

import pytest

from d3human_addon import cli
from d3human_addon.core.export_formats import EXPORT_FORMATS
from d3human_addon.core.garment_kinds import GARMENT_KINDS
from d3human_addon.core.synth.registry import GARMENTS, SynthPiece
from tests.helpers import run_python


def choices(command: str, option: str) -> tuple:
    parser, _ = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return tuple(next(a for a in sub._actions if option in a.option_strings).choices)


def test_cli_choices_are_the_registries():
    assert choices("synth", "--garment") == tuple(GARMENTS)
    assert choices("export", "--format") == tuple(EXPORT_FORMATS)


def test_every_synthetic_piece_names_a_cloth_kind():
    kinds = {piece.cloth_kind for garment in GARMENTS.values() for piece in garment.pieces}
    assert kinds <= set(GARMENT_KINDS)
    shape = GARMENTS["dress"].pieces[0].shape
    with pytest.raises(ValueError, match="cloth kind 'tshirt'"):
        SynthPiece("cape", shape, "tshirt", "checker", 10.0)


def test_tables_import_nothing_heavy():
    code = """
        import sys
        import d3human_addon.core.export_formats, d3human_addon.core.garment_kinds
        import d3human_addon.core.synth.registry
        from d3human_addon import cli
        cli.build_parser()
        heavy = [m for m in ("numpy", "torch", "bpy") if m in sys.modules]
        assert not heavy, heavy
        print("ok")
    """
    result = run_python(code)
    assert result.returncode == 0, result.stderr
    assert "ok" in result.stdout
