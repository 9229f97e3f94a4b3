"""Images the reconstruction compares with its inputs, built on the rasterizer.

Rasterize once per mesh and view (`rasterize_mesh`), then derive any of: camera-space normals,
interpolated per-vertex scalars (hmSDF), per-face labels, albedo and the antialiased silhouette.
Every image is (B, H, W, ...) in OpenCV row order (row 0 = top of the photo), background 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import InputError
from .camera import Camera
from .rasterizer import Rasterizer, get_rasterizer


@dataclass(frozen=True, eq=False)
class Fragments:
    """One rasterization of a mesh, shared by the render_* helpers.

    Attributes:
        rast: (B, H, W, 4) float, (u, v, z/w, face_id + 1), see `rasterizer.rasterize`.
        clip_pos: (B, V, 4) float, the rasterized clip positions (gradients flow back through it).
        faces: (F, 3) int32/int64, the tensor that was rasterized.
        rasterizer: the Rasterizer that produced rast (the same backend must antialias).
    """

    rast: torch.Tensor
    clip_pos: torch.Tensor
    faces: torch.Tensor
    rasterizer: Rasterizer

    @property
    def mask(self) -> torch.Tensor:
        """(B, H, W) bool, pixels covered by the mesh (hard, no gradient)."""
        return self.rast[..., 3] > 0

    def antialias(self, image: torch.Tensor) -> torch.Tensor:
        """Antialias a (B, H, W, C) image rendered from these fragments (see `Rasterizer.antialias`)."""
        return self.rasterizer.antialias(image, self.rast, self.clip_pos, self.faces)


def rasterize_mesh(camera: Camera, verts: torch.Tensor, faces: torch.Tensor,
                   rasterizer: Rasterizer | None = None) -> Fragments:
    """Project world-space vertices with `camera` and rasterize at the camera's resolution.

    Args:
        camera: N cameras (N = B, or 1, or B = 1 for one mesh in N views).
        verts: (V, 3) or (B, V, 3) float, metres, world space (differentiable).
        faces: (F, 3) int32/int64, same device as verts.
        rasterizer: defaults to the shared "auto" rasterizer.
    Returns:
        Fragments with batch max(B, N).
    """
    rasterizer = rasterizer or get_rasterizer("auto")
    clip = camera.project_to_clip(verts)
    if rasterizer.backend_for(clip.device) == "nvdiffrast":
        clip = clip.float()
    rast = rasterizer.rasterize(clip, faces, camera.resolution)
    # Keep the caller's faces tensor: the rasterizer caches edge topology per faces object.
    return Fragments(rast, clip, faces, rasterizer)


def vertex_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals (outward for faces wound counter-clockwise from outside).

    Args:
        verts: (V, 3) or (B, V, 3) float, any length unit.
        faces: (F, 3) int32/int64.
    Returns:
        Same shape as verts, unit length (zero for vertices in no face or only degenerate faces).
    """
    if verts.dim() not in (2, 3) or verts.shape[-1] != 3:
        raise InputError(f"vertex_normals: verts must be (V, 3) or (B, V, 3), got {tuple(verts.shape)}")
    squeeze = verts.dim() == 2
    v = verts.unsqueeze(0) if squeeze else verts
    f = faces.long()
    a, b, c = v[:, f[:, 0]], v[:, f[:, 1]], v[:, f[:, 2]]
    # The cross product's length is twice the face area: summing it weights faces by area.
    fn = torch.cross(b - a, c - a, dim=-1)                      # (B, F, 3)
    n = torch.zeros_like(v)
    for corner in range(3):
        n = n.index_add(1, f[:, corner], fn)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-20)
    return n[0] if squeeze else n


def render_normals(frags: Fragments, camera: Camera, verts: torch.Tensor,
                   antialias: bool = False) -> torch.Tensor:
    """Camera-space unit normals (OpenCV camera axes: x right, y down, z forward).

    Args:
        frags: from rasterize_mesh(camera, verts, faces).
        camera: the same camera.
        verts: (V, 3) or (B, V, 3) float, metres, world space (the posed mesh that was rasterized).
        antialias: blend at silhouettes (then normals there are no longer unit length).
    Returns:
        (B, H, W, 3) float, unit normals where covered, 0 elsewhere. A surface facing the camera has
        negative z. Stored in images as RGB = (n + 1) / 2 (sequence folder contract).
    """
    n_world = vertex_normals(verts, frags.faces)
    R = camera.world_to_camera[:, :3, :3].to(n_world.device, n_world.dtype)
    n_cam = (n_world.unsqueeze(0) if n_world.dim() == 2 else n_world) @ R.transpose(1, 2)
    img = frags.rasterizer.interpolate(n_cam, frags.rast, frags.faces)
    # Interpolated unit vectors are shorter than one; renormalize, keep the background at zero.
    img = img / img.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    img = img * frags.mask[..., None].to(img.dtype)
    return frags.antialias(img) if antialias else img


def render_scalar(frags: Fragments, values: torch.Tensor, antialias: bool = False) -> torch.Tensor:
    """Per-vertex scalars (e.g. hmSDF) interpolated into the image.

    Args:
        frags: fragments of the mesh the values belong to.
        values: (V,) or (B, V) float.
        antialias: blend at silhouettes (with the background value 0).
    Returns:
        (B, H, W) float, 0 where empty; differentiable in values (and positions through rast).
    """
    if values.dim() not in (1, 2):
        raise InputError(f"render_scalar: values must be (V,) or (B, V), got {tuple(values.shape)}")
    img = frags.rasterizer.interpolate(values[..., None], frags.rast, frags.faces)
    return (frags.antialias(img) if antialias else img)[..., 0]


def render_face_labels(frags: Fragments, face_labels: torch.Tensor) -> torch.Tensor:
    """Integer label image from a per-face label (e.g. 1 body, 2 clothing).

    Args:
        frags: fragments of the mesh.
        face_labels: (F,) integer tensor, labels >= 1 (0 is reserved for the background).
    Returns:
        (B, H, W) int64, the visible face's label, 0 where empty. Not differentiable.
    """
    if face_labels.dim() != 1 or face_labels.shape[0] != frags.faces.shape[0]:
        raise InputError(f"render_face_labels: face_labels must be ({frags.faces.shape[0]},), got "
                         f"{tuple(face_labels.shape)}")
    ids = frags.rast[..., 3].detach().long()
    table = torch.cat([face_labels.new_zeros(1), face_labels]).long().to(ids.device)
    return table[ids]


def render_albedo(frags: Fragments, colors: torch.Tensor, background: float = 0.0,
                  antialias: bool = True) -> torch.Tensor:
    """Per-vertex colours interpolated, composited over a constant background.

    Args:
        frags: fragments of the mesh.
        colors: (V, C) or (B, V, C) float, linear RGB in [0, 1] usually.
        background: value of empty pixels.
        antialias: blend at silhouettes (default; needed for gradients w.r.t. positions there).
    Returns:
        (B, H, W, C) float.
    """
    img = frags.rasterizer.interpolate(colors, frags.rast, frags.faces)
    if background != 0.0:
        img = torch.where(frags.mask[..., None], img, torch.full_like(img, background))
    return frags.antialias(img) if antialias else img


def render_silhouette(frags: Fragments) -> torch.Tensor:
    """Antialiased coverage mask, differentiable with respect to vertex positions.

    Returns:
        (B, H, W) float in [0, 1]; 1 inside, 0 outside, fractional on silhouette pixels.
    """
    hard = frags.mask[..., None].to(frags.clip_pos.dtype)
    return frags.antialias(hard)[..., 0]
