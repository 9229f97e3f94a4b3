"""Meshes, vertex groups and collections from numpy arrays (bulk foreach_set only)."""

from __future__ import annotations

import bpy
import numpy as np

# Vertex-group weights are written one bpy call per distinct weight value; quantizing to
# this step keeps the number of calls bounded while staying well inside 1e-4 of the input.
WEIGHT_STEP = 1.0 / 16384.0


def ensure_collection(name: str, parent: bpy.types.Collection | None = None):
    collection = bpy.data.collections.get(name) or bpy.data.collections.new(name)
    parent = parent or bpy.context.scene.collection
    if collection.name not in parent.children:
        parent.children.link(collection)
    return collection


def new_collection(name: str, parent: bpy.types.Collection | None = None):
    """A fresh collection linked under `parent` (default: the scene's); Blender numbers the
    name (name.001, ...) when one of that name exists, so nothing already built is mixed in."""
    collection = bpy.data.collections.new(name)
    (parent or bpy.context.scene.collection).children.link(collection)
    return collection


def remove_collection(collection: bpy.types.Collection) -> None:
    """Remove `collection`, its child collections and all their objects, with the objects'
    data (meshes, armatures, ...) and actions once nothing else uses them."""
    data, actions = [], []
    for obj in collection.all_objects:
        data.append(obj.data)
        for owner in (obj, obj.data, getattr(obj.data, "shape_keys", None)):
            animation = getattr(owner, "animation_data", None)
            if animation is not None and animation.action is not None:
                actions.append(animation.action)
    children = list(collection.children_recursive)
    bpy.data.batch_remove(list(collection.all_objects))
    bpy.data.batch_remove([*children, collection])
    # Shape keys go with their mesh, so the actions are counted after the data is gone.
    bpy.data.batch_remove({block for block in data if block is not None and block.users == 0})
    bpy.data.batch_remove({action for action in actions if action.users == 0})


def select_only(objects, view_layer=None) -> None:
    """Select `objects` and nothing else in `view_layer` (default: the current one), the
    first of them the active object."""
    objects = list(objects)
    view_layer = view_layer or bpy.context.view_layer
    for obj in list(view_layer.objects.selected):
        obj.select_set(False, view_layer=view_layer)
    for obj in objects:
        obj.select_set(True, view_layer=view_layer)
    view_layer.objects.active = objects[0] if objects else None


def mesh_object(name: str, verts: np.ndarray, faces: np.ndarray,
                collection: bpy.types.Collection, smooth: bool = True) -> bpy.types.Object:
    """A mesh object from (V,3) float vertices and (F,3) int triangles."""
    verts = np.ascontiguousarray(verts, dtype=np.float32).reshape(-1, 3)
    faces = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", verts.ravel())
    mesh.loops.add(faces.size)
    mesh.loops.foreach_set("vertex_index", faces.ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(faces), 3, dtype=np.int32))
    mesh.polygons.foreach_set("use_smooth", np.full(len(faces), smooth, dtype=bool))
    mesh.update(calc_edges=True)
    mesh.validate(clean_customdata=False)
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj


def set_vertex_groups(obj: bpy.types.Object, bone_names: list[str], weights: np.ndarray,
                      prune_below: float = 1e-3) -> None:
    """One vertex group per bone from dense (V, J) weights; tiny weights are pruned.

    Blender normalizes armature weights per vertex, so pruning keeps the deformation of a
    vertex equal to that of the renormalized remaining weights.
    """
    weights = np.asarray(weights, dtype=np.float64)
    for j, bone in enumerate(bone_names):
        column = weights[:, j]
        indices = np.flatnonzero(column >= prune_below)
        if indices.size == 0:
            continue
        group = obj.vertex_groups.new(name=bone)
        quantized = np.round(column[indices] / WEIGHT_STEP).astype(np.int64)
        order = np.argsort(quantized, kind="stable")
        values, starts = np.unique(quantized[order], return_index=True)
        for value, chunk in zip(values, np.split(indices[order], starts[1:])):
            group.add(chunk.tolist(), float(value * WEIGHT_STEP), 'REPLACE')


def read_vertex_groups(obj: bpy.types.Object, bone_names: list[str]) -> np.ndarray:
    """Dense (V, J) weights read back from an object's vertex groups (for tests/export)."""
    out = np.zeros((len(obj.data.vertices), len(bone_names)), dtype=np.float64)
    column = {group.index: bone_names.index(group.name) for group in obj.vertex_groups
              if group.name in bone_names}
    for vertex in obj.data.vertices:
        for element in vertex.groups:
            if element.group in column:
                out[vertex.index, column[element.group]] = element.weight
    return out


def add_mesh_cache(obj: bpy.types.Object, pc2_path: str, first_frame: int = 0):
    """Per-frame rest-pose positions from a PC2 file, placed before every other modifier
    so the armature skins the detailed rest shape. Frame k of the cache is Blender frame
    `first_frame + k`."""
    modifier = obj.modifiers.new("Detail", 'MESH_CACHE')
    modifier.cache_format = 'PC2'
    modifier.filepath = pc2_path
    modifier.frame_start = first_frame
    modifier.play_mode = 'SCENE'
    modifier.deform_mode = 'OVERWRITE'
    modifier.interpolation = 'NONE'
    obj.modifiers.move(len(obj.modifiers) - 1, 0)
    return modifier


# Names of the per-frame detail shape keys: DETAIL_KEY_PREFIX + the frame, e.g. detail_0007.
DETAIL_KEY_PREFIX = "detail_"


def add_detail_shape_keys(obj: bpy.types.Object, offsets: np.ndarray, first_frame: int = 0):
    """Per-frame detail as shape keys: a Basis (the mesh as it is) and key k = Basis +
    offsets[k] ((N, V, 3) float, metres), whose value is 1 on Blender frame
    `first_frame + k` and 0 on the frames next to it (constant interpolation), so exactly
    one applies at a time. Shape keys come before every modifier: the armature skins the
    detailed rest shape, as with `add_mesh_cache`. Returns the action."""
    offsets = np.asarray(offsets, dtype=np.float64)
    count = len(obj.data.vertices)
    rest = np.empty(count * 3, dtype=np.float64)
    obj.data.vertices.foreach_get("co", rest)
    if obj.data.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    key = obj.data.shape_keys
    key.use_relative = True
    for k, offset in enumerate(offsets):
        block = obj.shape_key_add(name=f"{DETAIL_KEY_PREFIX}{k:04d}", from_mix=False)
        block.data.foreach_set("co", (rest + offset.ravel()).astype(np.float32))
    action = bpy.data.actions.new(f"{obj.name}_detail")
    slot = action.slots.new(id_type='KEY', name=key.name)
    channelbag = action.layers.new("detail").strips.new(type='KEYFRAME').channelbag(
        slot, ensure=True)
    constant = bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items[
        "CONSTANT"].value
    for k in range(len(offsets)):
        frames = np.array([f for f in (k - 1, k, k + 1) if 0 <= f < len(offsets)])
        values = (frames == k).astype(np.float64)
        curve = channelbag.fcurves.new(
            f'key_blocks["{DETAIL_KEY_PREFIX}{k:04d}"].value', group_name="detail")
        curve.keyframe_points.add(len(frames))
        curve.keyframe_points.foreach_set("co", np.stack(
            [frames + first_frame, values], axis=1).astype(np.float32).ravel())
        curve.keyframe_points.foreach_set("interpolation",
                                          np.full(len(frames), constant, np.int32))
        curve.update()
    key.animation_data_create()
    key.animation_data.action = action
    key.animation_data.action_slot = slot
    return action


def remove_detail(obj: bpy.types.Object) -> bool:
    """Remove the per-frame detail `add_mesh_cache` or `add_detail_shape_keys` gave the
    object (other shape keys stay); True when it had some. An action left without users
    is dropped when the .blend is saved, as for any Blender data."""
    caches = [m for m in obj.modifiers if m.type == 'MESH_CACHE']
    for modifier in caches:
        obj.modifiers.remove(modifier)
    key = obj.data.shape_keys
    blocks = [] if key is None else [b for b in key.key_blocks
                                     if b.name.startswith(DETAIL_KEY_PREFIX)]
    if blocks and len(blocks) == len(key.key_blocks) - 1:  # only the Basis would be left
        obj.shape_key_clear()  # its action is left unused, as Blender leaves it
    else:
        for block in blocks:
            obj.shape_key_remove(block)
    return bool(caches or blocks)


def unique_collection_name(name: str) -> str:
    """`name`, or the first of name.001, name.002, ... no collection has yet: the name
    `new_collection` will get, known before anything is made."""
    if name not in bpy.data.collections:
        return name
    number = 1
    while f"{name}.{number:03d}" in bpy.data.collections:
        number += 1
    return f"{name}.{number:03d}"
