"""Gradients of interpolate / rasterize / antialias against finite differences (float64)."""
from __future__ import annotations

import torch

from d3human_addon.core.render import antialias, interpolate, rasterize

# Two overlapping triangles with depth and perspective (w != 1); at 9x11 no pixel centre lies
# within 1.6e-3 (ndc) of an edge, so finite differences (eps 1e-6) never change coverage.
_CLIP = torch.tensor([[-0.71, -0.63, 0.2, 1.0], [0.83, -0.52, 0.3, 1.3], [0.07, 0.79, 0.1, 0.9],
                      [-0.37, -0.13, -0.1, 1.1], [0.61, 0.23, 0.0, 1.2], [-0.43, 0.67, 0.05, 1.0]],
                     dtype=torch.float64)
_FACES = torch.tensor([[0, 1, 2], [3, 4, 5]])
_RES = (9, 11)


def _attr():
    g = torch.Generator().manual_seed(0)
    return torch.rand(6, 2, generator=g, dtype=torch.float64)


def test_interpolate_gradcheck_wrt_attributes():
    rast = rasterize(_CLIP, _FACES, _RES, backend="torch")
    attr = _attr().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a: interpolate(a, rast, _FACES, backend="torch"), (attr,))
    batched = torch.stack([_attr(), 2 * _attr()]).requires_grad_(True)
    rast2 = rasterize(torch.stack([_CLIP, _CLIP]), _FACES, _RES, backend="torch")
    assert torch.autograd.gradcheck(lambda a: interpolate(a, rast2, _FACES, backend="torch"), (batched,))


def test_rasterize_interpolate_gradcheck_wrt_clip_positions():
    clip = _CLIP.clone().requires_grad_(True)
    attr = _attr()

    def render(c):
        rast = rasterize(c, _FACES, _RES, backend="torch")
        return torch.cat([rast[..., :3], interpolate(attr, rast, _FACES, backend="torch")], -1)

    assert torch.autograd.gradcheck(render, (clip,), atol=1e-6)


def test_antialias_gradcheck_wrt_clip_positions_and_colors():
    clip = _CLIP.clone().requires_grad_(True)
    attr = _attr().requires_grad_(True)

    def render(c, a):
        rast = rasterize(c, _FACES, _RES, backend="torch")
        return antialias(interpolate(a, rast, _FACES, backend="torch"), rast, c, _FACES, backend="torch")

    assert torch.autograd.gradcheck(render, (clip, attr), atol=1e-6)
    rast = rasterize(_CLIP, _FACES, _RES, backend="torch")
    plain = interpolate(_attr(), rast, _FACES, backend="torch")
    assert (render(_CLIP, _attr()) != plain).any(-1).sum() > 10  # the check exercised blending
    # And the silhouette really does move with the vertices.
    render(clip, attr).sum().backward()
    assert clip.grad[:, :2].abs().sum() > 0
