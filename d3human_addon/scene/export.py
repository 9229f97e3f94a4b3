"""Export through Blender's own exporters: glTF binary, FBX, Alembic, and engine presets.

WRITERS holds one writer per row of `core.export_formats.EXPORT_FORMATS`; the Export
operator and `d3human export` both go through `export_reconstruction`. A plain row writes
the user's objects with the exporter's defaults; an engine preset writes temporary copies of
the meshes (transforms applied, bone influences limited and renormalised) with the
preset's axes and units, and removes them afterwards: the user's objects, the rig, the
selection and the current frame are as they were.
"""

from __future__ import annotations

from contextlib import contextmanager

import bpy

# Plain data (no numpy, no torch), read when WRITERS is made.
from ..core.export_formats import EXPORT_FORMATS, influence_limit, writer_of
from .objects import select_only


def export_glb(path: str, objects) -> None:
    """Rigged, animated avatar as .glb (textures packed inside). The active actions (the
    armature's and the per-frame detail shape keys') merge into one animation, so a
    player runs the detail with the motion."""
    select_only(objects)
    bpy.ops.export_scene.gltf(filepath=path, export_format='GLB', use_selection=True,
                              export_animations=True, export_skins=True,
                              export_animation_mode='ACTIVE_ACTIONS',
                              export_image_format='AUTO', export_apply=False)


def export_fbx(path: str, objects) -> None:
    select_only(objects)
    bpy.ops.export_scene.fbx(filepath=path, use_selection=True, bake_anim=True,
                             add_leaf_bones=False, path_mode='COPY', embed_textures=True,
                             object_types={'ARMATURE', 'MESH'})


def export_alembic(path: str, objects, frame_start: int, frame_end: int) -> None:
    """Baked per-frame geometry (e.g. a simulated garment) as Alembic."""
    select_only(objects)
    bpy.ops.wm.alembic_export(filepath=path, selected=True, start=frame_start,
                              end=frame_end, evaluation_mode='RENDER')


def _limit_influences(obj, bone_names, max_influences: int) -> None:
    """Keep the `max_influences` largest bone weights of every vertex and renormalise them
    to sum to 1 (Blender's own Limit Total and Normalize All, in C over all vertices).
    Groups that name no bone go first: neither exporter writes them, and they must not
    count towards the limit."""
    for group in list(obj.vertex_groups):
        if group.name not in bone_names:
            obj.vertex_groups.remove(group)
    if not obj.vertex_groups:
        return
    # These operators work on the view layer's selection (a context override is ignored):
    # the copy alone, never the user's objects.
    select_only([obj])
    bpy.ops.object.vertex_group_limit_total(group_select_mode='ALL', limit=max_influences)
    bpy.ops.object.vertex_group_normalize_all(group_select_mode='ALL', lock_active=False)


@contextmanager
def engine_copies(rig, meshes, max_influences: int):
    """Temporary copies of `meshes` for an engine file, removed on leaving.

    Each copy has its object transform applied (its vertices and shape keys in the rig's
    space, parented to the rig with an identity transform, so the file's meshes sit on the
    rig with nothing to undo), only its bone vertex groups, limited to `max_influences`
    per vertex and renormalised, and the original's shape keys and their animation (the
    per-frame detail). The originals are renamed while the copies exist so the file
    carries the user's names; they get them back on leaving, whatever happened.
    """
    from .build import ROLE

    if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    collection = bpy.data.collections.new("d3human_export")
    bpy.context.scene.collection.children.link(collection)
    bone_names = set(rig.data.bones.keys())
    copies, renamed = [], []
    try:
        for obj in meshes:
            copy = obj.copy()
            copy.data = obj.data.copy()
            copies.append(copy)
            collection.objects.link(copy)
            if ROLE in copy:
                del copy[ROLE]  # not a part of the reconstruction for the operators
            relative = rig.matrix_world.inverted_safe() @ obj.matrix_world
            copy.data.transform(relative, shape_keys=True)
            copy.parent, copy.parent_type = rig, 'OBJECT'
            copy.matrix_parent_inverse.identity()
            copy.matrix_basis.identity()
            for block, twin in ((obj, copy), (obj.data, copy.data)):
                name = block.name
                renamed.append((block, name))
                block.name = f"{name}.export"
                twin.name = name
            _limit_influences(copy, bone_names, max_influences)
        yield copies
    finally:
        for copy in copies:
            mesh = copy.data
            bpy.data.objects.remove(copy)
            bpy.data.meshes.remove(mesh)  # its shape keys go with it
        bpy.data.collections.remove(collection)
        for block, name in reversed(renamed):
            block.name = name


def export_fbx_preset(path: str, rig, meshes, preset, max_influences: int) -> None:
    """The rig and engine copies of the meshes as FBX in the preset's axes and units.

    "m" keeps the numbers in metres and says so in the file's unit scale (Blender's "FBX
    All"), so an engine that converts units imports the objects at scale 1; "cm" writes
    centimetres with the file's unit at 1 cm (Blender's "All Local"). The Blender scene's
    unit settings are not applied (apply_unit_scale off): the reconstruction is in metres.
    One take, the current animation, sampled every frame without simplification.
    """
    with engine_copies(rig, meshes, max_influences) as copies:
        select_only([rig, *copies])
        bpy.ops.export_scene.fbx(
            filepath=path, use_selection=True, object_types={'ARMATURE', 'MESH'},
            axis_forward=preset.forward, axis_up=preset.up, global_scale=1.0,
            apply_unit_scale=False,
            apply_scale_options='FBX_SCALE_ALL' if preset.units == "m" else 'FBX_SCALE_NONE',
            bake_space_transform=False, use_mesh_modifiers=False, add_leaf_bones=False,
            primary_bone_axis='Y', secondary_bone_axis='X',  # Blender's own bone axes
            armature_nodetype='NULL', bake_anim=True, bake_anim_use_all_bones=True,
            bake_anim_use_nla_strips=False, bake_anim_use_all_actions=False,
            bake_anim_force_startend_keying=True, bake_anim_step=1.0,
            bake_anim_simplify_factor=0.0, path_mode='COPY', embed_textures=True)


def export_gltf_preset(path: str, rig, meshes, preset, max_influences: int) -> None:
    """The rig and engine copies of the meshes as .glb: Y up and metres, which glTF
    requires (`preset` must say so), one animation from the active actions (motion and
    detail together), at most `max_influences` joints per vertex."""
    if (preset.forward, preset.up, preset.units) != ("-Z", "Y", "m"):
        raise ValueError(f"glTF is Y up in metres, not {preset}")
    with engine_copies(rig, meshes, max_influences) as copies:
        select_only([rig, *copies])
        bpy.ops.export_scene.gltf(
            filepath=path, export_format='GLB', use_selection=True, export_yup=True,
            export_apply=False, export_animations=True,
            export_animation_mode='ACTIVE_ACTIONS', export_force_sampling=True,
            export_skins=True, export_influence_nb=max_influences,
            export_all_influences=False, export_leaf_bone=False, export_morph=True,
            export_morph_animation=True, export_image_format='AUTO')


_PRESET_WRITERS = {"fbx": export_fbx_preset, "gltf": export_gltf_preset}
WRITERS = {"glb": export_glb, "fbx": export_fbx, "abc": export_alembic, **{
    fmt.name: _PRESET_WRITERS[writer_of(fmt)] for fmt in EXPORT_FORMATS.values()
    if fmt.preset is not None}}


@contextmanager
def _scene_state_kept():
    """The selection, active object and current frame as they were (exporters change
    them while they sample the animation)."""
    scene, view_layer = bpy.context.scene, bpy.context.view_layer
    selected = [obj for obj in view_layer.objects if obj.select_get()]
    active, frame, subframe = view_layer.objects.active, scene.frame_current, \
        scene.frame_subframe
    try:
        yield
    finally:
        for obj in view_layer.objects:
            obj.select_set(obj in selected)
        view_layer.objects.active = active
        scene.frame_set(frame, subframe=subframe)


def export_reconstruction(parts: dict, format_name: str, path: str,
                          max_influences: int | None = None) -> None:
    """Write a built reconstruction to `path` in one of EXPORT_FORMATS.

    Args:
        parts: `scene.build.reconstruction_parts` of its collection.  format_name: a key of
            `core.export_formats.EXPORT_FORMATS`.  path: the file, ending in its extension.
        max_influences: bone weights per vertex for an engine preset (one of
            `INFLUENCE_CHOICES`; None: the preset's own); a plain row takes none
            (`core.export_formats.influence_limit` raises InputError).
    A rigged format gets the armature and the skinned meshes; a baked one the meshes over
    the scene's frame range.
    """
    fmt = EXPORT_FORMATS[format_name]
    limit = influence_limit(fmt, max_influences, path)
    meshes = [parts["body"], *parts["garments"]]
    with _scene_state_kept():
        if fmt.baked:
            scene = bpy.context.scene
            WRITERS[format_name](path, meshes, scene.frame_start, scene.frame_end)
        elif fmt.preset is None:
            WRITERS[format_name](path, [parts["armature"], *meshes])
        else:
            WRITERS[format_name](path, parts["armature"], meshes, fmt.preset, limit)
