"""Diffuse lighting by second-order spherical harmonics."""

import math

import torch

from d3human_addon.core.render.lighting import SphericalHarmonicsLight, sh_basis


def unit_normals(count=4000, seed=0):
    n = torch.randn(count, 3, generator=torch.Generator().manual_seed(seed))
    return n / n.norm(dim=-1, keepdim=True)


def test_the_basis_at_the_axes_and_the_start_is_no_shading():
    basis = sh_basis(torch.eye(3))
    expected = torch.tensor([[1, 1, 0, 0, 0, 0, 0, 1, -1],
                             [1, 0, 1, 0, 0, 0, 0, -1, -1],
                             [1, 0, 0, 1, 0, 0, 0, 0, 2]], dtype=torch.float32)
    assert torch.equal(basis, expected)
    assert torch.equal(SphericalHarmonicsLight()(unit_normals(10)), torch.ones(10, 3))


def test_a_lambertian_sun_and_sky_are_shaded_within_a_few_per_cent():
    """Lambert's cosine law under a sun (clamped n . l) plus a uniform sky is what the nine
    terms approximate; fitted by the module's own optimiser, they reproduce it to a few per
    cent of its range."""
    normals = unit_normals()
    sun = torch.tensor([0.3, -0.5, 0.8])
    sun = sun / sun.norm()
    truth = (0.3 + 0.9 * (normals @ sun).clamp_min(0))[:, None] * torch.tensor([1.0, 0.9, 0.7])
    light = SphericalHarmonicsLight()
    opt = torch.optim.Adam(light.parameters(), lr=0.05)
    for _ in range(600):
        opt.zero_grad()
        ((light(normals) - truth) ** 2).mean().backward()
        opt.step()
    error = (light(normals) - truth).abs().detach()
    span = float(truth.max() - truth.min())
    # (Least squares leaves 2.7% on average, 8.8% at worst: the bands above 2.)
    assert float(error.mean()) < 0.035 * span and float(error.max()) < 0.1 * span
    # The band-1 terms point at the sun.
    direction = light.coefficients.detach()[1:4, 0]
    assert math.degrees(math.acos(float(direction @ sun / direction.norm()))) < 3
