"""Per-scene settings, stored on the scene so a saved .blend remembers them."""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, StringProperty)

from .core.rig_kinds import DEFAULT_RIG, RIG_KINDS


def _profile_items() -> list[tuple[str, str, str]]:
    """The profiles of the settings file (no torch needed to read it)."""
    from .core.recon.template.settings import profile_descriptions

    return [(name, name.title(), text) for name, text in profile_descriptions().items()]


class D3HumanBonePair(bpy.types.PropertyGroup):
    """One row of the bone map: a BVH joint and the body bone it drives."""

    source: StringProperty(name="BVH Joint", description="A joint of the BVH file (a "
                           "'prefix:' such as Mixamo's 'mixamorig:' may be left out)")
    target: StringProperty(name="Body Bone", description="The body model's bone this "
                           "joint drives; empty: none")


class D3HumanSceneSettings(bpy.types.PropertyGroup):
    sequence_dir: StringProperty(
        name="Sequence",
        description="Sequence folder (images, masks, camera, motion) to reconstruct",
        subtype='DIR_PATH', default="")
    result_dir: StringProperty(
        name="Result", description="Result folder written by the reconstruction",
        subtype='DIR_PATH', default="")
    profile: EnumProperty(name="Profile", items=_profile_items(), default="quick")
    stages: EnumProperty(
        name="Stages", options={'ENUM_FLAG'}, default={"template", "detail"},
        description="Which stages to run",
        items=[("template", "Template", "Stage 1: the clothing and body templates, skinning "
                "and the refined motion"),
               ("detail", "Detail", "Stage 2: per-frame detail (wrinkles, swing) on the "
                "templates; needs stage 1 done or selected")])
    device: EnumProperty(
        name="Device", description="Where this reconstruction runs",
        items=[("PREFERENCES", "Preferences", "The device chosen in the add-on preferences"),
               ("auto", "Auto", "CUDA when available, else CPU"),
               ("cpu", "CPU", "Always the CPU"),
               ("cuda", "CUDA", "An NVIDIA GPU (fails clearly when none is available)")],
        default="PREFERENCES")
    template_steps: IntProperty(
        name="Template Steps", default=0, min=0, soft_max=5000,
        description="Optimisation steps of stage 1 (0: the profile's)")
    detail_steps: IntProperty(
        name="Detail Steps", default=0, min=0, soft_max=5000,
        description="Optimisation steps of stage 2 (0: the profile's)")
    resolution: IntProperty(
        name="Resolution", default=0, min=0, soft_max=2048, subtype='PIXEL',
        description="Longest image side the stages render at (0: the profile's)")
    grid_cell: FloatProperty(
        name="Grid Cell", default=0.0, min=0.0, soft_max=0.1, unit='LENGTH', precision=3,
        description="Tet-grid cell size of stage 1: smaller is finer and slower (0: the "
                    "profile's)")
    overrides: StringProperty(
        name="More Settings", default="",
        description="Any other setting of the profile, space-separated KEY=VALUE as in "
                    "'d3human reconstruct --set' (e.g. refine.shape=true); these win over "
                    "the fields above")
    texture_size: EnumProperty(
        name="Texture", description="Size of the albedo textures baked from the input "
        "frames when the scene is built (None keeps flat colours)",
        items=[("0", "None", ""), ("256", "256", ""), ("512", "512", ""),
               ("1024", "1024", ""), ("2048", "2048", "")], default="1024")
    triangles: IntProperty(
        name="Triangles", default=0, min=0, soft_max=100000,
        description="Build Scene decimates the body and each garment to about this many "
                    "triangles before baking the textures (game weight; 0 keeps them)")
    rig: EnumProperty(
        name="Rig", description="The armature Build Scene makes",
        items=[(kind.name.upper(), kind.label, kind.description) for kind in RIG_KINDS.values()],
        default=DEFAULT_RIG.upper())
    environment_report: StringProperty(
        name="Environment", description="Last environment check, one line per item",
        default="")
    bone_map: CollectionProperty(
        type=D3HumanBonePair, name="Bone Map",
        description="Which BVH joint drives which body bone in Apply Motion; empty: the "
                    "CMU / Mixamo joint names")
    bone_map_index: IntProperty(default=0)
    # Validation, refreshed by every import and by Validate.
    validation_report: StringProperty(default="")
    sequence_valid: BoolProperty(default=False)
    # Mirror of the running job's events (see operators/reconstruct.py).
    job_running: BoolProperty(default=False)
    job_status: StringProperty(default="")
    job_error: StringProperty(default="")
    job_stage: StringProperty(default="")
    job_step: IntProperty(default=0)
    job_total: IntProperty(default=0)
    job_eta_s: FloatProperty(default=0.0)
    job_losses: StringProperty(default="")
    job_preview: StringProperty(default="", subtype='FILE_PATH')


CLASSES = (D3HumanBonePair, D3HumanSceneSettings)


def attach():
    bpy.types.Scene.d3human = bpy.props.PointerProperty(type=D3HumanSceneSettings)


def detach():
    if hasattr(bpy.types.Scene, "d3human"):
        del bpy.types.Scene.d3human
