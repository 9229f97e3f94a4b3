"""Diffuse lighting of rendered normals: second-order spherical harmonics (9 per channel).

A Lambertian surface under any distant light is shaded, to within a few per cent, by a
quadratic polynomial of its normal (Ramamoorthi & Hanrahan 2001), so `albedo * shade(n)`
models an image's shading with 27 numbers. With them, how the shading of a surface changes
is evidence of its normals, where no normal map exists.

    light = SphericalHarmonicsLight()          # starts at shade = 1: the albedo alone
    rgb = albedo * light(world_normals)
"""

from __future__ import annotations

import torch

SH_TERMS = 9


def sh_basis(normals: torch.Tensor) -> torch.Tensor:
    """(..., 9) the unnormalized real spherical harmonics of bands 0-2 of unit `normals`
    (..., 3): 1, x, y, z, xy, yz, xz, x^2 - y^2, 3 z^2 - 1."""
    x, y, z = normals.unbind(-1)
    return torch.stack([torch.ones_like(x), x, y, z, x * y, y * z, x * z, x * x - y * y,
                        3 * z * z - 1], -1)


class SphericalHarmonicsLight(torch.nn.Module):
    """Learnable diffuse lighting, the same for every pixel and frame.

    Attributes:
        coefficients: (9, 3) float32, per RGB channel, of `sh_basis`; starts as a constant
            1 (shade = 1 everywhere).
    """

    def __init__(self):
        super().__init__()
        start = torch.zeros(SH_TERMS, 3)
        start[0] = 1.0
        self.coefficients = torch.nn.Parameter(start)

    def forward(self, normals: torch.Tensor) -> torch.Tensor:
        """(..., 3) non-negative shade of unit world-space `normals` (..., 3)."""
        return (sh_basis(normals) @ self.coefficients).clamp_min(0.0)
