"""Image-textured Principled BSDF materials and UV layers (bulk foreach_set)."""

from __future__ import annotations

import bpy
import numpy as np


def set_uvs(obj, loop_uvs: np.ndarray, name: str = "UVMap") -> None:
    """UV coordinates per face corner: (F*3, 2) float in [0, 1], in face-loop order."""
    mesh = obj.data
    layer = mesh.uv_layers.get(name) or mesh.uv_layers.new(name=name)
    loop_uvs = np.ascontiguousarray(loop_uvs, dtype=np.float32).reshape(-1, 2)
    if len(loop_uvs) != len(mesh.loops):
        raise ValueError(f"{obj.name}: {len(loop_uvs)} UVs for {len(mesh.loops)} loops")
    layer.data.foreach_set("uv", loop_uvs.ravel())


def image_material(name: str, image_path: str) -> bpy.types.Material:
    """A Principled BSDF whose base colour is the image at `image_path` (kept external,
    next to the .blend, so it survives export)."""
    material = bpy.data.materials.new(name)
    if material.node_tree is None:  # Blender < 5.0 creates node-less materials
        material.use_nodes = True
    nodes = material.node_tree.nodes
    bsdf = next(node for node in nodes if node.type == 'BSDF_PRINCIPLED')
    bsdf.inputs["Roughness"].default_value = 0.8
    texture = nodes.new('ShaderNodeTexImage')
    texture.image = bpy.data.images.load(image_path, check_existing=True)
    texture.image.reload()  # a rebuild may have rewritten the file an image already shows
    texture.location = (bsdf.location.x - 350, bsdf.location.y)
    material.node_tree.links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    return material


def assign_material(obj, material) -> None:
    obj.data.materials.clear()
    obj.data.materials.append(material)
