"""Build the rigged, animated reconstruction in the current Blender file.

result folder -> core.io.result.load_result -> scene.build_job.prepare_build (textures,
detail caches, the garment cut into pieces; no bpy, so it can run in a worker thread) ->
`create_objects` here: in a collection, the deform armature with its rest pose standing
on the floor, the body, one object per garment piece (a connected part, cut where its
texture changes colour, named by its kind: shirt, shorts, trousers, skirt, dress), the
input camera; with the "rigify" rig also a Rigify control rig driving the armature and
its (hidden) meta-rig. A swapped garment (`add_swapped_garment`) joins a built one.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import armature, camera, materials, objects
from . import rig as rigging

CLOTH_COLOR = (0.45, 0.3, 0.75, 1.0)
BODY_COLOR = (0.85, 0.64, 0.5, 1.0)


ROLE = "d3human_role"  # custom property telling operators what an object is
GARMENT_KIND = "d3human_garment_kind"  # a garment's core.garment_kinds name, as built
# Custom properties of the collection naming its result folder: absolute, and relative to
# the .blend ('//...') where the file has a place; `result_path` tries the relative one
# first, so a project folder moved as a whole and a .blend saved elsewhere both keep it.
RESULT_PATH = "d3human_result"
RESULT_RELATIVE = "d3human_result_relative"


def record_result_path(collection, folder: str, blend_path: str | None = None) -> None:
    """Store the result folder on the collection, relative to `blend_path` (default: the
    open .blend, if saved) as well as absolute."""
    folder = os.path.abspath(folder)
    collection[RESULT_PATH] = folder
    blend_path = blend_path or bpy.data.filepath
    if RESULT_RELATIVE in collection:
        del collection[RESULT_RELATIVE]
    if blend_path:
        try:
            collection[RESULT_RELATIVE] = "//" + os.path.relpath(
                folder, os.path.dirname(os.path.abspath(blend_path))).replace(os.sep, "/")
        except ValueError:  # another drive (Windows): the absolute path only
            pass


def result_path(collection) -> str:
    """The result folder of a collection made by `build_scene`, absolute; InputError naming
    what was tried when none of the stored paths holds a result.json."""
    from ..core.errors import InputError

    tried = []
    for key in (RESULT_RELATIVE, RESULT_PATH):
        if key in collection:
            path = os.path.abspath(bpy.path.abspath(collection[key]))
            if os.path.isfile(os.path.join(path, "result.json")):
                return path
            tried.append(path)
    if not tried:
        raise InputError(f"collection {collection.name!r} names no result folder; build it "
                         "again with Build Scene")
    raise InputError(f"collection {collection.name!r}: its result folder is gone (no "
                     f"result.json in {' or '.join(tried)}); move it back or build the scene "
                     "again from where it is now")


def reconstruction_parts(collection) -> dict:
    """{"armature": obj, "body": obj, "garments": [obj, ...], "camera": obj | None} of a
    collection made by `build_scene` (found by the role property, so renaming is safe)."""
    parts = {"armature": None, "body": None, "garments": [], "camera": None}
    for obj in collection.all_objects:
        role = obj.get(ROLE)
        if role == "garment":
            parts["garments"].append(obj)
        elif role in parts:
            parts[role] = obj
    return parts


@dataclass
class BuiltScene:
    collection: object
    armature: object
    body: object
    garments: list = field(default_factory=list)
    camera: object = None
    controls: object = None  # the Rigify control rig, for rig="rigify"


def _flat_material(name: str, color) -> bpy.types.Material:
    material = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    material.diffuse_color = color
    if material.node_tree is None:  # Blender < 5.0
        material.use_nodes = True
    bsdf = next(n for n in material.node_tree.nodes if n.type == 'BSDF_PRINCIPLED')
    bsdf.inputs["Base Color"].default_value = color
    return material


def add_swapped_garment(collection, swapped, result_b, name: str,
                        loop_uvs: np.ndarray | None = None, texture_path: str | None = None):
    """A garment (a `core.body.garment_swap.SwappedGarment`) bound to the armature of the
    reconstruction in `collection`; it animates with it and can be simulated.

    loop_uvs: (F*3, 2) UVs of its faces (the source garment's: the swap keeps them);
    texture_path: the PNG they map, shown by an image material (stored relative to the
    .blend when it is saved); without both, the flat cloth material.
    """
    parts = reconstruction_parts(collection)
    rig = parts["armature"]
    obj = objects.mesh_object(name, swapped.verts + armature.rest_shift(rig), swapped.faces,
                              collection)
    objects.set_vertex_groups(obj, armature.deform_names(rig, result_b.bone_names),
                              swapped.weights)
    armature.bind_to_armature(obj, parts["armature"])
    if loop_uvs is not None and texture_path is not None:
        materials.set_uvs(obj, loop_uvs)
        materials.assign_material(obj, materials.image_material(
            obj.name, _stored_path(texture_path, bool(bpy.data.filepath))))
    else:
        materials.assign_material(obj, _flat_material("d3human_cloth", CLOTH_COLOR))
    obj[ROLE] = "garment"
    return obj


def swapped_garment_texture(source, size: int, folder: str, name: str,
                            read_only=()) -> tuple[np.ndarray, str] | None:
    """The texture of the garment of `source` (a `core.io.result.ResultFolder`) for a
    swapped copy of it (the swap keeps its faces, so its UVs and texture carry over):
    baked from the source's own sequence, `size` pixels square, and written as
    `<name>_albedo.png` into `folder` (made if missing), or into a new temporary folder
    should `folder` lie inside the source's result folder or one of the folders
    `read_only` (result folders are only read).

    Returns (loop UVs (F*3, 2) float, PNG path), or None when nothing is baked: `size` 0,
    or the source has no sequence or camera (`scene.build_job.bakes_textures`).
    """
    from ..core.render.texture import bake_result_textures
    from ..core.io.layout import write_rgb_png
    from .build_job import bakes_textures

    if not bakes_textures(source, size):
        return None
    baked = bake_result_textures(source, size, parts=("cloth",))["cloth"]
    if any(_inside(folder, root) for root in (source.path, *read_only)):
        folder = tempfile.mkdtemp(prefix="d3human-swap-")
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"{name}_albedo.png")
    write_rgb_png(path, baked.image)
    return baked.loop_uvs, path


def _inside(path, root) -> bool:
    """Whether `path` is `root` or lies under it (a path on another drive does not)."""
    path, root = os.path.abspath(path), os.path.abspath(root)
    try:
        return os.path.commonpath([path, root]) == root
    except ValueError:  # another drive (Windows)
        return False


def cache_folder(name: str, blend_path: str | None = None,
                 unsaved_base: str | None = None) -> str:
    """Where the textures and detail caches of collection `name` go (Build Scene's and
    Swap Garment's): beside the .blend at `blend_path` (default: the open one),
    `<blend name>_d3human/<name>`; while the .blend has no place yet, a new
    `unsaved_builds/<name>-<date>-<time>` under `unsaved_base` (the Cache Folder
    preference), else a new temporary folder."""
    blend_path = blend_path or bpy.data.filepath
    if blend_path:
        folder, stem = os.path.split(os.path.abspath(blend_path))
        return os.path.join(folder, os.path.splitext(stem)[0] + "_d3human", name)
    if unsaved_base:
        return os.path.join(os.path.abspath(unsaved_base), "unsaved_builds",
                            f"{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    return tempfile.mkdtemp(prefix="d3human-build-")


def _stored_path(path: str, relative: bool) -> str:
    """`path` relative to the open .blend ('//...') when asked and possible."""
    if relative:
        try:
            return bpy.path.relpath(path)
        except ValueError:  # another drive (Windows)
            pass
    return path


def create_objects(prepared, with_camera: bool = True, blend_path: str | None = None,
                   scene=None, rig="body") -> BuiltScene:
    """The Blender objects of a `scene.build_job.PreparedBuild`, in a new collection of
    `scene` (default: the current one) named as it was prepared (on the main thread: it
    is all bpy). Texture and Mesh Cache paths are stored relative to the open .blend
    ('//') when it is saved and is the one meant (`blend_path` None or the open file);
    saving an unsaved .blend makes them relative too. `rig`: a `core.rig_kinds` name
    (`scene.rig`), or its `core.body.rig_names.RigBones` when already worked out; the
    armature's rest pose stands on the floor (`prepared.rest_shift`)."""
    from ..core.body.rig_names import RigBones, result_rig_bones

    result = prepared.result
    bones = rig if isinstance(rig, RigBones) else result_rig_bones(result, rig)
    scene = scene or bpy.context.scene
    relative = bool(bpy.data.filepath) and (
        blend_path is None or os.path.abspath(blend_path) == os.path.abspath(bpy.data.filepath))
    collection = objects.new_collection(prepared.name, scene.collection)
    name = collection.name
    mats = {}
    for part, color in (("body", BODY_COLOR), ("cloth", CLOTH_COLOR)):
        path = prepared.textures.get(part)
        mats[part] = _flat_material(f"d3human_{part}", color) if path is None else \
            materials.image_material(f"{name}_{part}", _stored_path(path, relative))
    deform = rigging.deform_armature(f"{name}_armature", result, prepared.rest_shift,
                                     collection, bones)
    armature.animate_armature(deform, result.bone_names, result.parents,
                              result.bone_transforms, name=f"{name}_motion")
    deform[ROLE] = "armature"
    built = BuiltScene(collection, deform, None)
    groups = armature.deform_names(deform, result.bone_names)
    for mesh in prepared.meshes:
        obj = objects.mesh_object(mesh.name.replace(prepared.name, name, 1), mesh.verts,
                                  mesh.faces, collection)
        objects.set_vertex_groups(obj, groups, mesh.weights)
        armature.bind_to_armature(obj, deform)
        materials.assign_material(obj, mats[mesh.part])
        if mesh.loop_uvs is not None:
            materials.set_uvs(obj, mesh.loop_uvs)
        if mesh.detail is not None:
            objects.add_detail_shape_keys(obj, mesh.detail)
        elif mesh.pc2_path is not None:
            objects.add_mesh_cache(obj, _stored_path(mesh.pc2_path, relative))
        obj[ROLE] = mesh.role
        if mesh.kind is not None:
            obj[GARMENT_KIND] = mesh.kind
        if mesh.role == "body":
            built.body = obj
        else:
            built.garments.append(obj)
    if bones.kind == "rigify":
        try:
            built.controls, metarig = rigging.add_rigify_controls(
                deform, result, bones.layout,
                next(m.verts for m in prepared.meshes if m.role == "body"), collection, name,
                scene)
        except BaseException:  # no half-built reconstruction left behind
            _remove_built(collection)
            raise
        built.controls[ROLE], metarig[ROLE] = "controls", "metarig"
    record_result_path(collection, str(result.path), blend_path)
    scene.frame_start, scene.frame_end = 0, result.frames - 1
    scene.render.fps = max(1, int(round(result.fps)))
    scene.render.fps_base = scene.render.fps / result.fps
    if with_camera and result.K is not None:
        built.camera = _camera(result, name, collection)
        built.camera[ROLE] = "camera"
    return built


def _remove_built(collection) -> None:
    """Remove a collection `create_objects` was making, leaving edit or pose mode first
    (Rigify may stop in either)."""
    for obj in collection.all_objects:
        if obj.mode != 'OBJECT':
            with bpy.context.temp_override(active_object=obj, object=obj):
                bpy.ops.object.mode_set(mode='OBJECT')
    objects.remove_collection(collection)


def build_scene(result, name: str = "reconstruction", cache_dir: str | None = None,
                with_camera: bool = True, texture_size: int = 1024,
                blend_path: str | None = None, shape_keys: bool | None = None,
                rig: str = "body", triangles: int = 0) -> BuiltScene:
    """Objects for a `core.io.result.ResultFolder`, in a new collection (a rebuild makes
    `name.001` beside the first, leaving it as it was), all in the calling thread (the
    Build Scene operator runs the slow half as a `scene.build_job.BuildJob`).

    Args:
        cache_dir: where the baked textures and PC2 detail caches go; default
            `cache_folder` (beside the .blend, or a new temporary folder while the
            .blend has no place). Nothing is written into the result folder.
        texture_size: albedo texture size; 0 skips texture baking.
        blend_path: where the .blend will be saved (default: the open one), for the
            cache folder and the collection's relative result path.
        shape_keys: the per-frame detail as shape keys rather than a Mesh Cache (see
            `scene.build_job`); None: shape keys up to SHAPE_KEY_MAX_FRAMES frames.
        rig: "body", "mixamo", "unreal" or "rigify" (`core.rig_kinds`, `scene.rig`).
        triangles: decimate the body and each garment part to about that many triangles
            before baking (`scene.build_job.prepare_build`); 0 keeps them.
    Frame k of the sequence is Blender frame k.
    """
    from ..core.body.rig_names import result_rig_bones
    from .build_job import prepare_build

    rig = result_rig_bones(result, rig)  # a wrong rig fails before the slow part
    name = objects.unique_collection_name(name)
    made = cache_dir is None
    if made:
        cache_dir = cache_folder(name, blend_path)
        made = not os.path.exists(cache_dir) or not os.listdir(cache_dir)
    try:
        prepared = prepare_build(result, name, cache_dir, texture_size, shape_keys,
                                 triangles=triangles)
    except BaseException:
        if made:  # the folder is this build's own: a failed build leaves nothing behind
            shutil.rmtree(cache_dir, ignore_errors=True)
        raise
    return create_objects(prepared, with_camera, blend_path, rig=rig)


def _camera(result, name, collection):
    import torch

    from ..core.render.camera import Camera, to_blender

    static = np.allclose(result.K, result.K[:1]) and \
        np.allclose(result.world_to_camera, result.world_to_camera[:1])
    count = 1 if static else len(result.K)
    params = [to_blender(Camera(torch.from_numpy(result.K[i]),
                                torch.from_numpy(result.world_to_camera[i]),
                                result.width, result.height)) for i in range(count)]
    cam = camera.camera_object(f"{name}_camera", params, collection)
    if result.media is not None and result.media.is_file():
        camera.set_background(cam, str(result.media), result.frames)
    return cam


def render_preview(path: str, frame: int = 0) -> None:
    """A Workbench still of the scene camera's view (works headless)."""
    scene = bpy.context.scene
    scene.frame_set(frame)
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.display.shading.color_type = 'TEXTURE'
    scene.display.shading.light = 'STUDIO'
    if scene.world is None:
        scene.world = bpy.data.worlds.new("d3human_preview")
    scene.world.color = (0.6, 0.6, 0.6)
    scene.render.film_transparent = False
    scene.render.image_settings.file_format = 'PNG'
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
