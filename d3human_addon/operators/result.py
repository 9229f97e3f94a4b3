"""Result and Cloth & Swap: build the scene, prepare cloth, export."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

# Plain-data tables (no torch, no numpy): the menus below are built from them when the
# classes are defined.
from ..core.export_formats import EXPORT_FORMATS
from ..core.garment_kinds import GARMENT_KINDS
from .base import HardenedOperator


def active_reconstruction(context):
    """The parts of the reconstruction holding the active object (or the scene's only one)."""
    from ..scene.build import ROLE, reconstruction_parts

    obj = context.active_object
    candidates = [c for c in bpy.data.collections
                  if any(o.get(ROLE) == "armature" for o in c.objects)]
    if obj is not None:
        owned = [c for c in candidates if obj.name in c.all_objects]
        candidates = owned or candidates
    return reconstruction_parts(candidates[0]) if len(candidates) == 1 else None


class _NeedsReconstruction(HardenedOperator):
    @classmethod
    def poll(cls, context):
        if active_reconstruction(context) is None:
            cls.poll_message_set("Select an object of a built reconstruction")
            return False
        return True


class D3HUMAN_OT_build_scene(HardenedOperator):
    """Build the rigged, animated body and garments of the result folder in this scene"""

    bl_idname = "d3human.build_scene"
    bl_label = "Build Scene"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if not context.scene.d3human.result_dir:
            cls.poll_message_set("Set the result folder first")
            return False
        return True

    def run(self, context):
        import os

        from ..core.io.result import load_result
        from ..scene.build import build_scene

        path = bpy.path.abspath(context.scene.d3human.result_dir)
        result = load_result(path)
        name = os.path.basename(os.path.normpath(path)) or "reconstruction"
        built = build_scene(result, name=name,
                            texture_size=int(context.scene.d3human.texture_size))
        context.view_layer.objects.active = built.body
        self.report({'INFO'}, f"Built '{built.collection.name}': body, "
                              f"{len(built.garments)} garment piece(s), {result.frames} frames")
        return {'FINISHED'}


class D3HUMAN_OT_prepare_cloth(_NeedsReconstruction):
    """Simulate the garments as cloth (pinned where they hug the body) with the body as a
    collider"""

    bl_idname = "d3human.prepare_cloth"
    bl_label = "Prepare Cloth Simulation"
    bl_options = {'REGISTER', 'UNDO'}

    preset: EnumProperty(name="Garment", default="shirt", items=[
        (kind.name, kind.label, kind.description) for kind in GARMENT_KINDS.values()])
    tight: FloatProperty(name="Pinned Within", description="Garment vertices this close to "
                         "the body follow the skeleton exactly", default=0.01, min=0.0,
                         max=0.2, unit='LENGTH')
    loose: FloatProperty(name="Free Beyond", description="Garment vertices this far from the "
                         "body are fully simulated", default=0.04, min=0.001, max=0.5,
                         unit='LENGTH')

    def run(self, context):
        from ..scene.cloth import prepare_cloth

        parts = active_reconstruction(context)
        for garment in parts["garments"]:
            prepare_cloth(garment, parts["body"], preset=self.preset, tight=self.tight,
                          loose=max(self.loose, self.tight + 1e-3))
        return {'FINISHED'}


class D3HUMAN_OT_export(_NeedsReconstruction, ExportHelper):
    """Export the rigged, animated avatar, or its meshes baked per frame (e.g. after a
    cloth simulation)"""

    bl_idname = "d3human.export"
    bl_label = "Export Avatar"

    format: EnumProperty(name="Format", default="GLB", items=[
        (fmt.name.upper(), fmt.label, fmt.description) for fmt in EXPORT_FORMATS.values()])
    filename_ext = ""
    filter_glob: StringProperty(default=";".join(f"*{fmt.extension}"
                                                 for fmt in EXPORT_FORMATS.values()),
                                options={'HIDDEN'})

    def run(self, context):
        import os

        from ..scene.export import export_reconstruction

        fmt = EXPORT_FORMATS[self.format.lower()]
        path = os.path.splitext(bpy.path.abspath(self.filepath))[0] + fmt.extension
        export_reconstruction(active_reconstruction(context), fmt.name, path)
        self.report({'INFO'}, f"Exported {path}")
        return {'FINISHED'}


class D3HUMAN_OT_swap_garment(_NeedsReconstruction):
    """Dress the selected reconstruction in the garment of another result folder (same
    body model): fitted to this body, free of collisions, skinned to this armature"""

    bl_idname = "d3human.swap_garment"
    bl_label = "Swap Garment"
    bl_options = {'REGISTER', 'UNDO'}

    source: StringProperty(name="Garment From", subtype='DIR_PATH',
                           description="Result folder whose garment to take")
    hide_own: bpy.props.BoolProperty(name="Hide Own Garment", default=True)

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def run(self, context):
        import os

        from ..core.body.garment_swap import swap_between_results
        from ..core.io.result import load_result
        from ..scene.build import add_swapped_garment, result_path

        parts = active_reconstruction(context)
        collection = parts["armature"].users_collection[0]
        source = load_result(bpy.path.abspath(self.source))
        target = load_result(result_path(collection))
        swapped = swap_between_results(source, target)
        name = f"{collection.name}_garment_from_{os.path.basename(os.path.normpath(self.source))}"
        obj = add_swapped_garment(collection, swapped, target, name)
        if self.hide_own:
            for garment in parts["garments"]:
                garment.hide_set(True)
                garment.hide_render = True
        context.view_layer.objects.active = obj
        return {'FINISHED'}


class D3HUMAN_OT_apply_motion(_NeedsReconstruction):
    """Animate the selected reconstruction with another motion: a BVH file, a motion.npz
    or another result folder (bone map in core/body/retarget.py)"""

    bl_idname = "d3human.apply_motion"
    bl_label = "Apply Motion"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="Motion", subtype='FILE_PATH',
                             description=".bvh, motion.npz, or a result folder")
    filter_glob: StringProperty(default="*.bvh;*.npz", options={'HIDDEN'})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        from ..core.io.result import load_result
        from ..preferences import get_preferences
        from ..scene.build import result_path
        from ..scene.motion import apply_motion

        parts = active_reconstruction(context)
        result = load_result(result_path(parts["armature"].users_collection[0]))
        prefs = get_preferences()
        model = prefs.body_model_path(result.body_model) if prefs else ""
        frames = apply_motion(parts, result, bpy.path.abspath(self.filepath),
                              body_model_path=bpy.path.abspath(model) if model else None)
        self.report({'INFO'}, f"Applied {frames} frames of motion")
        return {'FINISHED'}


CLASSES = (D3HUMAN_OT_build_scene, D3HUMAN_OT_prepare_cloth, D3HUMAN_OT_export,
           D3HUMAN_OT_swap_garment, D3HUMAN_OT_apply_motion)
