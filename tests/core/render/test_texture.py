"""Texture baking from views of a coloured sphere rendered by our rasterizer."""

import math

import numpy as np
import torch
import trimesh

from d3human_addon.core.render.camera import Camera
from d3human_addon.core.render.shading import rasterize_mesh, render_albedo
from d3human_addon.core.render.texture import bake_texture, unwrap


def look_at(eye):
    eye = np.asarray(eye, float)
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    w2c = np.eye(4)
    w2c[:3, :3] = np.stack([right, down, forward])
    w2c[:3, 3] = -w2c[:3, :3] @ eye
    return w2c


def test_unwrap_gives_uvs_in_the_unit_square_per_corner():
    mesh = trimesh.creation.icosphere(2)
    uvs = unwrap(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    assert uvs.shape == (len(mesh.faces) * 3, 2)
    assert uvs.min() >= 0 and uvs.max() <= 1


def test_baked_texture_reproduces_the_colours_seen_in_the_frames():
    mesh = trimesh.creation.icosphere(3, radius=0.3)
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    colors = np.clip((verts / 0.3 + 1) / 2, 0, 1)  # a smooth colour field on the sphere
    size = 96
    K = torch.tensor([[110.0, 0, 47.5], [0, 110.0, 47.5], [0, 0, 1]])
    views = [look_at([1.5 * math.cos(a), 1.5 * math.sin(a), 0.4 * (-1) ** k])
             for k, a in enumerate(np.linspace(0, 2 * math.pi, 6, endpoint=False))]
    camera = Camera(K.expand(len(views), 3, 3), torch.from_numpy(np.stack(views)).float(),
                    size, size)
    v, f = torch.from_numpy(verts).float(), torch.from_numpy(faces)
    with torch.no_grad():
        frags = rasterize_mesh(camera, v, f)
        images = render_albedo(frags, torch.from_numpy(colors).float(), antialias=False)
    images = (images.numpy() * 255).round().astype(np.uint8)
    posed = np.repeat(verts[None], len(views), axis=0)
    baked = bake_texture(verts, faces, posed, [(verts, faces)] * len(views), images, camera,
                         size=128)
    assert baked.coverage > 0.9
    # Sample the texture at each face centre's UV and compare with the true colour there.
    uv = baked.loop_uvs.reshape(-1, 3, 2).mean(axis=1)
    col = np.clip((uv[:, 0] * 128 - 0.5).round().astype(int), 0, 127)
    row = np.clip(((1 - uv[:, 1]) * 128 - 0.5).round().astype(int), 0, 127)
    got = baked.image[row, col] / 255.0
    truth = colors[faces].mean(axis=1)
    assert np.median(np.abs(got - truth)) < 0.03
    assert np.mean(np.abs(got - truth).max(axis=1) < 0.1) > 0.95
