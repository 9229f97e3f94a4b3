"""Result and Cloth & Swap: build the scene, prepare cloth, export."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

# Plain-data tables (no torch, no numpy): the menus below are built from them when the
# classes are defined.
from ..core.export_formats import EXPORT_FORMATS, INFLUENCE_CHOICES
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


def unsaved_cache_base() -> str:
    """Where an unsaved .blend's textures and caches go (`scene.build.cache_folder`): the
    Cache Folder preference, else the add-on's user folder."""
    from ..preferences import get_preferences
    from .base import _user_folder

    prefs = get_preferences()
    return bpy.path.abspath(prefs.cache_dir) if prefs and prefs.cache_dir else _user_folder()


class _NeedsReconstruction(HardenedOperator):
    @classmethod
    def poll(cls, context):
        if active_reconstruction(context) is None:
            cls.poll_message_set("Select an object of a built reconstruction")
            return False
        return True


class D3HUMAN_OT_build_scene(HardenedOperator):
    """Build the rigged, animated body and garments of the result folder in this scene
    (texture baking runs in the background: progress and Cancel in the Result panel)"""

    bl_idname = "d3human.build_scene"
    bl_label = "Build Scene"
    bl_options = {'REGISTER', 'UNDO'}

    detail: EnumProperty(name="Per-Frame Detail", default='AUTO', items=[
        ('AUTO', "Automatic", "Shape keys up to 300 frames, a Mesh Cache beyond"),
        ('SHAPE_KEYS', "Shape Keys", "One shape key per frame: glTF and FBX exports keep "
         "the detail"),
        ('MESH_CACHE', "Mesh Cache", "A Mesh Cache modifier reading a PC2 file beside the "
         ".blend: any length, a small .blend, but only Alembic exports keep it")])

    @classmethod
    def poll(cls, context):
        from .reconstruct import running_job

        if running_job() is not None:
            cls.poll_message_set("A job is already running")
            return False
        if not context.scene.d3human.result_dir:
            cls.poll_message_set("Set the result folder first")
            return False
        return True

    @staticmethod
    def finish_build(job, scene, saved: bool, rig="body") -> None:
        """The objects of a finished `BuildJob` in `scene` with rig `rig` (a
        `core.rig_kinds` name or its `core.body.rig_names.RigBones`), and the panel's
        status line."""
        from ..scene.build import create_objects

        if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
            bpy.ops.object.mode_set(mode='OBJECT')
        built = create_objects(job.prepared, scene=scene, rig=rig)
        active = built.controls or built.body
        if scene.view_layers[0].objects.get(active.name) is not None:
            bpy.context.view_layer.objects.active = active
        detail = "shape keys" if job.prepared.shape_keys else "a Mesh Cache"
        where = "" if saved else (f"; textures and caches in {job.cache_dir} (save the "
                                  ".blend before building to keep them beside it)")
        scene.d3human.job_status = (
            f"built '{built.collection.name}': body, {len(built.garments)} garment "
            f"piece(s), {job.prepared.result.frames} frames, detail as {detail}{where}")

    def run(self, context):
        import os

        from ..core.body.rig_names import read_rig_bones
        from ..core.geometry.decimate import check_triangles
        from ..scene.build import cache_folder
        from ..scene.build_job import STAGE, BuildJob
        from ..scene.objects import unique_collection_name
        from .reconstruct import running_job, start_job

        path = os.path.abspath(bpy.path.abspath(context.scene.d3human.result_dir))
        # A rig the skeleton cannot take fails now, not after the bake.
        rig = read_rig_bones(path, context.scene.d3human.rig.lower())
        check_triangles(context.scene.d3human.triangles)
        name = unique_collection_name(os.path.basename(os.path.normpath(path))
                                      or "reconstruction")
        saved = bool(bpy.data.filepath)
        job = BuildJob(path, name, cache_folder(name, unsaved_base=unsaved_cache_base()),
                       int(context.scene.d3human.texture_size),
                       {'AUTO': None, 'SHAPE_KEYS': True, 'MESH_CACHE': False}[self.detail],
                       unwrap_in_subprocesses=not bpy.app.background,
                       triangles=context.scene.d3human.triangles)
        scene, finish_build = context.scene, type(self).finish_build

        def finish(settings, event):
            """On the main thread once the job is done: the objects, then the report."""
            if bpy.app.background:
                return finish_build(job, scene, saved, rig)
            # A timer has no window in its context (operators such as mode_set need one)
            # and no operator to report to: errors go to the panel and the log.
            windows = list(bpy.context.window_manager.windows)
            window = next((w for w in windows if w.scene == scene), windows[0])
            try:
                with bpy.context.temp_override(window=window):
                    finish_build(job, scene, saved, rig)
                    bpy.ops.ed.undo_push(message="Build Scene")  # after the objects
            except Exception as exc:  # noqa: BLE001 - every failure must reach the user
                from .base import _log_traceback

                where = _log_traceback()
                settings.job_status = "error"
                settings.job_error = str(exc) + (f" (details in {where})" if where else "")

        scene.d3human.job_stage = STAGE  # the Result panel shows this job from the start
        start_job(job, scene, on_done=finish)
        if running_job() is job:
            self.report({'INFO'}, f"Building '{name}' in the background (progress in the "
                                  "Result panel)")
        else:  # under blender -b it ran at once
            self.report({'INFO'}, scene.d3human.job_status.replace("built", "Built", 1))
        return {'FINISHED'}


class D3HUMAN_OT_prepare_cloth(_NeedsReconstruction):
    """Simulate the garments as cloth (pinned where they are held on the body) with the
    body as a collider"""

    bl_idname = "d3human.prepare_cloth"
    bl_label = "Prepare Cloth Simulation"
    bl_options = {'REGISTER', 'UNDO'}

    preset: EnumProperty(name="Garment", default="AUTO", items=[
        ("AUTO", "As Reconstructed", "Each piece as the build named it (shirt, shorts, "
         "trousers, skirt or dress, from what it covers); a swapped garment as a shirt"),
        *((kind.name, kind.label, kind.description) for kind in GARMENT_KINDS.values())])
    # Defaults: scene.cloth.DEFAULT_HUG and DEFAULT_PIN_WIDTH (tested to agree).
    tight: FloatProperty(name="Hugs Within", description="Garment vertices this close to "
                         "the body hug it; only hugging vertices near where the garment is "
                         "held (top edge, tight cuffs, shoulders) are pinned", default=0.02,
                         min=0.0, max=0.2, unit='LENGTH')
    pin_width: FloatProperty(name="Pin Band Width", description="How far the pinned band "
                             "reaches from the top edge, tight cuffs and shoulders; the pin "
                             "fades out over as much again", default=0.045, min=0.005,
                             max=0.5, unit='LENGTH')
    preview_pins: bpy.props.BoolProperty(name="Preview Pins", description="Show the pin "
                                         "band in Weight Paint on the active (or first) "
                                         "garment", default=True)

    def run(self, context):
        from ..scene.cloth import garment_kind_of, prepare_cloth, preview_pins, read_pin_weights

        parts = active_reconstruction(context)
        if context.object is not None and context.object.mode == 'EDIT':
            bpy.ops.object.mode_set(mode='OBJECT')  # edit-mode data would undo the pins
        shares = []
        for garment in parts["garments"]:
            kind = garment_kind_of(garment) if self.preset == "AUTO" else self.preset
            prepare_cloth(garment, parts["body"], preset=kind, tight=self.tight,
                          pin_width=self.pin_width)
            shares.append(f"{garment.name} ({kind}) "
                          f"{100 * (read_pin_weights(garment) > 0).mean():.0f}% pinned")
        if self.preview_pins and parts["garments"]:
            active = context.active_object
            preview_pins(active if active in parts["garments"] else parts["garments"][0])
        self.report({'INFO'}, "Cloth: " + (", ".join(shares) or "no garment"))
        return {'FINISHED'}


class D3HUMAN_OT_export(_NeedsReconstruction, ExportHelper):
    """Export the rigged, animated avatar (as it is, or with an engine's axes, units and
    bone weight limit), or its meshes baked per frame (e.g. after a cloth simulation)"""

    bl_idname = "d3human.export"
    bl_label = "Export Avatar"

    format: EnumProperty(name="Format", default="GLB", items=[
        (fmt.name.upper(), fmt.label, fmt.description) for fmt in EXPORT_FORMATS.values()])
    max_influences: EnumProperty(
        name="Bone Weights", default="PRESET",
        description="Bone weights kept per vertex by an engine preset: the largest, "
        "renormalised to sum to 1",
        items=[("PRESET", "Preset's Own", ", ".join(
            f"{fmt.preset.max_influences} for {fmt.label}" for fmt in EXPORT_FORMATS.values()
            if fmt.preset))] + [(str(n), f"{n} per Vertex", f"Keep the {n} largest weights")
                                for n in INFLUENCE_CHOICES])
    filename_ext = ""
    filter_glob: StringProperty(default=";".join(f"*{fmt.extension}"
                                                 for fmt in EXPORT_FORMATS.values()),
                                options={'HIDDEN'})

    def draw(self, context):
        self.layout.prop(self, "format")
        if EXPORT_FORMATS[self.format.lower()].preset is not None:
            self.layout.prop(self, "max_influences")

    def run(self, context):
        import os

        from ..scene.export import export_reconstruction

        fmt = EXPORT_FORMATS[self.format.lower()]
        path = os.path.splitext(bpy.path.abspath(self.filepath))[0] + fmt.extension
        limit = None if fmt.preset is None or self.max_influences == "PRESET" \
            else int(self.max_influences)
        export_reconstruction(active_reconstruction(context), fmt.name, path,
                              max_influences=limit)
        self.report({'INFO'}, f"Exported {path}")
        return {'FINISHED'}


class D3HUMAN_OT_swap_garment(_NeedsReconstruction):
    """Dress the selected reconstruction in the garment of another result folder (same
    body model): fitted to this body, free of collisions, skinned to this armature, with
    the texture baked from that result's frames"""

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
        from ..scene.build import (add_swapped_garment, cache_folder, result_path,
                                   swapped_garment_texture)

        parts = active_reconstruction(context)
        collection = parts["armature"].users_collection[0]
        source = load_result(bpy.path.abspath(self.source))
        target = load_result(result_path(collection))
        swapped = swap_between_results(source, target)
        name = f"{collection.name}_garment_from_{os.path.basename(os.path.normpath(self.source))}"
        size = int(context.scene.d3human.texture_size)
        texture = swapped_garment_texture(
            source, size, cache_folder(collection.name, unsaved_base=unsaved_cache_base()),
            name, read_only=(target.path,))
        obj = add_swapped_garment(collection, swapped, target, name, *(texture or ()))
        if self.hide_own:
            for garment in parts["garments"]:
                garment.hide_set(True)
                garment.hide_render = True
        context.view_layer.objects.active = obj
        if texture is None:
            why = "the Texture setting is None" if not size else \
                f"{source.path} has no sequence to bake the garment's texture from"
            self.report({'WARNING'}, f"Swapped the garment onto '{collection.name}' with a "
                                     f"flat material: {why}")
        else:
            self.report({'INFO'}, f"Swapped the garment onto '{collection.name}', its texture "
                                  f"in {texture[1]}")
        return {'FINISHED'}


class D3HUMAN_OT_apply_motion(_NeedsReconstruction):
    """Animate the selected reconstruction with another motion: a BVH file (through the
    panel's bone map), a motion.npz or another result folder"""

    bl_idname = "d3human.apply_motion"
    bl_label = "Apply Motion"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="Motion", subtype='FILE_PATH',
                             description=".bvh, motion.npz, or a result folder")
    filter_glob: StringProperty(default="*.bvh;*.npz", options={'HIDDEN'})
    match_rest: BoolProperty(
        name="Match Rest Poses", default=False,
        description="BVH only: first turn each body bone onto the BVH's rest pose (a "
                    "T-posed BVH lifts the arms); off, a BVH frame at its rest pose gives "
                    "the body's rest pose")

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
        bone_map = [(row.source, row.target) for row in context.scene.d3human.bone_map]
        applied = apply_motion(parts, result, bpy.path.abspath(self.filepath),
                               body_model_path=bpy.path.abspath(model) if model else None,
                               bone_map=bone_map or None, match_rest=self.match_rest)
        text = f"Applied {applied.frames} frames of motion"
        if applied.detail_removed:
            text += ("; per-frame detail removed from " + ", ".join(applied.detail_removed)
                     + ": it belongs to the reconstructed motion")
        if bone_map and applied.missing_joints:
            text += "; bone map joints not in the BVH: " + ", ".join(applied.missing_joints)
        self.report({'INFO'}, text)
        return {'FINISHED'}


def _fill_bone_map(settings, pairs) -> None:
    settings.bone_map.clear()
    for source, target in pairs:
        row = settings.bone_map.add()
        row.source, row.target = source, target
    settings.bone_map_index = 0


_BONE_MAP_ACTIONS = [
    ('DEFAULTS', "Load Defaults", "Fill the map with the CMU / Mixamo joint names"),
    ('ADD', "Add", "Add a row"),
    ('REMOVE', "Remove", "Remove the selected row")]


class D3HUMAN_OT_bone_map(HardenedOperator):
    """Edit the bone map Apply Motion uses for BVH files (empty: CMU / Mixamo names)"""

    bl_idname = "d3human.bone_map"
    bl_label = "Edit Bone Map"
    bl_options = {'REGISTER', 'UNDO', 'INTERNAL'}

    action: EnumProperty(name="Action", items=_BONE_MAP_ACTIONS)

    @classmethod
    def description(cls, context, properties):
        return next(text for name, _, text in _BONE_MAP_ACTIONS if name == properties.action)

    def run(self, context):
        from ..core.body.retarget import ANNY_BONE_MAP

        settings = context.scene.d3human
        if self.action == 'DEFAULTS':
            _fill_bone_map(settings, ANNY_BONE_MAP.items())
        elif self.action == 'ADD':
            settings.bone_map.add()
            settings.bone_map_index = len(settings.bone_map) - 1
        elif 0 <= settings.bone_map_index < len(settings.bone_map):
            settings.bone_map.remove(settings.bone_map_index)
            settings.bone_map_index = max(0, settings.bone_map_index - 1)
        return {'FINISHED'}


class D3HUMAN_OT_bone_map_from_bvh(HardenedOperator):
    """List a BVH file's joints in the bone map, each with a guessed body bone (CMU,
    Mixamo, SMPL and other common names)"""

    bl_idname = "d3human.bone_map_from_bvh"
    bl_label = "Read From BVH"
    bl_options = {'REGISTER', 'UNDO'}

    filepath: StringProperty(name="BVH", subtype='FILE_PATH')
    filter_glob: StringProperty(default="*.bvh", options={'HIDDEN'})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {'RUNNING_MODAL'}

    def run(self, context):
        from ..core.body.retarget import bvh_joint_names, guess_bone_map

        joints = bvh_joint_names(bpy.path.abspath(self.filepath))
        guess = guess_bone_map(joints)
        _fill_bone_map(context.scene.d3human, [(j, guess.get(j, "")) for j in joints])
        self.report({'INFO'}, f"{len(joints)} joints, {len(guess)} matched to body bones; "
                              "set or clear the others in the bone map")
        return {'FINISHED'}


CLASSES = (D3HUMAN_OT_build_scene, D3HUMAN_OT_prepare_cloth, D3HUMAN_OT_export,
           D3HUMAN_OT_swap_garment, D3HUMAN_OT_apply_motion, D3HUMAN_OT_bone_map,
           D3HUMAN_OT_bone_map_from_bvh)
