"""The file formats a built reconstruction exports to, one row each.

`d3human export --format` and the add-on's Export menu both list EXPORT_FORMATS; the
writers are Blender's own exporters, in `scene/export.py` (its WRITERS has one per row).
Plain data that imports nothing heavy, so the command line lists the formats without bpy
and the Blender side reads them at module import time.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ExportFormat:
    """name: the `--format` value (lower case; the operator's enum id is its upper case).
    label, description: what the menu shows.  extension: the file suffix, with its dot.
    baked: True when the file holds per-frame geometry of the meshes over the scene's frame
    range (no rig), False when it holds the armature, the skinned meshes and the animation.
    """

    name: str
    label: str
    description: str
    extension: str
    baked: bool


EXPORT_FORMATS: dict[str, ExportFormat] = {fmt.name: fmt for fmt in (
    ExportFormat("glb", "glTF Binary (.glb)", "Rig, animation and textures in one file",
                 ".glb", baked=False),
    ExportFormat("fbx", "FBX (.fbx)", "Rig and animation, textures embedded", ".fbx",
                 baked=False),
    ExportFormat("abc", "Alembic (.abc)",
                 "Baked per-frame geometry, e.g. after a cloth simulation", ".abc", baked=True),
)}
