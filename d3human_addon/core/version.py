"""The version of d3human, read from the add-on's manifest: Blender needs it there as a
literal, so that file is the one source (pyproject.toml reads it through this module)."""

import tomllib
from pathlib import Path

MANIFEST = Path(__file__).resolve().parents[1] / "blender_manifest.toml"

with open(MANIFEST, "rb") as _fh:
    __version__: str = tomllib.load(_fh)["version"]
