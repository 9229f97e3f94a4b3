"""The final collision pass of stage 2: no clothing vertex closer to the body than a
clearance in any frame (exact body SDF of each posed frame), by editing the canonical
offsets so that every frame stays LBS(template + offsets)."""

from __future__ import annotations

import numpy as np
import torch

from ...body.lbs import linear_blend_skinning
from ...errors import InputError
from ...geometry.sdf import MeshSDF
from .scene import LayeredTemplates

RESOLVE_PASSES = 8     # 3 pushes, 4 placements, then one search along the normal
PUSH_PASSES = 3
RAY_REACH = 0.03       # metres searched along the normal in the last pass
RAY_STEP = 0.001


def resolve_penetrations(scene: LayeredTemplates, cloth_offsets: torch.Tensor,
                         body_offsets: torch.Tensor, transforms: torch.Tensor,
                         clearance: float) -> tuple[dict, list[str]]:
    """Move clothing vertices nearer than `clearance` to the body (exact body SDF, every
    frame) out, editing the canonical offsets in place so that frames stay LBS(template +
    offsets). The first passes push each vertex by its missing distance along the nearest
    body point's pseudo-normal; the vertices still bad are then placed at `clearance` from
    that point along it: in creases (armpits, crotch) the pseudo-normal is not along the
    vertex's offset from the point, and a push by the distance can land inside again. The
    last pass searches along the normal for the first point clear of the body (`_ray_out`).
    Returns counts for result.json and warnings."""
    stats = {"inside_before": 0, "closer_than_clearance_before": 0, "min_distance_mm_before":
             None, "inside_after": 0, "min_distance_mm_after": None, "clearance_mm":
             clearance * 1e3}
    faces = scene.body_faces.cpu().numpy()
    for f in range(cloth_offsets.shape[0]):
        T = transforms[f:f + 1]
        cloth, body = scene.posed((cloth_offsets[f:f + 1], body_offsets[f:f + 1]), T)
        try:
            sdf = MeshSDF(body[0].cpu().numpy(), faces)
        except InputError as exc:
            return stats, [f"detail: collision check skipped ({exc})"]
        blend = (scene.cloth_weights @ T[0, :, :3, :3].reshape(-1, 9)).reshape(-1, 3, 3)
        pts = cloth[0].cpu().numpy().astype(np.float64)
        d, foot, normal = _signed_distance(sdf, pts)
        stats["inside_before"] += int((d < 0).sum())
        stats["closer_than_clearance_before"] += int((d < clearance).sum())
        low = float(d.min()) * 1e3
        stats["min_distance_mm_before"] = min(low, stats["min_distance_mm_before"]
                                              if stats["min_distance_mm_before"]
                                              is not None else low)
        # Only the vertices that start too close ever move, so only they are posed and
        # measured again (the body does not change within a frame).
        candidates = np.nonzero(d < clearance)[0]
        for attempt in range(RESOLVE_PASSES):
            bad = candidates[d[candidates] < clearance]
            if len(bad) == 0:
                break
            # A tiny extra margin, so round-off cannot leave a vertex just under the clearance.
            if attempt < PUSH_PASSES:
                move = (clearance - d[bad] + 1e-5)[:, None] * normal[bad]
            elif attempt < RESOLVE_PASSES - 1:
                move = foot[bad] + (clearance + 1e-5) * normal[bad] - pts[bad]
            else:
                move = _ray_out(sdf, pts[bad], foot[bad], normal[bad], clearance)
            move = torch.from_numpy(move).float().to(cloth_offsets.device)
            idx = torch.from_numpy(bad).to(cloth_offsets.device)
            canon = torch.linalg.solve(blend[idx], move[..., None])[..., 0]
            cloth_offsets[f, idx] += canon
            moved = linear_blend_skinning(scene.cloth_verts[idx] + cloth_offsets[f, idx],
                                          scene.cloth_weights[idx], T)[0]
            pts[bad] = moved.cpu().numpy().astype(np.float64)
            d[bad], foot[bad], normal[bad] = _signed_distance(sdf, pts[bad])
        stats["inside_after"] += int((d < 0).sum())
        low = float(d.min()) * 1e3
        stats["min_distance_mm_after"] = min(low, stats["min_distance_mm_after"]
                                             if stats["min_distance_mm_after"] is not None
                                             else low)
    return stats, []


def _signed_distance(sdf: MeshSDF, pts: np.ndarray):
    """(P,) signed distances of `pts` to the body (negative inside, by the nearest point's
    pseudo-normal), (P, 3) nearest body points and (P, 3) unit pseudo-normals there."""
    near = sdf.proximity.query(pts)
    normal = sdf.pseudo_normals(near.face, near.feature)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True).clip(1e-12)
    d = np.where(np.einsum("ij,ij->i", pts - near.point, normal) < 0, -near.distance,
                 near.distance)
    return d, near.point, normal


def _ray_out(sdf: MeshSDF, pts: np.ndarray, foot: np.ndarray, normal: np.ndarray,
             clearance: float) -> np.ndarray:
    """Moves for the vertices the placements left too close: the first point along the
    nearest body point's pseudo-normal that is `clearance` outside the body. Where two parts
    of the posed body touch (an arm pressed to the torso), the point `clearance` out of one
    surface is inside the other; further along the ray it is outside both. Vertices with no
    such point within RAY_REACH do not move."""
    steps = clearance + 1e-5 + np.arange(0.0, RAY_REACH, RAY_STEP)
    cand = foot[:, None, :] + steps[None, :, None] * normal[:, None, :]        # (B, S, 3)
    ok = sdf(cand.reshape(-1, 3)).reshape(cand.shape[:2]) >= clearance
    first = np.where(ok.any(1), ok.argmax(1), -1)
    rows = np.arange(len(pts))
    return np.where((first >= 0)[:, None], cand[rows, first.clip(0)] - pts, 0.0)
