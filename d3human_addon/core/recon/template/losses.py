"""Loss terms of stage 1 (template), each a small function with an exact contract.

Image terms take rendered and target images of one batch of frames, (B, H, W[, C]) float32,
OpenCV row order; every term is a mean, so weights in profiles.toml are comparable across
resolutions. Regularizers follow the paper (eikonal, hole opening, hole regularization).
"""

from __future__ import annotations

import torch

from ...geometry.hmsdf import BODY, CLOTH
from ...geometry.tetgrid import TetGrid
from .hull import dilate_masks

# Huber transition of the hole terms, in hmSDF units (hmSDF lives in [-clamp, clamp]).
HUBER_DELTA = 0.1
# hmSDF values within this of 0 count as "on the cut" for the hole regularization.
CUT_BAND = 0.25


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of `values` over `mask` (same leading shape); 0 (with a graph) when it is empty."""
    mask = mask.to(values.dtype)
    while mask.dim() < values.dim():
        mask = mask.unsqueeze(-1)
    count = mask.sum() * (values.numel() / max(mask.numel(), 1))
    return (values * mask).sum() / count.clamp_min(1.0)


def mask_loss(silhouette: torch.Tensor, person: torch.Tensor) -> torch.Tensor:
    """MSE between the antialiased silhouette and the person mask.

    Args:
        silhouette: (B, H, W) float32 in [0, 1], antialiased coverage of the clothed surface.
        person: (B, H, W) float32 in [0, 1], target coverage (label > 0, area-resampled).
    """
    return ((silhouette - person) ** 2).mean()


def rgb_loss(rendered: torch.Tensor, image: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """L1 between the rendered albedo and the input image on `valid` pixels.

    Args:
        rendered: (B, H, W, 3) float32 albedo in [0, 1].
        image: (B, H, W, 3) float32 RGB in [0, 1].
        valid: (B, H, W) bool, pixels covered by both the rendering and the person mask.
    """
    return _masked_mean((rendered - image).abs(), valid)


def normal_loss(rendered: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """1 - cos between rendered and target normals, both in camera space (OpenCV axes).

    Comparing in camera space is what makes a moving camera correct (world-space comparison is
    only right for an identity camera rotation).

    Args:
        rendered: (B, H, W, 3) float32 interpolated vertex normals (not necessarily unit).
        target: (B, H, W, 3) float32 unit normals, zero where the map has none.
        valid: (B, H, W) bool, covered pixels where the target is a unit vector.
    """
    unit = rendered / rendered.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return _masked_mean(1.0 - (unit * target).sum(-1), valid)


def hmsdf_label_loss(rendered_hm: torch.Tensor, labels: torch.Tensor, covered: torch.Tensor,
                     clamp: float, band: int = 0) -> torch.Tensor:
    """Rendered hmSDF against the clothing/body labels, L1, half weight each side.

    The whole watertight surface is rendered at once, so the label a pixel sees is the label
    of the front-most surface: occlusion-aware by construction. Both sides train the hmSDF
    (the authors' release detached the body side, so body pixels never pushed it).

    Args:
        rendered_hm: (B, H, W) float32 interpolated hmSDF (positive clothing).
        labels: (B, H, W) int64 label map (0 background, BODY, CLOTH), nearest-resampled.
        covered: (B, H, W) bool, pixels the rendering covers.
        clamp: target magnitude: clothing pixels aim at +clamp, body pixels at -clamp.
        band: pixels within this many (Chebyshev distance) of the other label are left out:
            an estimated parsing is least sure at the seam between garment and skin.
    """
    cloth = covered & (labels == CLOTH)
    body = covered & (labels == BODY)
    if band > 0:
        cloth, body = (cloth & ~dilate_masks(labels == BODY, band),
                       body & ~dilate_masks(labels == CLOTH, band))
    return 0.5 * (_masked_mean((rendered_hm - clamp).abs(), cloth)
                  + _masked_mean((rendered_hm + clamp).abs(), body))


def skin_loss(verts: torch.Tensor, hm: torch.Tensor, closest: torch.Tensor,
              distance: torch.Tensor, reach: float) -> torch.Tensor:
    """Mean squared distance, in cm^2, from the body side of the surface to the body model.

    Args:
        verts: (S, 3) float32 canonical surface points, metres (differentiable).
        hm: (S,) float32 hmSDF of the points (negative: body).
        closest: (S, 3) float32 closest points on the body model's surface (no gradient).
        distance: (S,) float32 unsigned distance to them, metres; points farther than
            `reach` are not skin the body model describes (hair, a skirt's inside) and do
            not count.
    """
    keep = (hm.detach() < 0) & (distance < reach)
    return _masked_mean((1e4 * (verts - closest) ** 2).sum(-1), keep)


def tet_gradient_operator(grid: TetGrid) -> torch.Tensor:
    """Per-tet matrices G with grad(sdf) = G @ (s_1 - s_0, s_2 - s_0, s_3 - s_0).

    Computed on the undeformed grid once: the SDF is linear inside each tetrahedron.

    Returns:
        (T, 3, 3) float32 (1 / metres).
    """
    corners = grid.verts[grid.tets].double()                          # (T, 4, 3)
    edges = corners[:, 1:] - corners[:, :1]                          # (T, 3, 3) rows = edges
    return torch.linalg.inv(edges).float()


def eikonal_loss(sdf: torch.Tensor, grid: TetGrid, gradient_op: torch.Tensor) -> torch.Tensor:
    """Mean over tetrahedra of (|grad sdf| - 1)^2, the per-tet linear gradient.

    Args:
        sdf: (Vt,) float32 per-vertex SDF, metres.
        grid: the TetGrid; gradient_op: `tet_gradient_operator(grid)`.
    """
    s = sdf[grid.tets]                                                # (T, 4)
    ds = (s[:, 1:] - s[:, :1]).unsqueeze(-1)                         # (T, 3, 1)
    grad = (gradient_op @ ds).squeeze(-1)
    return ((grad.norm(dim=-1) - 1.0) ** 2).mean()


def _huber(x: torch.Tensor, delta: float = HUBER_DELTA) -> torch.Tensor:
    return torch.nn.functional.huber_loss(x, torch.zeros_like(x), reduction="none", delta=delta)


def hole_opening_loss(hm: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """Paper's "encourage hole opening": Huber(hm + margin) over vertices with
    hm >= -margin, mean (the paper's margin is 0).

    Pulls clothing values towards the cut so the garment only extends where the labels hold
    it, which lets openings (neck, sleeves, waist) form.

    Args:
        hm: (S,) float32 hmSDF on the surface vertices.
        margin: how far below the cut clothing is pulled; above 0, clothing that no label
            holds turns to body.
    """
    return _masked_mean(_huber(hm + margin), hm.detach() >= -margin)


def hole_regularization_loss(hm: torch.Tensor, visible: torch.Tensor,
                             epsilon: float) -> torch.Tensor:
    """Paper's "regularize holes": Huber(hm - epsilon) over visible vertices on the cut, mean.

    Keeps visible vertices near the cut slightly on the clothing side, so openings do not
    grow past what the images show.

    Args:
        hm: (S,) float32 hmSDF on the surface vertices.
        visible: (S,) bool, vertices of faces seen in this step's frames.
        epsilon: the small positive target.
    """
    near_cut = visible & (hm.detach().abs() < CUT_BAND)
    return _masked_mean(_huber(hm - epsilon), near_cut)
