"""Where the person can be: canonical points that the input motion carries into the person
masks of (nearly) every frame.

The tet grid's band around the canonical body (`grid.margin`) cannot hold loose clothing: a
dress hem or a flared skirt hangs 10-20 cm from the legs, and a surface that cannot reach
it closes under the hem instead. The masks say where the person is; a canonical point
outside the band that the input motion, skinned like its nearest body point, projects into
the (slightly dilated) person mask of at least `vote` of the frames that see it is room the
grid must cover. A visual hull carved in canonical space: frames from different views and
poses carve it from different sides, and the vote (not all frames) and the dilation
tolerate the input motion's error.

    keep = silhouette_hull(points, skin_idx, skin_w, transforms, camera, person, vote=0.8)
"""

from __future__ import annotations

import numpy as np
import torch

from ...body.lbs import linear_blend_skinning
from ...render.camera import Camera

POINT_CHUNK = 1 << 15  # points posed at once (x frames x 3 floats)
FRAME_STRIDE = 4       # frames posed together; also the stride of the visiting order


def dilate_masks(person: torch.Tensor, pixels: int) -> torch.Tensor:
    """(N, H, W) bool: person coverage > 0.5, grown by `pixels` (a square max filter)."""
    inside = (person > 0.5).float()[:, None]
    if pixels > 0:
        inside = torch.nn.functional.max_pool2d(inside, 2 * pixels + 1, stride=1,
                                                padding=pixels)
    return inside[:, 0] > 0.5


def view_coverage(root: torch.Tensor, world_to_camera: torch.Tensor) -> float:
    """Degrees of azimuth around the body from which the camera sees it over the frames:
    360 minus the largest gap between the views, in the root bone's canonical frame (Z up).
    A person turning once in front of the camera gives nearly 360; one facing it, 0.

    Args:
        root: (N, 4, 4) canonical -> posed transforms of the root bone.
        world_to_camera: (N, 4, 4) or (1, 4, 4) cameras.
    """
    root, w2c = root.double(), world_to_camera.double()
    centre = -(w2c[:, :3, :3].transpose(1, 2) @ w2c[:, :3, 3:])[..., 0]            # (N, 3)
    view = (root[:, :3, :3].transpose(1, 2) @ (centre - root[:, :3, 3])[..., None])[..., 0]
    azimuth = np.sort(np.degrees(np.arctan2(view[:, 1].numpy(), view[:, 0].numpy())))
    if len(azimuth) < 2:
        return 0.0
    gaps = np.diff(np.concatenate([azimuth, azimuth[:1] + 360.0]))
    return float(360.0 - gaps.max())


@torch.no_grad()
def silhouette_hull(points: torch.Tensor, skin_idx: torch.Tensor, skin_w: torch.Tensor,
                    transforms: torch.Tensor, camera: Camera, inside: torch.Tensor,
                    vote: float) -> np.ndarray:
    """Which canonical points lie in the person masks of at least `vote` of the frames.

    Args:
        points: (P, 3) float32 canonical points, metres.
        skin_idx, skin_w: (P, K) sparse skinning of the points (their nearest body point's).
        transforms: (N, J, 4, 4) canonical -> posed bone transforms of N frames.
        camera: Camera stack of the N frames (or one static camera), at the masks' size.
        inside: (N, H, W) bool person masks (dilated: `dilate_masks`).
        vote: share of the frames seeing a point (in front of the camera, projecting inside
            the image) that must put it in the mask; a point seen by fewer than half the
            frames is not kept.
    Returns:
        (P,) bool.
    """
    frames, height, width = inside.shape
    # A point has failed for good once its misses exceed what the vote allows of all frames
    # (it can be seen at most `frames` times): most of the room fails in the first frames,
    # so frames are visited spread out and failed points are not posed again.
    order = torch.cat([torch.arange(k, frames, FRAME_STRIDE) for k in range(FRAME_STRIDE)])
    allowed = (1.0 - vote) * frames
    alive = torch.arange(len(points))
    hits = torch.zeros(len(points), dtype=torch.long)
    seen = torch.zeros(len(points), dtype=torch.long)
    for batch in order.split(FRAME_STRIDE):
        if len(alive) == 0:
            break
        cameras = camera if len(camera) == 1 else camera[batch]   # a static camera: one
        hit, visible = _project(points[alive], skin_idx[alive], skin_w[alive], transforms[batch],
                                cameras, inside[batch])
        hits[alive] += hit.sum(0)
        seen[alive] += visible.sum(0)
        alive = alive[(seen[alive] - hits[alive]) <= allowed]
    keep = (seen * 2 >= frames) & (hits >= vote * seen.clamp_min(1))
    survived = torch.zeros(len(points), dtype=torch.bool)
    survived[alive] = True
    return (keep & survived).numpy()


def _project(points, skin_idx, skin_w, transforms, camera: Camera,
             inside) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, P) bool each: the points posed by B frames land in the mask; they are seen (in
    front of the camera, inside the image)."""
    frames, height, width = inside.shape
    hit_parts, seen_parts = [], []
    for start in range(0, len(points), POINT_CHUNK):
        stop = min(start + POINT_CHUNK, len(points))
        posed = linear_blend_skinning(points[start:stop], skin_w[start:stop], transforms,
                                      skin_idx[start:stop])                   # (B, p, 3)
        uvw = camera.world_to_camera_points(posed) @ camera.K.to(posed.dtype).transpose(1, 2)
        depth = uvw[..., 2]
        pixels = uvw[..., :2] / depth.clamp_min(1e-6)[..., None]
        u, v = pixels[..., 0].round().long(), pixels[..., 1].round().long()
        seen = (depth > camera.near) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
        hit = torch.zeros_like(seen)
        f = torch.arange(frames)[:, None].expand_as(u)
        hit[seen] = inside[f[seen], v[seen], u[seen]]
        hit_parts.append(hit)
        seen_parts.append(seen)
    return torch.cat(hit_parts, 1), torch.cat(seen_parts, 1)
