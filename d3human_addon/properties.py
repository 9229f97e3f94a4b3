"""Per-scene settings, stored on the scene so a saved .blend remembers them."""

import bpy


class D3HumanSceneSettings(bpy.types.PropertyGroup):
    sequence_dir: bpy.props.StringProperty(
        name="Sequence",
        description="Sequence folder (images, masks, camera, motion) to reconstruct",
        subtype='DIR_PATH', default="")
    result_dir: bpy.props.StringProperty(
        name="Result",
        description="Result folder written by the reconstruction",
        subtype='DIR_PATH', default="")
    environment_report: bpy.props.StringProperty(
        name="Environment", description="Last environment check, one line per item",
        default="")


CLASSES = (D3HumanSceneSettings,)


def attach():
    bpy.types.Scene.d3human = bpy.props.PointerProperty(type=D3HumanSceneSettings)


def detach():
    if hasattr(bpy.types.Scene, "d3human"):
        del bpy.types.Scene.d3human
