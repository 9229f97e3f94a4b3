"""Loss terms of stage 2 (detail) that stage 1 does not have; each with an exact contract.

Every term is a mean (over pixels, vertices, edges or frames), and the geometric ones are
expressed in units of a fixed reference length, so one set of weights in
profiles.toml means the same at every mesh resolution:
- normal consistency: (1 - cos) between adjacent faces times (REFERENCE_LENGTH / h)^2, h the
  template's mean edge length: about REFERENCE_LENGTH^2 kappa^2 / 2 for a surface of
  curvature kappa, whatever the triangle size;
- Laplacian of the offsets: |u_v - mean of its neighbours|^2 REFERENCE_LENGTH^2 / h^4, about
  REFERENCE_LENGTH^2 |Laplace(u)|^2 / 16;
- collision: mean over clothing vertices of (max(eps - d, 0) / eps)^3 (the paper's cubic
  penalty; its k_collision is our weight / (eps^3 vertex count)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ...render.shading import Fragments

REFERENCE_LENGTH = 0.01   # metres


@dataclass(frozen=True, eq=False)
class MeshTopology:
    """Fixed edge structure of a template, computed once.

    edges: (E, 2) int64 unique undirected edges; degree: (V,) float32 neighbour counts;
    face_pairs: (Ei, 2) int64 the two faces of every interior edge; mean_edge: metres.
    """

    edges: torch.Tensor
    degree: torch.Tensor
    face_pairs: torch.Tensor
    mean_edge: float

    @staticmethod
    def of(verts: torch.Tensor, faces: torch.Tensor) -> "MeshTopology":
        """Topology of (V, 3) float verts and (F, 3) int faces (open boundaries allowed)."""
        f = faces.long()
        n_faces = f.shape[0]
        corner = torch.stack([f, f.roll(-1, dims=1)], -1).reshape(-1, 2)     # (3F, 2)
        key = corner.sort(dim=1).values
        unique, inverse, counts = torch.unique(key, dim=0, return_inverse=True,
                                               return_counts=True)
        owner = torch.arange(n_faces, device=f.device).repeat_interleave(3)
        order = torch.argsort(inverse, stable=True)
        starts = torch.cumsum(counts, 0) - counts
        two = counts == 2
        first = order[starts[two]]
        second = order[starts[two] + 1]
        face_pairs = torch.stack([owner[first], owner[second]], 1)
        degree = torch.zeros(verts.shape[0], device=f.device)
        degree.index_add_(0, unique.reshape(-1), torch.ones(unique.numel(), device=f.device))
        length = (verts[unique[:, 0]] - verts[unique[:, 1]]).norm(dim=-1)
        return MeshTopology(unique, degree, face_pairs, float(length.mean()))


def face_normals(verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(..., F, 3) unit normals of (..., V, 3) verts (counter-clockwise = outward)."""
    f = faces.long()
    a, b, c = verts[..., f[:, 0], :], verts[..., f[:, 1], :], verts[..., f[:, 2], :]
    n = torch.cross(b - a, c - a, dim=-1)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def normal_consistency_loss(verts: torch.Tensor, faces: torch.Tensor,
                            topo: MeshTopology) -> torch.Tensor:
    """Mean over interior edges of (1 - cos) of the adjacent face normals, in reference units.

    Args:
        verts: (V, 3) or (B, V, 3) float32 metres.
        faces: (F, 3) int; topo: MeshTopology of the same mesh.
    """
    if topo.face_pairs.shape[0] == 0:
        return verts.sum() * 0.0
    n = face_normals(verts, faces)
    cos = (n[..., topo.face_pairs[:, 0], :] * n[..., topo.face_pairs[:, 1], :]).sum(-1)
    return (1.0 - cos).mean() * (REFERENCE_LENGTH / topo.mean_edge) ** 2


def uniform_laplacian(values: torch.Tensor, topo: MeshTopology) -> torch.Tensor:
    """u_v - mean of u over v's neighbours, for (V, C) or (B, V, C) values."""
    a, b = topo.edges[:, 0], topo.edges[:, 1]
    total = torch.zeros_like(values)
    total = total.index_add(-2, a, values.index_select(-2, b))
    total = total.index_add(-2, b, values.index_select(-2, a))
    return values - total / topo.degree.clamp_min(1.0)[:, None]


def laplacian_loss(offsets: torch.Tensor, topo: MeshTopology) -> torch.Tensor:
    """Mean squared uniform Laplacian of the offsets, in reference units (see module doc).

    Args:
        offsets: (V, 3) or (B, V, 3) float32 metres.
    """
    lap = uniform_laplacian(offsets, topo)
    return (lap ** 2).sum(-1).mean() * REFERENCE_LENGTH ** 2 / topo.mean_edge ** 4


def stretch_loss(verts: torch.Tensor, rest: torch.Tensor, topo: MeshTopology) -> torch.Tensor:
    """Mean squared relative change of the edge lengths, (|e| / |e_rest| - 1)^2: cloth
    bends and swings but hardly stretches.

    Args:
        verts: (V, 3) or (B, V, 3) float32 deformed vertices; rest: (V, 3) the template's.
    """
    a, b = topo.edges[:, 0], topo.edges[:, 1]
    rest_length = (rest[b] - rest[a]).norm(dim=-1).clamp_min(1e-9)
    length = (verts[..., b, :] - verts[..., a, :]).norm(dim=-1)
    return ((length / rest_length - 1.0) ** 2).mean()


def nearest_vertex(points: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Index of the nearest target vertex per point, per batch item (no gradient).

    Args:
        points: (B, P, 3); targets: (B, T, 3) float.
    Returns:
        (B, P) int64 on the points' device.
    """
    from scipy.spatial import cKDTree

    p = points.detach().cpu().numpy()
    t = targets.detach().cpu().numpy()
    out = np.stack([cKDTree(t[i]).query(p[i], k=1)[1] for i in range(len(p))])
    return torch.from_numpy(out.astype(np.int64)).to(points.device)


def collision_distance(cloth: torch.Tensor, body: torch.Tensor,
                       body_normals: torch.Tensor) -> torch.Tensor:
    """Signed distance of clothing vertices to the body, along the nearest body vertex's
    normal (HOOD/SNUG style): d = (x - v) . n_v, positive outside.

    Exact for a locally flat body; the error is about (spacing/2)^2 * curvature / 2 (below a
    millimetre for our templates). The nearest vertex is searched without gradient; d is
    differentiable in both meshes.

    Args:
        cloth: (B, Pc, 3) float32 posed clothing vertices, metres.
        body: (B, Pb, 3) float32 posed body vertices; body_normals: (B, Pb, 3) unit, outward.
    Returns:
        (B, Pc) float32 metres.
    """
    idx = nearest_vertex(cloth, body)[..., None].expand(-1, -1, 3)
    v = torch.gather(body, 1, idx)
    n = torch.gather(body_normals, 1, idx)
    return ((cloth - v) * n).sum(-1)


def collision_loss(distance: torch.Tensor, epsilon: float) -> torch.Tensor:
    """Paper's cubic collision penalty, mean of (max(eps - d, 0) / eps)^3.

    Args:
        distance: (B, Pc) float32 signed distances, metres; epsilon: wanted clearance, metres.
    """
    return (torch.relu(epsilon - distance) / epsilon).pow(3).mean()


def label_silhouettes(frags: Fragments, cloth_flag: torch.Tensor) -> tuple[torch.Tensor,
                                                                            torch.Tensor]:
    """Antialiased, occlusion-aware coverage of the person and of the clothing.

    Body and clothing are rasterized together; the clothing image is the antialiased
    per-vertex flag (1 on clothing vertices, 0 on body ones: constant per face), so its edges
    move with both the garment's contour and the body surfaces that occlude it. As in
    field.silhouette, pixels whose four neighbours are covered with the same label share one
    triangle id on the torch backend (a blend between equal colours changes nothing).

    Args:
        frags: rasterization of the combined (body + clothing) mesh.
        cloth_flag: (B, H, W) float, the interpolated flag (exactly 0 or 1 where covered).
    Returns:
        person (B, H, W), cloth (B, H, W) float in [0, 1], differentiable in positions.
    """
    covered = frags.mask
    image = torch.stack([covered.to(cloth_flag.dtype), cloth_flag * covered], -1)
    if frags.rasterizer.backend_for(frags.rast.device) != "torch":
        out = frags.antialias(image.contiguous())
        return out[..., 0], out[..., 1]
    label = torch.where(covered, 1 + (cloth_flag.detach() > 0.5).long(), 0)
    inner = covered.clone()
    inner[:, 1:] &= label[:, :-1] == label[:, 1:]
    inner[:, :-1] &= label[:, 1:] == label[:, :-1]
    inner[:, :, 1:] &= label[:, :, :-1] == label[:, :, 1:]
    inner[:, :, :-1] &= label[:, :, 1:] == label[:, :, :-1]
    inner[:, [0, -1]] = False
    inner[:, :, [0, -1]] = False
    rast = frags.rast.clone()
    rast[..., 3] = torch.where(inner, torch.ones_like(rast[..., 3]), rast[..., 3])
    out = frags.rasterizer.antialias(image.contiguous(), rast, frags.clip_pos, frags.faces)
    return out[..., 0], out[..., 1]


def label_mask_loss(person: torch.Tensor, cloth: torch.Tensor, target_person: torch.Tensor,
                    labels: torch.Tensor, cloth_label: int, body_label: int) -> torch.Tensor:
    """Paper's mask loss on full, clothing and body masks: MSE of the person silhouette plus
    half the MSE of the clothing and of the body (person - clothing) masks.

    Args:
        person, cloth: (B, H, W) float from label_silhouettes.
        target_person: (B, H, W) float person coverage; labels: (B, H, W) int64 label map.
    """
    target_cloth = (labels == cloth_label).to(person.dtype)
    target_body = (labels == body_label).to(person.dtype)
    return ((person - target_person) ** 2).mean() + 0.5 * (
        ((cloth - target_cloth) ** 2).mean() + ((person - cloth - target_body) ** 2).mean())
