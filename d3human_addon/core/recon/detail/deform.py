"""Non-rigid detail deformation of stage 2: per-frame canonical offsets from two MLPs.

    x_t = x + D(E(x), h_t)          then LBS to frame t          (paper, "Deformation Fields")

x is a canonical template vertex (metres), E a sinusoidal positional encoding of x, h_t a
learned per-frame latent code, D an MLP whose last layer starts near zero, so step 0
reproduces the stage-1 templates. With `knot_spacing` > 0, h_t is a uniform cubic B-spline
over time plus a slower per-frame part (as the motion residuals, shared/pose.py): a step
that draws a few frames then moves the codes of the frames around them too, which is what
keeps every frame of a long clip improving. Clothing and body have separate networks and
separate codes (the authors' release shared one network by mistake; garments and skin move
differently). Offsets are bounded by `max_offset` (tanh), so no step can throw a vertex away.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ..shared.pose import FREE_SCALE, spline_basis

# The network's raw output is in centimetres: with Adam, every weight moves by about the
# learning rate per step, so a raw output in metres would jump by centimetres in the first
# steps; in millimetres a step moves a vertex by a fraction of a millimetre.
OUTPUT_SCALE = 1e-2
# Scale of the last layer's initial weights: offsets start at ~1e-6 m, yet every parameter
# (codes included) gets a gradient from the first step.
LAST_LAYER_INIT = 1e-3
LATENT_INIT_STD = 0.01


def positional_encoding(points: torch.Tensor, frequencies: int) -> torch.Tensor:
    """NeRF-style encoding [x, sin(2^k pi x), cos(2^k pi x)], k = 0 .. frequencies - 1.

    Args:
        points: (P, 3) float32, normalized coordinates (about [-1, 1]).
        frequencies: number of octaves L.
    Returns:
        (P, 3 + 6 L) float32.
    """
    if frequencies <= 0:
        return points
    scales = (2.0 ** torch.arange(frequencies, dtype=points.dtype, device=points.device)) * math.pi
    angles = (points[:, None, :] * scales[None, :, None]).reshape(points.shape[0], -1)
    return torch.cat([points, torch.sin(angles), torch.cos(angles)], dim=1)


def encoding_size(frequencies: int) -> int:
    return 3 + 6 * max(frequencies, 0)


class DeformationField(nn.Module):
    """MLP (encoded canonical point, frame code) -> bounded canonical offset.

    The first layer is split into a point part and a code part, so the point part is computed
    once for all frames of a batch and the code part once per frame.

    Args:
        frequencies: octaves of the positional encoding.
        latent_dim: size of a frame code. width, layers: hidden width and hidden layer count.
        max_offset: bound of each offset coordinate, metres.
        generator: seeds the initialization (deterministic on CPU).
    """

    def __init__(self, frequencies: int, latent_dim: int, width: int, layers: int,
                 max_offset: float, generator: torch.Generator | None = None):
        super().__init__()
        self.frequencies = int(frequencies)
        self.max_offset = float(max_offset)
        self.point_in = nn.Linear(encoding_size(frequencies), width)
        self.code_in = nn.Linear(latent_dim, width, bias=False)
        self.hidden = nn.ModuleList(nn.Linear(width, width) for _ in range(max(layers - 1, 0)))
        self.out = nn.Linear(width, 3)
        self._init(generator)

    @torch.no_grad()
    def _init(self, generator) -> None:
        for layer in [self.point_in, self.code_in, *self.hidden]:
            bound = math.sqrt(6.0 / layer.in_features)          # He-uniform for SiLU
            layer.weight.uniform_(-bound, bound, generator=generator)
            if layer.bias is not None:
                layer.bias.zero_()
        bound = LAST_LAYER_INIT / math.sqrt(self.out.in_features)
        self.out.weight.uniform_(-bound, bound, generator=generator)
        self.out.bias.zero_()

    def point_features(self, encoded: torch.Tensor) -> torch.Tensor:
        """(P, E) encoded points -> (P, width) first-layer point part (shared by frames)."""
        return self.point_in(encoded)

    def forward(self, encoded: torch.Tensor, codes: torch.Tensor,
                point_features: torch.Tensor | None = None,
                bound: torch.Tensor | None = None) -> torch.Tensor:
        """Offsets of every point in every frame of a batch.

        Args:
            encoded: (P, E) float32 `positional_encoding` of the canonical points.
            codes: (B, C) float32 frame codes.
            point_features: optional `point_features(encoded)` computed before.
            bound: optional (P, 1) float32 per-point bound, metres (default max_offset).
        Returns:
            (B, P, 3) float32 canonical offsets, metres, |offset| < bound per axis.
        """
        base = self.point_features(encoded) if point_features is None else point_features
        x = nn.functional.silu(base[None] + self.code_in(codes)[:, None])
        for layer in self.hidden:
            x = nn.functional.silu(layer(x))
        raw = self.out(x) * OUTPUT_SCALE
        limit = self.max_offset if bound is None else bound
        return limit * torch.tanh(raw / limit)


def normalize_points(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(centre (3,), half extent scalar) mapping the points' bounding box into [-1, 1]^3."""
    lo, hi = points.min(0).values, points.max(0).values
    return (lo + hi) * 0.5, ((hi - lo).max() * 0.5).clamp_min(1e-6)


class DetailModel(nn.Module):
    """The two deformation fields with their per-frame codes, over fixed templates.

    Args:
        cloth_verts, body_verts: (Vc, 3), (Vb, 3) float32 canonical templates, metres.
        frames: number of frames N (one code per frame and field).
        frequencies, latent_dim, width, layers, max_offset: see DeformationField.
        seed: initialization seed.
        cloth_bound: optional (Vc,) float32 per-vertex offset bound of the clothing, metres
            (loose clothing gets room to swing; default max_offset everywhere).
        knot_spacing: frames between the codes' spline knots; 0: a free code per frame.
    Attributes:
        cloth_codes, body_codes: (N, C) float32 learnable frame codes (with a spline: the
            per-frame part, divided by FREE_SCALE).
        cloth_code_knots, body_code_knots: (K, C) the spline's control codes, or None.
    """

    def __init__(self, cloth_verts: torch.Tensor, body_verts: torch.Tensor, frames: int,
                 frequencies: int, latent_dim: int, width: int, layers: int,
                 max_offset: float, seed: int = 0, cloth_bound: torch.Tensor | None = None,
                 knot_spacing: float = 0.0):
        super().__init__()
        gen = torch.Generator().manual_seed(int(seed))
        self.register_buffer("cloth_bound", None if cloth_bound is None
                             else cloth_bound.float().reshape(-1, 1), persistent=False)
        self.cloth = DeformationField(frequencies, latent_dim, width, layers, max_offset, gen)
        self.body = DeformationField(frequencies, latent_dim, width, layers, max_offset, gen)
        self.register_buffer("code_basis", spline_basis(frames, knot_spacing)
                             if knot_spacing > 0 else None, persistent=False)

        def codes(count: int) -> nn.Parameter:
            return nn.Parameter(torch.randn(count, latent_dim, generator=gen) * LATENT_INIT_STD)

        if self.code_basis is None:
            self.cloth_codes, self.body_codes = codes(frames), codes(frames)
            self.cloth_code_knots = self.body_code_knots = None
        else:
            # The spline starts as random as free codes do; the per-frame parts at zero.
            knots = self.code_basis.shape[1]
            self.cloth_code_knots, self.body_code_knots = codes(knots), codes(knots)
            self.cloth_codes = nn.Parameter(torch.zeros(frames, latent_dim))
            self.body_codes = nn.Parameter(torch.zeros(frames, latent_dim))
        # One normalization for both templates, so the two fields see the same coordinates.
        centre, scale = normalize_points(torch.cat([cloth_verts, body_verts]).float())
        self.register_buffer("cloth_encoded", positional_encoding(
            (cloth_verts.float() - centre) / scale, frequencies), persistent=False)
        self.register_buffer("body_encoded", positional_encoding(
            (body_verts.float() - centre) / scale, frequencies), persistent=False)

    def code_parameters(self) -> list[nn.Parameter]:
        """The tensors the frame codes are made of (for the optimiser)."""
        knots = [] if self.code_basis is None else [self.cloth_code_knots, self.body_code_knots]
        return [self.cloth_codes, self.body_codes, *knots]

    def frame_codes(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, C) cloth and body codes of `frames` ((B,) int64)."""
        if self.code_basis is None:
            return self.cloth_codes[frames], self.body_codes[frames]
        weights = self.code_basis[frames]
        return (weights @ self.cloth_code_knots + FREE_SCALE * self.cloth_codes[frames],
                weights @ self.body_code_knots + FREE_SCALE * self.body_codes[frames])

    def offsets(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Canonical offsets of both templates in `frames` ((B,) int64).

        Returns:
            cloth (B, Vc, 3), body (B, Vb, 3) float32 metres.
        """
        cloth_codes, body_codes = self.frame_codes(frames.to(self.cloth_codes.device))
        return (self.cloth(self.cloth_encoded, cloth_codes, bound=self.cloth_bound),
                self.body(self.body_encoded, body_codes))

    @torch.no_grad()
    def all_offsets(self, chunk: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
        """Offsets of every frame, (N, Vc, 3) and (N, Vb, 3), computed `chunk` frames at a
        time (memory stays at a batch's) into outputs allocated once: small per-chunk results
        kept between the chunks' large temporaries would fragment the heap, which on a long
        clip held on to about 5 MB per frame)."""
        n, device = self.cloth_codes.shape[0], self.cloth_codes.device
        cloth_base = self.cloth.point_features(self.cloth_encoded)
        body_base = self.body.point_features(self.body_encoded)
        cloth = torch.empty(n, self.cloth_encoded.shape[0], 3, device=device)
        body = torch.empty(n, self.body_encoded.shape[0], 3, device=device)
        for start in range(0, n, chunk):
            idx = torch.arange(start, min(start + chunk, n), device=device)
            cloth_codes, body_codes = self.frame_codes(idx)
            cloth[idx] = self.cloth(self.cloth_encoded, cloth_codes, cloth_base,
                                    self.cloth_bound)
            body[idx] = self.body(self.body_encoded, body_codes, body_base)
        return cloth, body
