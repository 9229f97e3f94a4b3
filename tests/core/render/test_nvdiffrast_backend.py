"""The nvdiffrast backend agrees with the torch backend (CUDA with nvdiffrast only)."""
from __future__ import annotations

import pytest
import torch
import trimesh

from d3human_addon.core.render import Rasterizer, nvdiffrast_available
from d3human_addon.core.render.shading import rasterize_mesh, render_silhouette

from .conftest import look_at_camera

pytestmark = pytest.mark.skipif(not nvdiffrast_available(), reason="needs CUDA and nvdiffrast")


def _scene():
    a = trimesh.creation.icosphere(4, radius=0.45)
    b = trimesh.creation.box(extents=(1.0, 0.4, 0.8))
    b.apply_translation((0.2, 0.5, 0.1))
    verts = torch.tensor(list(a.vertices) + list(b.vertices), dtype=torch.float32) + torch.tensor([0, 0, 1.0])
    faces = torch.cat([torch.tensor(a.faces), torch.tensor(b.faces) + len(a.vertices)])
    return verts.cuda(), faces.cuda()


@pytest.mark.parametrize("width,height", [(64, 64), (96, 48)])
def test_backends_agree(width, height):
    verts, faces = _scene()
    cam = look_at_camera((0.5, -3.0, 1.4), (0.0, 0.0, 1.0), width, height, 1.6 * width).to("cuda",
                                                                                          torch.float32)
    results = {}
    for backend in ("torch", "nvdiffrast"):
        r = Rasterizer(backend)
        clip = cam.project_to_clip(verts).float()
        rast = r.rasterize(clip, faces, cam.resolution)
        attr = torch.cat([verts, verts.square()], -1)
        results[backend] = rast, r.interpolate(attr, rast, faces)
    (rt, it), (rn, inv) = results["torch"], results["nvdiffrast"]
    same = rt[..., 3] == rn[..., 3]
    assert same.float().mean() >= 0.999
    assert (it[same] - inv[same]).abs().max() < 1e-4
    assert (rt[..., 2][same] - rn[..., 2][same]).abs().max() < 1e-4


def test_nvdiffrast_silhouette_has_position_gradients():
    verts, faces = _scene()
    cam = look_at_camera((0.5, -3.0, 1.4), (0.0, 0.0, 1.0), 64, 64, 100.0).to("cuda", torch.float32)
    v = verts.clone().requires_grad_(True)
    sil = {b: render_silhouette(rasterize_mesh(cam, v, faces, Rasterizer(b))) for b in ("torch", "nvdiffrast")}
    assert (sil["torch"] - sil["nvdiffrast"]).abs().mean() < 0.01
    sil["nvdiffrast"].sum().backward()
    assert v.grad.abs().sum() > 0
