"""The stage-1 templates of a result folder as one layered scene on a device: the body and
the clothing posed by LBS with per-frame canonical offsets, rasterized together.

    scene = LayeredTemplates.of(load_result("RESULT"), device)
    cloth, body = scene.posed(offsets, transforms)
    images = scene.render(camera, cloth, body, albedo)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ...body.lbs import linear_blend_skinning
from ...io.result import ResultFolder
from ...render.shading import rasterize_mesh, vertex_normals
from . import losses as D

# Metres the body is pushed back for the depth test (see LayeredTemplates._pushed_back).
DEPTH_BIAS = 0.003


@dataclass(frozen=True, eq=False)
class LayeredTemplates:
    """Canonical templates and weights (float32, metres) on one device.

    cloth_verts (Vc, 3), body_verts (Vb, 3); cloth_faces (Fc, 3), body_faces (Fb, 3) int64;
    cloth_weights (Vc, J), body_weights (Vb, J); faces (Fb + Fc, 3) int64 of the body
    followed by the clothing (whose indices are offset by Vb): one tensor for the whole run,
    since the rasterizer caches topology per object; cloth_flag (Vb + Vc, 1) 1 on clothing.
    """

    cloth_verts: torch.Tensor
    body_verts: torch.Tensor
    cloth_faces: torch.Tensor
    body_faces: torch.Tensor
    cloth_weights: torch.Tensor
    body_weights: torch.Tensor
    faces: torch.Tensor
    cloth_flag: torch.Tensor

    @classmethod
    def of(cls, result: ResultFolder, device) -> "LayeredTemplates":
        def t(array, dtype=torch.float32):
            return torch.from_numpy(np.asarray(array)).to(device=device, dtype=dtype)

        nb, nc = len(result.body_verts), len(result.cloth_verts)
        cloth_faces, body_faces = t(result.cloth_faces, torch.int64), t(result.body_faces,
                                                                          torch.int64)
        return cls(cloth_verts=t(result.cloth_verts), body_verts=t(result.body_verts),
                   cloth_faces=cloth_faces, body_faces=body_faces,
                   cloth_weights=t(result.cloth_weights), body_weights=t(result.body_weights),
                   faces=torch.cat([body_faces, cloth_faces + nb]),
                   cloth_flag=torch.cat([torch.zeros(nb, 1), torch.ones(nc, 1)]).to(device))

    @property
    def num_body(self) -> int:
        return int(self.body_verts.shape[0])

    @property
    def num_body_faces(self) -> int:
        return int(self.body_faces.shape[0])

    @property
    def num_verts(self) -> int:
        return self.num_body + int(self.cloth_verts.shape[0])

    def posed(self, offsets: tuple[torch.Tensor, torch.Tensor], transforms: torch.Tensor):
        """Posed templates of a batch.

        Args:
            offsets: (cloth (B, Vc, 3), body (B, Vb, 3)) canonical offsets, metres.
            transforms: (B, J, 4, 4) bone transforms.
        Returns:
            cloth (B, Vc, 3), body (B, Vb, 3) float32 world metres.
        """
        cloth = linear_blend_skinning(self.cloth_verts + offsets[0], self.cloth_weights, transforms)
        body = linear_blend_skinning(self.body_verts + offsets[1], self.body_weights, transforms)
        return cloth, body

    def render(self, camera, cloth: torch.Tensor, body: torch.Tensor, albedo: torch.Tensor
               ) -> dict:
        """Rasterize body + clothing of a batch seen by `camera` (a B-camera stack);
        camera-space normals facing the camera; `albedo` (Vb + Vc, 3) in [0, 1]."""
        verts = torch.cat([body, cloth], 1)
        frags = rasterize_mesh(camera, torch.cat([self._pushed_back(body, camera), cloth], 1),
                               self.faces)
        world_n = vertex_normals(verts, self.faces)
        rotation = camera.world_to_camera[:, :3, :3].to(verts.dtype)
        b = verts.shape[0]
        attr = torch.cat([world_n @ rotation.transpose(1, 2),
                          albedo[None].expand(b, -1, -1),
                          self.cloth_flag[None].expand(b, -1, -1)], -1)
        img = frags.rasterizer.interpolate(attr.contiguous(), frags.rast, frags.faces)
        normals = img[..., :3] / img[..., :3].norm(dim=-1, keepdim=True).clamp_min(1e-8)
        # The garment is one layer: where its inside is seen, the input shows the side facing
        # the camera (Cycles flips back faces too). Decided per clothing face from its
        # geometric normal (a per-pixel test on interpolated normals would flip front faces
        # seen at grazing angles); the body is closed and never flipped.
        sign = self._face_signs(verts, camera)                               # (B, F + 1)
        ids = frags.rast[..., 3].detach().long()
        normals = normals * torch.gather(sign, 1, ids.reshape(b, -1)).reshape(ids.shape)[..., None]
        person, cloth_cover = D.label_silhouettes(frags, img[..., 6])
        return {"frags": frags, "normals": normals, "albedo": img[..., 3:6],
                "person": person, "cloth": cloth_cover, "world_normals": world_n}

    def _pushed_back(self, body: torch.Tensor, camera) -> torch.Tensor:
        """Body vertices moved DEPTH_BIAS away from the camera along their rays, for the
        depth test only (their projections do not change). The visible body and the garment
        are cut from one surface, so they coincide along the seams: without the bias the
        rasterizer picks either at random there (7% of the person's pixels flipped between
        them for a 1e-7 m change), which made the normal losses noise. Clothing within the
        bias of the body is in front of it, as it should be (collision keeps it 5 mm out)."""
        w2c = camera.world_to_camera.to(body.dtype)
        centre = -(w2c[:, :3, :3].transpose(1, 2) @ w2c[:, :3, 3:])[..., 0]    # (B, 3)
        ray = body - centre[:, None]
        return body + DEPTH_BIAS * ray / ray.norm(dim=-1, keepdim=True).clamp_min(1e-9)

    @torch.no_grad()
    def _face_signs(self, verts: torch.Tensor, camera) -> torch.Tensor:
        """(B, F + 1) float: -1 for clothing faces turned away from the camera, 1 for every
        other face; column 0 is the background (0), as indexed by rast's face_id + 1."""
        cam = camera.world_to_camera_points(verts)                          # (B, V, 3)
        f = self.faces[self.num_body_faces:]
        a, b, c = cam[:, f[:, 0]], cam[:, f[:, 1]], cam[:, f[:, 2]]
        away = (torch.cross(b - a, c - a, dim=-1) * (a + b + c)).sum(-1) > 0
        sign = torch.ones(verts.shape[0], self.faces.shape[0] + 1, device=verts.device)
        sign[:, 0] = 0.0
        sign[:, 1 + self.num_body_faces:] = 1.0 - 2.0 * away.float()
        return sign
