"""Build the rigged, animated reconstruction in the current Blender file.

result folder -> core.io.result.load_result -> this module -> objects in a collection:
one armature, the body, one object per garment component, the input camera.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import bpy
import numpy as np

from . import armature, camera, materials, objects

CLOTH_COLOR = (0.45, 0.3, 0.75, 1.0)
BODY_COLOR = (0.85, 0.64, 0.5, 1.0)


ROLE = "d3human_role"  # custom property telling operators what an object is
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


def _flat_material(name: str, color) -> bpy.types.Material:
    material = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    material.diffuse_color = color
    if material.node_tree is None:  # Blender < 5.0
        material.use_nodes = True
    bsdf = next(n for n in material.node_tree.nodes if n.type == 'BSDF_PRINCIPLED')
    bsdf.inputs["Base Color"].default_value = color
    return material


def garment_components(faces: np.ndarray) -> list[np.ndarray]:
    """Face indices of each connected piece of the garment (e.g. shirt and shorts), largest
    first."""
    from ..core.geometry.regions import connected_components

    count, labels = connected_components(faces)
    pieces = [np.flatnonzero(labels == c) for c in range(count)]
    return sorted(pieces, key=len, reverse=True)


def _skinned_object(name, verts, faces, weights, detail, result, rig, collection,
                    material, cache_dir, loop_uvs=None):
    obj = objects.mesh_object(name, verts, faces, collection)
    objects.set_vertex_groups(obj, result.bone_names, weights)
    armature.bind_to_armature(obj, rig)
    materials.assign_material(obj, material)
    if loop_uvs is not None:
        materials.set_uvs(obj, loop_uvs)
    if detail is not None:
        from ..core.io.pc2 import write_pc2

        path = os.path.join(cache_dir, f"{name}.pc2")
        write_pc2(path, verts[None] + detail)
        objects.add_mesh_cache(obj, path)
    return obj


def add_swapped_garment(collection, swapped, result_b, name: str):
    """A garment (a `core.body.garment_swap.SwappedGarment`) bound to the armature of the
    reconstruction in `collection`; it animates with it and can be simulated."""
    parts = reconstruction_parts(collection)
    obj = objects.mesh_object(name, swapped.verts, swapped.faces, collection)
    objects.set_vertex_groups(obj, result_b.bone_names, swapped.weights)
    armature.bind_to_armature(obj, parts["armature"])
    materials.assign_material(obj, _flat_material("d3human_cloth", CLOTH_COLOR))
    obj[ROLE] = "garment"
    return obj


def _materials(result, name: str, cache_dir: str, texture_size: int):
    """(body material, cloth material, body loop UVs, cloth loop UVs): image textures baked
    from the input frames when the sequence is available, flat colours otherwise."""
    from ..core.render.texture import bake_result_textures

    baked = bake_result_textures(result, texture_size) if texture_size else {}
    out = []
    for part, color in (("body", BODY_COLOR), ("cloth", CLOTH_COLOR)):
        if part not in baked:
            out.append((_flat_material(f"d3human_{part}", color), None))
            continue
        import cv2

        from ..core.io.atomic import write_bytes

        path = os.path.join(cache_dir, f"{name}_{part}_albedo.png")
        _, png = cv2.imencode(".png", cv2.cvtColor(baked[part].image, cv2.COLOR_RGB2BGR))
        write_bytes(path, png.tobytes())
        out.append((materials.image_material(f"{name}_{part}", path),
                    baked[part].loop_uvs))
    (body_material, body_uvs), (cloth_material, cloth_uvs) = out
    return body_material, cloth_material, body_uvs, cloth_uvs


def build_scene(result, name: str = "reconstruction", cache_dir: str | None = None,
                with_camera: bool = True, texture_size: int = 1024,
                blend_path: str | None = None) -> BuiltScene:
    """Objects for a `core.io.result.ResultFolder`, in a new collection (a rebuild makes
    `name.001` beside the first, leaving it as it was). PC2 detail caches and baked
    textures go to `cache_dir` (default: the result folder). Frame k of the sequence is
    Blender frame k. `texture_size` 0 skips texture baking. `blend_path`: where the .blend will
    be saved (default: the open one), for the collection's relative result path."""
    scene = bpy.context.scene
    cache_dir = cache_dir or str(result.path)
    collection = objects.new_collection(name)
    name = collection.name  # a rebuild gets name.001: its objects and caches follow it
    body_material, cloth_material, body_uvs, cloth_uvs = _materials(
        result, name, cache_dir, texture_size)
    rig = armature.build_armature(f"{name}_armature", result.bone_names, result.parents,
                                  result.rest_joints, collection)
    armature.animate_armature(rig, result.bone_names, result.parents,
                              result.bone_transforms, name=f"{name}_motion")
    body = _skinned_object(f"{name}_body", result.body_verts, result.body_faces,
                           result.body_weights, result.body_detail, result, rig, collection,
                           body_material, cache_dir, body_uvs)
    built = BuiltScene(collection, rig, body)
    rig[ROLE], body[ROLE] = "armature", "body"
    record_result_path(collection, str(result.path), blend_path)
    for k, piece in enumerate(garment_components(result.cloth_faces)):
        used, local = np.unique(result.cloth_faces[piece], return_inverse=True)
        detail = None if result.cloth_detail is None else result.cloth_detail[:, used]
        uvs = None if cloth_uvs is None else \
            cloth_uvs.reshape(-1, 3, 2)[piece].reshape(-1, 2)
        built.garments.append(_skinned_object(
            f"{name}_garment_{k}", result.cloth_verts[used], local.reshape(-1, 3),
            result.cloth_weights[used], detail, result, rig, collection, cloth_material,
            cache_dir, uvs))
        built.garments[-1][ROLE] = "garment"
    scene.frame_start, scene.frame_end = 0, result.frames - 1
    scene.render.fps = max(1, int(round(result.fps)))
    scene.render.fps_base = scene.render.fps / result.fps
    if with_camera and result.K is not None:
        built.camera = _camera(result, name, collection)
        built.camera[ROLE] = "camera"
    return built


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
