"""The clothed-body field of stage 1: per-tet-vertex SDF, offsets, hmSDF, albedo, skin weights.

Everything lives on the vertices of a narrow-band Kuhn tet grid around the canonical body:
- sdf (Vt,) metres, initialised from the body model's SDF;
- offsets (Vt, 3), bounded by tanh to `max_offset` cells (DMTet);
- hmSDF (Vt,), clamped to [-clamp, clamp] after every step (positive = clothing);
- albedo (Vt, 3), a learned colour field (sigmoid), read at canonical surface points;
- sparse skin weights (Vt, K) from the body model, carried to the surface like any field.
Marching tets extracts the watertight clothed surface; every per-vertex field reaches the
surface vertices through the same edge weights (`hmsdf.interpolate_on_surface`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ...body.lbs import sparse_skin_weights
from ...geometry.completion import boundary_vertices, seal_boundary
from ...geometry.hmsdf import interpolate_on_surface
from ...geometry.marching_tets import SurfaceEdges, marching_tets
from ...geometry.tetgrid import TetGrid

SKIN_TOP_K = 8  # bones per grid vertex (4 leave up to 15 mm LBS error; 8 are exact for anny)
# SDF values closer to 0 than this (metres) are moved to +-ZERO_GAP before marching: a grid
# vertex on the surface would make zero-area triangles, whose winding is then arbitrary.
ZERO_GAP = 2e-5


@dataclass(frozen=True, eq=False)
class Surface:
    """The clothed surface of one step, canonical space.

    verts (S, 3) float32 metres; faces (F, 3) int64 outward wound; edges: SurfaceEdges;
    hm (S,) float32 hmSDF; albedo (S, 3) float32 in [0, 1];
    skin_idx (S, 2K) int64 bone indices, skin_w (S, 2K) float32 weights (rows sum to 1).
    """

    verts: torch.Tensor
    faces: torch.Tensor
    edges: SurfaceEdges
    hm: torch.Tensor
    albedo: torch.Tensor
    skin_idx: torch.Tensor
    skin_w: torch.Tensor


class ClothedField(torch.nn.Module):
    """Learnable fields on the tet grid (see module doc).

    Args:
        grid: TetGrid with `sdf` (the body model's SDF at its vertices).
        skin_weights: (Vt, J) float32 dense body-model weights at the grid vertices.
        max_offset: offset bound in cells. hm_clamp: hmSDF magnitude bound.
    """

    def __init__(self, grid: TetGrid, skin_weights: torch.Tensor, max_offset: float = 0.5,
                 hm_clamp: float = 1.0):
        super().__init__()
        self.grid = grid
        self.max_offset = float(max_offset) * grid.cell
        self.hm_clamp = float(hm_clamp)
        n = grid.num_verts
        self.sdf = torch.nn.Parameter(grid.sdf.clone().float())
        self.offset_raw = torch.nn.Parameter(torch.zeros(n, 3))
        self.hmsdf = torch.nn.Parameter(torch.zeros(n))
        self.albedo_raw = torch.nn.Parameter(torch.zeros(n, 3))
        idx, w = sparse_skin_weights(skin_weights, SKIN_TOP_K)
        self.register_buffer("skin_idx", idx, persistent=False)
        self.register_buffer("skin_w", w, persistent=False)
        self.register_buffer("boundary", boundary_vertices(grid), persistent=False)
        self.register_buffer("inner", grid.sdf < 0, persistent=False)

    def positions(self) -> torch.Tensor:
        """(Vt, 3) float32 metres: grid vertices moved by their bounded offsets."""
        return self.grid.verts + self.max_offset * torch.tanh(self.offset_raw)

    def sealed_sdf(self) -> torch.Tensor:
        """(Vt,) the SDF with the band's boundary kept off the surface (closed surface) and no
        value within ZERO_GAP of 0."""
        sdf = seal_boundary(self.sdf, self.boundary, self.inner, 0.5 * self.grid.cell)
        gap = torch.where(sdf >= 0, torch.full_like(sdf, ZERO_GAP), torch.full_like(sdf, -ZERO_GAP))
        return torch.where(sdf.abs() < ZERO_GAP, gap, sdf)

    @torch.no_grad()
    def project(self) -> None:
        """Clamp the hmSDF after an optimizer step (a projection, so gradients never die)."""
        self.hmsdf.clamp_(-self.hm_clamp, self.hm_clamp)

    def surface(self) -> Surface:
        """Marching tets on the current fields; S = F = 0 when the SDF has no zero level.

        Faces are extracted and wound on the *undeformed* grid, where every tet has positive
        volume, and the vertices are then placed with the deformed positions: the winding
        stays consistent where offsets fold a tet over (winding taken on the deformed grid
        flips in inverted tets).
        """
        _, faces, edges = marching_tets(self.grid.verts, self.sealed_sdf(), self.grid)
        positions = self.positions()
        x_a, x_b = positions[edges.edge_verts[:, 0]], positions[edges.edge_verts[:, 1]]
        verts = x_a + edges.weight.unsqueeze(1) * (x_b - x_a)
        hm = interpolate_on_surface(self.hmsdf, edges)
        albedo = torch.sigmoid(interpolate_on_surface(self.albedo_raw, edges))
        t = edges.weight.detach().unsqueeze(1)
        a, b = edges.edge_verts[:, 0], edges.edge_verts[:, 1]
        skin_idx = torch.cat([self.skin_idx[a], self.skin_idx[b]], 1)
        skin_w = torch.cat([self.skin_w[a] * (1 - t), self.skin_w[b] * t], 1)
        return Surface(verts, faces, edges, hm, albedo, skin_idx, skin_w)

    def state(self) -> dict:
        """Tensors to checkpoint (plain tensors: loads with weights_only=True)."""
        return {k: v.detach().clone() for k, v in self.named_parameters()}

    def load_state(self, state: dict) -> None:
        with torch.no_grad():
            for name, param in self.named_parameters():
                param.copy_(state[name])


def silhouette(frags) -> torch.Tensor:
    """Antialiased coverage of a rasterized mesh: (B, H, W) float, differentiable in positions.

    Coverage only changes across edges between covered and empty pixels; a blend between two
    covered pixels moves 1 towards 1 and has no effect. On the pure-torch backend every pixel
    whose four neighbours are covered gets one shared triangle id before antialiasing, so the
    interior's many differing neighbour ids (about one triangle per pixel) cost nothing; the
    silhouette pixels keep their true ids. Measured: most of a step went to interior pairs.
    """
    covered = frags.mask
    coverage = covered[..., None].to(frags.clip_pos.dtype)
    if frags.rasterizer.backend_for(frags.rast.device) != "torch":
        return frags.antialias(coverage)[..., 0]
    inner = covered.clone()
    inner[:, 1:] &= covered[:, :-1]
    inner[:, :-1] &= covered[:, 1:]
    inner[:, :, 1:] &= covered[:, :, :-1]
    inner[:, :, :-1] &= covered[:, :, 1:]
    rast = frags.rast.clone()
    rast[..., 3] = torch.where(inner, torch.ones_like(rast[..., 3]), rast[..., 3])
    return frags.rasterizer.antialias(coverage, rast, frags.clip_pos, frags.faces)[..., 0]
