"""The rig Build Scene makes (`core.rig_kinds`): one deform armature with the body model's
bones, standing on the floor, in Body / Fingers / Face bone collections (fingers and face
hidden), its bones named as the body model's ("body", "rigify") or as an engine's
("mixamo", "unreal": `core.body.engine_names`); and for "rigify" a control rig that drives
it. The names, collections and skeleton layout come from `core.body.rig_names.RigBones`,
worked out once per build, before its slow half.

Rigify: the human meta-rig is fitted to the reconstruction's joints
(`core.body.metarig_fit`) and generated with `pose.rigify_generate`. Every deform bone
then copies the world transform of a helper bone (D3H-<name>, in the control rig's hidden
"D3Human" collection) that has the deform bone's own rest matrix and is parented to the
DEF- bone it follows, so the body keeps its rest pose and moves with the controls. The
control rig's DRIVE property (1 by default) is those constraints' influence: 0 plays the
reconstructed motion, which stays the deform armature's action. Arms start in FK, legs in
IK (Rigify's IK_FK property of upper_arm_parent / thigh_parent). The meta-rig stays in
the collection, hidden; regenerating from it drops the helper bones, so build the scene
again instead.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix, Vector

from . import armature, objects

DRIVE = "d3human_drive"  # custom property of a Rigify control rig: its influence, 0..1
HIDDEN_GROUPS = ("Fingers", "Face")
HELPER_PREFIX = "D3H-"
HELPER_COLLECTION = "D3Human"
FK_ARMS = ("upper_arm_parent.L", "upper_arm_parent.R")


def deform_armature(name: str, result, rest_shift, collection, bones):
    """The deform armature of `result` (a `core.io.result.ResultFolder`) for its rig's
    `bones` (`core.body.rig_names.RigBones`: its bones' names and collections), its rest
    pose the canonical one moved by `rest_shift` (3,), unanimated (animate it with
    `armature.animate_armature` and the body model's transforms)."""
    shift = np.asarray(rest_shift, dtype=np.float64).reshape(3)
    obj = armature.build_armature(name, bones.names, result.parents,
                                  np.asarray(result.rest_joints, np.float64) + shift, collection)
    obj[armature.BONE_NAMES] = bones.names
    obj[armature.REST_SHIFT] = [float(v) for v in shift]
    armature.assign_bone_collections(obj, dict(zip(bones.names, bones.groups)),
                                     hidden=HIDDEN_GROUPS)
    return obj


def _enable_rigify():
    import addon_utils

    if not addon_utils.check("rigify")[1]:  # it reads its preferences: enabled for good
        addon_utils.enable("rigify", default_set=True)
    if not hasattr(bpy.types.PoseBone, "rigify_type"):
        raise RuntimeError("Blender's Rigify add-on could not be enabled (it ships with "
                           "Blender as addons_core/rigify)")


def _view_layer(scene):
    return bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]


def _context(scene, obj):
    """A context of `scene` with `obj` its view layer's active, selected object (not
    pinned: Rigify makes the rig it generates the active one)."""
    view_layer = _view_layer(scene)
    objects.select_only([obj], view_layer)
    return bpy.context.temp_override(scene=scene, view_layer=view_layer)


def _fit_bones(metarig, fit) -> None:
    """Move the meta-rig's bones onto `fit`, keeping each bone's roll relative to its
    direction (the smallest turn from the old direction to the new one), and remove the
    bones `fit` has no place for."""
    bpy.ops.object.mode_set(mode='EDIT')
    bones = metarig.data.edit_bones
    for bone in [b for b in bones if b.name not in fit.bones]:
        bones.remove(bone)
    connected = {b.name for b in bones if b.use_connect}
    for bone in bones:
        bone.use_connect = False
    for bone in bones:
        head, tail = (Vector(p) for p in fit.bones[bone.name])
        turn = (bone.tail - bone.head).rotation_difference(tail - head)
        up = turn @ bone.z_axis
        bone.head, bone.tail = head, tail
        bone.align_roll(up)
    for bone in bones:
        if bone.name in connected and bone.parent is not None and \
                (bone.parent.tail - bone.head).length < 1e-5:
            bone.use_connect = True
    bpy.ops.object.mode_set(mode='OBJECT')
    for bone, segments in fit.segments.items():
        metarig.pose.bones[bone].rigify_parameters.segments = segments


def _metarig(name: str, fit, collection, scene):
    from rigify.metarigs import human

    obj = bpy.data.objects.new(name, bpy.data.armatures.new(name))
    collection.objects.link(obj)
    with _context(scene, obj):
        human.create(obj)
        _fit_bones(obj, fit)
    return obj


def _generate(metarig, name: str, collection, scene):
    """The control rig Rigify generates from `metarig`, as object `name` in `collection`
    (its widgets in a hidden child collection)."""
    target = bpy.data.objects.new(name, bpy.data.armatures.new(name))
    collection.objects.link(target)
    widgets = bpy.data.collections.new(f"{name}_widgets")
    collection.children.link(widgets)
    widgets.hide_viewport = widgets.hide_render = True
    metarig.data.rigify_target_rig = target
    metarig.data.rigify_widgets_collection = widgets
    with _context(scene, metarig):
        bpy.ops.pose.rigify_generate()
    return target


def _add_helpers(controls, deform, names: list[str], follows: list[str], scene) -> None:
    """A D3H- bone per deform bone: its rest matrix, parented to the bone it follows."""
    missing = sorted({f for f in follows if f not in controls.data.bones})
    if missing:
        raise RuntimeError(f"Rigify generated no bone {missing[0]!r} from the fitted "
                           "meta-rig (see Blender's console for Rigify's report)")
    rest = {b.name: (Matrix(b.matrix_local), b.length) for b in deform.data.bones}
    with _context(scene, controls):
        bpy.ops.object.mode_set(mode='EDIT')
        bones = controls.data.edit_bones
        group = controls.data.collections.new(HELPER_COLLECTION)
        for name, follow in zip(names, follows):
            matrix, length = rest[name]
            bone = bones.new(HELPER_PREFIX + name)
            bone.head, bone.tail = (0.0, 0.0, 0.0), (0.0, length, 0.0)
            bone.matrix = matrix
            bone.parent = bones[follow]
            bone.use_deform = False
            group.assign(bone)
        bpy.ops.object.mode_set(mode='OBJECT')
    group.is_visible = False


def _drive(deform, controls, names: list[str]) -> None:
    """Copy Transforms from each helper onto its deform bone, DRIVE as the influence."""
    controls[DRIVE] = 1.0
    controls.id_properties_ui(DRIVE).update(
        min=0.0, max=1.0, description="1: the Rigify controls pose the body; 0: the "
        "reconstructed motion plays")
    for name in names:
        constraint = deform.pose.bones[name].constraints.new('COPY_TRANSFORMS')
        constraint.name = "d3human controls"
        constraint.target, constraint.subtarget = controls, HELPER_PREFIX + name
        driver = constraint.driver_add("influence").driver
        driver.type = 'AVERAGE'
        variable = driver.variables.new()
        variable.type = 'SINGLE_PROP'
        variable.targets[0].id_type = 'OBJECT'
        variable.targets[0].id = controls
        variable.targets[0].data_path = f'["{DRIVE}"]'


def add_rigify_controls(deform, result, layout, body_verts, collection, name: str,
                        scene=None):
    """A Rigify control rig driving `deform` (made by `deform_armature`), fitted to the
    skeleton's `layout` (the "rigify" `RigBones.layout`, checked to fit) and the rest body
    `body_verts` (V, 3, armature space); returns (control rig, meta-rig)."""
    from ..core.body.metarig_fit import fit_metarig

    scene = scene or bpy.context.scene
    _enable_rigify()
    names = armature.deform_names(deform, result.bone_names)
    joints = np.asarray(result.rest_joints, np.float64) + armature.rest_shift(deform)
    fit = fit_metarig(layout, joints, body_verts)
    metarig = _metarig(f"{name}_metarig", fit, collection, scene)
    controls = _generate(metarig, f"{name}_rig", collection, scene)
    _add_helpers(controls, deform, names, fit.follows, scene)
    for bone in FK_ARMS:
        if bone in controls.pose.bones and "IK_FK" in controls.pose.bones[bone]:
            controls.pose.bones[bone]["IK_FK"] = 1.0
    _drive(deform, controls, names)
    view_layer = _view_layer(scene)
    metarig.hide_set(True, view_layer=view_layer)
    metarig.hide_render = True
    view_layer.objects.active = controls
    return controls, metarig
