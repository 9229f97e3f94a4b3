"""Export through Blender's own exporters: glTF binary, FBX, Alembic.

WRITERS holds one writer per row of `core.export_formats.EXPORT_FORMATS`; the Export
operator and `d3human export` both go through `export_reconstruction`.
"""

from __future__ import annotations

import bpy


def _select_only(objects) -> None:
    for obj in bpy.context.view_layer.objects:
        obj.select_set(False)
    for obj in objects:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]


def export_glb(path: str, objects) -> None:
    """Rigged, animated avatar as .glb (textures packed inside). The active actions (the
    armature's and the per-frame detail shape keys') merge into one animation, so a
    player runs the detail with the motion."""
    _select_only(objects)
    bpy.ops.export_scene.gltf(filepath=path, export_format='GLB', use_selection=True,
                              export_animations=True, export_skins=True,
                              export_animation_mode='ACTIVE_ACTIONS',
                              export_image_format='AUTO', export_apply=False)


def export_fbx(path: str, objects) -> None:
    _select_only(objects)
    bpy.ops.export_scene.fbx(filepath=path, use_selection=True, bake_anim=True,
                             add_leaf_bones=False, path_mode='COPY', embed_textures=True,
                             object_types={'ARMATURE', 'MESH'})


def export_alembic(path: str, objects, frame_start: int, frame_end: int) -> None:
    """Baked per-frame geometry (e.g. a simulated garment) as Alembic."""
    _select_only(objects)
    bpy.ops.wm.alembic_export(filepath=path, selected=True, start=frame_start,
                              end=frame_end, evaluation_mode='RENDER')


WRITERS = {"glb": export_glb, "fbx": export_fbx, "abc": export_alembic}


def export_reconstruction(parts: dict, format_name: str, path: str) -> None:
    """Write a built reconstruction to `path` in one of EXPORT_FORMATS.

    Args:
        parts: `scene.build.reconstruction_parts` of its collection.  format_name: a key of
            `core.export_formats.EXPORT_FORMATS`.  path: the file, ending in its extension.
    A rigged format gets the armature and the skinned meshes; a baked one the meshes over
    the scene's frame range.
    """
    from ..core.export_formats import EXPORT_FORMATS

    meshes = [parts["body"], *parts["garments"]]
    if EXPORT_FORMATS[format_name].baked:
        scene = bpy.context.scene
        WRITERS[format_name](path, meshes, scene.frame_start, scene.frame_end)
    else:
        WRITERS[format_name](path, [parts["armature"], *meshes])
