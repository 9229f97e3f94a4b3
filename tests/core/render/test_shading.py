"""Shading helpers: normals, perspective-correct scalars, face labels, albedo, silhouettes."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.errors import InputError
from d3human_addon.core.render import Camera, Rasterizer
from d3human_addon.core.render.shading import (rasterize_mesh, render_albedo, render_face_labels,
                                               render_normals, render_scalar, render_silhouette,
                                               vertex_normals)

from .conftest import look_at_camera

_CENTRE = np.array([0.1, 0.2, 1.0])


def _sphere(subdivisions=3, radius=0.5):
    s = trimesh.creation.icosphere(subdivisions, radius=radius)
    return torch.tensor(s.vertices + _CENTRE), torch.tensor(s.faces)


def _pixel_rays(cam):
    v, u = torch.meshgrid(torch.arange(cam.height), torch.arange(cam.width), indexing="ij")
    pix = torch.stack([u, v], -1).reshape(-1, 2).double()
    return cam.pixels_to_rays(pix)


def _interior(mask):
    m = torch.nn.functional.pad(mask, (1, 1, 1, 1))
    return m[:, 1:-1, 1:-1] & m[:, :-2, 1:-1] & m[:, 2:, 1:-1] & m[:, 1:-1, :-2] & m[:, 1:-1, 2:]


def test_vertex_normals_of_a_sphere_are_radial():
    verts, faces = _sphere(2)
    n = vertex_normals(verts, faces)
    radial = (verts - torch.tensor(_CENTRE)) / 0.5
    assert ((n * radial).sum(-1) > 0.995).all()
    batched = vertex_normals(torch.stack([verts, verts * 2]), faces)
    assert torch.allclose(batched[0], n) and torch.allclose(batched[1], n)


def test_normals_are_camera_space_and_match_analytic_sphere():
    cams = Camera.stack([look_at_camera((0.6, -3.0, 1.6), _CENTRE, 48, 40, 70.0),
                         look_at_camera((-2.5, 1.0, 0.5), _CENTRE, 48, 40, 70.0)])
    verts, faces = _sphere(3)
    frags = rasterize_mesh(cams, verts, faces, Rasterizer("torch"))
    normals = render_normals(frags, cams, verts)
    origins, dirs = _pixel_rays(cams)
    # Analytic first hit of each ray with the true sphere, and its normal in camera axes.
    oc = origins - torch.tensor(_CENTRE)
    b = (oc * dirs).sum(-1)
    t = -b - (b * b - (oc * oc).sum(-1) + 0.25).clamp_min(0).sqrt()
    n_world = (oc + t[..., None] * dirs) / 0.5
    n_cam = (n_world @ cams.world_to_camera[:, :3, :3].transpose(1, 2)).reshape(2, 40, 48, 3)
    inner = _interior(frags.mask)
    cos = (normals[inner] * n_cam[inner]).sum(-1)
    assert inner.sum() > 400
    assert cos.mean() > math.cos(math.radians(2.0)) and cos.min() > math.cos(math.radians(8.0))
    assert torch.allclose(normals[inner].norm(dim=-1), torch.ones(()).double())
    assert (normals[~frags.mask] == 0).all()
    # The surface faces the camera: OpenCV z (forward) is negative at the disc centre.
    assert normals[0, 20, 24, 2] < -0.9 and normals[1, 20, 24, 2] < -0.9


def test_scalars_are_perspective_correct():
    """A value linear in world x on a steeply tilted plane equals x at each pixel's ray hit."""
    cam = look_at_camera((0.0, -1.2, 1.5), (0.0, 1.0, 0.9), 36, 28, 30.0)
    verts = torch.tensor([[-2.0, 0.0, 0.5], [2.0, 0.0, 0.5], [2.0, 3.0, 1.4], [-2.0, 3.0, 1.4]],
                         dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    frags = rasterize_mesh(cam, verts, faces, Rasterizer("torch"))
    value = render_scalar(frags, verts[:, 0] * 3.0 + verts[:, 1])
    origins, dirs = _pixel_rays(cam)
    normal = torch.cross(verts[1] - verts[0], verts[3] - verts[0], dim=0)
    t = ((verts[0] - origins) @ normal) / (dirs @ normal)
    hit = (origins + t[..., None] * dirs).reshape(1, 28, 36, 3)
    covered = frags.mask
    assert covered.float().mean() > 0.5
    assert torch.allclose(value[covered], (hit[..., 0] * 3.0 + hit[..., 1])[covered], atol=1e-9)
    assert (value[~covered] == 0).all()


def test_face_labels_follow_visible_faces():
    cam = look_at_camera((0.0, -3.0, 1.0), (0.0, 0.0, 1.0), 40, 40, 50.0)
    body = trimesh.creation.box(extents=(0.6, 0.6, 1.2))
    cloth = trimesh.creation.box(extents=(0.8, 0.3, 0.4))
    cloth.apply_translation((0, -0.3, 0.1))
    verts = torch.tensor(np.concatenate([body.vertices, cloth.vertices]) + [0, 0, 1.0])
    faces = torch.tensor(np.concatenate([body.faces, cloth.faces + 8]))
    labels = torch.tensor([1] * 12 + [2] * 12, dtype=torch.int32)
    frags = rasterize_mesh(cam, verts, faces, Rasterizer("torch"))
    image = render_face_labels(frags, labels)
    assert image.dtype == torch.int64 and set(image.unique().tolist()) == {0, 1, 2}
    ids = frags.rast[..., 3].long()
    assert torch.equal(image == 0, ids == 0) and torch.equal(image == 2, ids > 12)
    with pytest.raises(InputError):
        render_face_labels(frags, labels[:5])


def test_albedo_background_and_silhouette():
    cam = look_at_camera((0.6, -3.0, 1.6), _CENTRE, 32, 32, 40.0)
    verts, faces = _sphere(2)
    verts, faces = verts.requires_grad_(True), faces.int()     # int32 faces, as meshes leave the core
    frags = rasterize_mesh(cam, verts, faces, Rasterizer("torch"))
    colors = torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64).expand(verts.shape[0], 3)
    hard = render_albedo(frags, colors, background=1.0, antialias=False)
    assert torch.allclose(hard[frags.mask], torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64))
    assert (hard[~frags.mask] == 1.0).all()
    soft = render_albedo(frags, colors, background=1.0)
    sil = render_silhouette(frags)
    assert sil.min() >= 0 and sil.max() <= 1 and ((sil > 0) & (sil < 1)).any()
    # Antialiased albedo over a constant background is the silhouette-weighted blend.
    blend = sil[..., None] * torch.tensor([0.2, 0.5, 0.9], dtype=torch.float64) + (1 - sil[..., None])
    assert torch.allclose(soft, blend, atol=1e-12)
    soft.sum().backward()
    assert verts.grad.abs().sum() > 0
