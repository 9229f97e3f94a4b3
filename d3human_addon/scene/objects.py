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
