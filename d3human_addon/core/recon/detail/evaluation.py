"""How well stage 2 fits its inputs, per frame: normal error and silhouette IoU, and the
normal maps of the previews (input | template | detail)."""

from __future__ import annotations

import numpy as np
import torch

from ..shared.targets import FrameTargets
from .scene import LayeredTemplates


@torch.no_grad()
def frame_errors(scene: LayeredTemplates, targets: FrameTargets, albedo: torch.Tensor,
                 cloth_offsets, body_offsets, transforms, chunk: int = 4) -> dict:
    """Per frame: mean angular error of the rendered normals (degrees, person pixels with a
    target normal that the rendering covers) and silhouette IoU against the person mask.

    Args:
        scene: the templates; targets: every frame's; albedo (Vb + Vc, 3) in [0, 1].
        cloth_offsets (N, Vc, 3), body_offsets (N, Vb, 3), transforms (N, J, 4, 4).
    """
    t = targets
    angle, iou = [], []
    for start in range(0, t.frames, chunk):
        frames = torch.arange(start, min(start + chunk, t.frames), device=albedo.device)
        cloth, body = scene.posed((cloth_offsets[frames], body_offsets[frames]),
                                  transforms[frames])
        images = scene.render(t.camera[frames], cloth, body, albedo)
        covered = images["frags"].mask
        person = t.person_mask(frames)
        inter = (covered & person).flatten(1).sum(1).float()
        union = (covered | person).flatten(1).sum(1).float().clamp_min(1)
        iou += (inter / union).tolist()
        if not t.has_normals:
            continue
        valid = covered & person & t.normal_valid(frames)
        cos = (images["normals"] * t.normals(frames)).sum(-1).clamp(-1, 1)
        deg = torch.rad2deg(torch.arccos(cos))
        angle += ((deg * valid).flatten(1).sum(1) / valid.flatten(1).sum(1).clamp_min(1)).tolist()
    return {"normal_error_deg": angle, "iou": iou}


def _normal_rgb(n: torch.Tensor) -> np.ndarray:
    rgb = ((n + 1) * 0.5 * (n.norm(dim=-1, keepdim=True) > 0.5)).clamp(0, 1)
    return (rgb.cpu().numpy() * 255).astype(np.uint8)


@torch.no_grad()
def normal_panels(scene: LayeredTemplates, targets: FrameTargets, albedo: torch.Tensor,
                  frame: int, template: tuple, detail: tuple) -> np.ndarray:
    """(H, 3W, 3) uint8: the input normal map of `frame` beside the rendered normals of the
    template and of the detail; `template` and `detail` are (cloth offsets (Vc, 3), body
    offsets (Vb, 3), transforms (J, 4, 4)) of that frame."""
    t = targets
    panels = [_normal_rgb(t.normals(frame) * t.normal_valid(frame)[..., None])]
    camera = t.camera[torch.tensor([frame], device=albedo.device)]
    for cloth_off, body_off, transforms in (template, detail):
        cloth, body = scene.posed((cloth_off[None], body_off[None]), transforms[None])
        panels.append(_normal_rgb(scene.render(camera, cloth, body, albedo)["normals"][0]))
    return np.concatenate(panels, 1)
