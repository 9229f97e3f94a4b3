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


def dilate_masks(person: torch.Tensor, pixels: int) -> torch.Tensor:
    """(N, H, W) bool: person coverage > 0.5, grown by `pixels` (a square max filter)."""
    inside = (person > 0.5).float()[:, None]
    if pixels > 0:
        inside = torch.nn.functional.max_pool2d(inside, 2 * pixels + 1, stride=1,
                                                padding=pixels)
    return inside[:, 0] > 0.5


@torch.no_grad()
def silhouette_hull(points: torch.Tensor, skin_idx: torch.Tensor, skin_w: torch.Tensor,
                    transforms: torch.Tensor, camera: Camera, inside: torch.Tensor,
                    vote: float) -> np.ndarray:
    """Which canonical points lie in the person masks of at least `vote` of the frames.

    Args:
        points: (P, 3) float32 canonical points, metres.
        skin_idx, skin_w: (P, K) sparse skinning of the points (their nearest body point's).
        transforms: (N, J, 4, 4) canonical -> posed bone transforms of N frames.
        camera: Camera stack of the N frames, at the masks' size.
        inside: (N, H, W) bool person masks (dilated: `dilate_masks`).
        vote: share of the frames seeing a point (in front of the camera, projecting inside
            the image) that must put it in the mask; a point seen by fewer than half the
            frames is not kept.
    Returns:
        (P,) bool.
    """
    frames, height, width = inside.shape
    keep = np.zeros(len(points), dtype=bool)
    frame_index = torch.arange(frames)[:, None]
    for start in range(0, len(points), POINT_CHUNK):
        stop = min(start + POINT_CHUNK, len(points))
        posed = linear_blend_skinning(points[start:stop], skin_w[start:stop], transforms,
                                      skin_idx[start:stop])                   # (N, p, 3)
        uvw = camera.world_to_camera_points(posed) @ camera.K.to(posed.dtype).transpose(1, 2)
        depth = uvw[..., 2]
        pixels = uvw[..., :2] / depth.clamp_min(1e-6)[..., None]
        u, v = pixels[..., 0].round().long(), pixels[..., 1].round().long()
        seen = (depth > camera.near) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
        hit = torch.zeros_like(seen)
        f = frame_index.expand_as(u)
        hit[seen] = inside[f[seen], v[seen], u[seen]]
        n_seen = seen.sum(0)
        ok = (n_seen * 2 >= frames) & (hit.sum(0) >= vote * n_seen.clamp_min(1))
        keep[start:stop] = ok.numpy()
    return keep
