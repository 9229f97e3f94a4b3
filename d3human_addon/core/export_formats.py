"""The file formats a built reconstruction exports to, one row each, engine presets included.

`d3human export --format` and the add-on's Export menu both list EXPORT_FORMATS; the
writers are Blender's own exporters, in `scene/export.py` (its WRITERS has one per row).
Plain data that imports nothing heavy, so the command line lists the formats without bpy
and the Blender side reads them at module import time.
"""

from __future__ import annotations

from dataclasses import dataclass

# Bone influences per vertex a preset may keep (engines skin with 4 or 8 per vertex).
INFLUENCE_CHOICES = (4, 8)


@dataclass(frozen=True)
class EnginePreset:
    """What an engine preset fixes on top of its file format (docs/conventions.md, "Engine
    exports").

    forward, up: the file axes Blender's +Y and +Z become, in the words of Blender's
        exporters (the avatar faces Blender's -Y, so it faces the file's -forward).
    units: the file's length unit, "m" or "cm"; one Blender unit is one metre in a d3human
        scene whatever the scene's unit settings say.
    max_influences: bone weights kept per vertex unless the export asks otherwise (one of
        INFLUENCE_CHOICES): the largest, renormalised to sum to 1.
    """

    forward: str
    up: str
    units: str
    max_influences: int


@dataclass(frozen=True)
class ExportFormat:
    """name: the `--format` value (lower case; the operator's enum id is its upper case).
    label, description: what the menu shows.  extension: the file suffix, with its dot.
    baked: True when the file holds per-frame geometry of the meshes over the scene's frame
    range (no rig), False when it holds the armature, the skinned meshes and the animation.
    preset: None for a plain row (the exporter's own defaults); else the engine preset,
    written from temporary copies of the meshes (transforms applied, influences limited).
    """

    name: str
    label: str
    description: str
    extension: str
    baked: bool
    preset: EnginePreset | None = None


EXPORT_FORMATS: dict[str, ExportFormat] = {fmt.name: fmt for fmt in (
    ExportFormat("glb", "glTF Binary (.glb)", "Rig, animation and textures in one file",
                 ".glb", baked=False),
    ExportFormat("fbx", "FBX (.fbx)", "Rig and animation, textures embedded", ".fbx",
                 baked=False),
    ExportFormat("abc", "Alembic (.abc)",
                 "Baked per-frame geometry, e.g. after a cloth simulation", ".abc", baked=True),
    ExportFormat("unity_fbx", "Unity FBX (.fbx)",
                 "FBX for Unity: Y up, metres (imported at scale 1), 4 bone weights per vertex",
                 ".fbx", baked=False,
                 preset=EnginePreset(forward="-Z", up="Y", units="m", max_influences=4)),
    ExportFormat("unreal_fbx", "Unreal FBX (.fbx)",
                 "FBX for Unreal Engine: Z up, centimetres, 8 bone weights per vertex",
                 ".fbx", baked=False,
                 preset=EnginePreset(forward="Y", up="Z", units="cm", max_influences=8)),
    ExportFormat("gltf_yup", "glTF (Y-up) (.glb)",
                 "glTF binary for engines that read glTF: Y up, metres, 4 bone weights per "
                 "vertex", ".glb", baked=False,
                 preset=EnginePreset(forward="-Z", up="Y", units="m", max_influences=4)),
)}


def writer_of(fmt: ExportFormat) -> str:
    """The Blender exporter a row goes through: "gltf", "fbx" or "alembic"."""
    return {".glb": "gltf", ".fbx": "fbx", ".abc": "alembic"}[fmt.extension]


def influence_limit(fmt: ExportFormat, requested: int | None, path) -> int | None:
    """The bone weights per vertex an export of `fmt` to `path` keeps: `requested`, or the
    preset's own when None; None for a plain row (the exporter's defaults).

    Raises InputError, naming `path`, when a plain row is asked for a limit or the count
    is not one of INFLUENCE_CHOICES.
    """
    from .errors import InputError

    if fmt.preset is None:
        if requested is None:
            return None
        presets = ", ".join(f.name for f in EXPORT_FORMATS.values() if f.preset)
        raise InputError(f"{path}: a bone influence limit is for the engine presets "
                         f"({presets}); {fmt.name} writes the exporter's defaults")
    if requested is None:
        return fmt.preset.max_influences
    if requested not in INFLUENCE_CHOICES:
        raise InputError(f"{path}: {requested} bone weights per vertex; engines take "
                         f"{' or '.join(map(str, INFLUENCE_CHOICES))}")
    return requested
