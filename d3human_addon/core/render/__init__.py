"""core.render: differentiable rasterizer (torch / nvdiffrast backends), cameras, shading.

Conventions (axes, pixel centres, clip space, Blender cameras): docs/conventions.md.
"""
from .camera import Camera, from_blender, to_blender
from .rasterizer import (Rasterizer, antialias, get_rasterizer, interpolate, nvdiffrast_available,
                         rasterize)
from .shading import (Fragments, rasterize_mesh, render_albedo, render_face_labels, render_normals,
                      render_scalar, render_silhouette, vertex_normals)

__all__ = ["Camera", "Fragments", "Rasterizer", "antialias", "from_blender", "get_rasterizer",
           "interpolate", "nvdiffrast_available", "rasterize", "rasterize_mesh", "render_albedo",
           "render_face_labels", "render_normals", "render_scalar", "render_silhouette",
           "to_blender", "vertex_normals"]
