"""Rendering the fitted body into person-sized crops: silhouettes, part maps, face ids.

The fit and the parsing only need the body where the person is, so each frame is rendered
in a crop around the person at a bounded resolution (`CropView`): the camera's intrinsics
are shifted and scaled to the crop (OpenCV pixel centres: u' = (u - x0 + 0.5) * s - 0.5),
which keeps the cost independent of the video's resolution.

Body parts (for the parsing prior and the overlays) come from each vertex's dominant anny
bone: head, torso, upper/lower arm, hand, upper/lower leg, foot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..render import Camera
from ..render.shading import rasterize_mesh, render_silhouette

PART_NAMES = ("background", "head", "torso", "upper_arm", "lower_arm", "hand", "upper_leg",
              "lower_leg", "foot")
PART = {name: i for i, name in enumerate(PART_NAMES)}
# Bone-name prefixes -> part (first match wins; anny's bone labels).
_PART_OF_BONE = (("neck", "head"), ("head", "head"), ("eye", "head"),
                 ("upperarm", "upper_arm"), ("lowerarm", "lower_arm"), ("wrist", "hand"),
                 ("finger", "hand"), ("metacarpal", "hand"), ("upperleg", "upper_leg"),
                 ("lowerleg", "lower_leg"), ("foot", "foot"), ("toe", "foot"))


def face_parts(body) -> torch.Tensor:
    """(F,) int64 part id (PART) of each outer-skin face of anny (`body.shell_faces()`)."""
    weights = body.skinning_weights().cpu()
    bone = weights.argmax(dim=1)
    part_of_bone = []
    for name in body.bone_names:
        part = "torso"
        for prefix, value in _PART_OF_BONE:
            if name.startswith(prefix):
                part = value
                break
        part_of_bone.append(PART[part])
    vertex_part = torch.tensor(part_of_bone)[bone]
    faces = body.shell_faces().cpu()
    # A face takes the part most of its corners have (corner 0 on a three-way tie).
    corners = vertex_part[faces]
    same12 = corners[:, 1] == corners[:, 2]
    return torch.where(same12, corners[:, 1], corners[:, 0])


@dataclass(frozen=True)
class CropView:
    """Per-frame crops of a static camera.

    boxes: (N, 4) int64 (x0, y0, x1, y1) exclusive, frame pixels; scale: (N,) float64 crop
    pixels per frame pixel; size: (h, w) of every crop (boxes share one aspect ratio).
    """

    boxes: np.ndarray
    scale: np.ndarray
    size: tuple[int, int]

    @classmethod
    def around(cls, boxes: np.ndarray, max_side: int = 160,
               margin: float = 0.12) -> "CropView":
        """Square crops around per-frame person boxes (N, 4) (x0, y0, x1, y1), rendered at
        most `max_side` pixels wide (the largest crop sets the common resolution)."""
        x0, y0, x1, y1 = (boxes[:, i].astype(np.float64) for i in range(4))
        side = np.maximum(x1 - x0, y1 - y0) * (1 + 2 * margin) + 4
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        boxes = np.stack([np.floor(cx - side / 2), np.floor(cy - side / 2),
                          np.floor(cx - side / 2) + np.ceil(side),
                          np.floor(cy - side / 2) + np.ceil(side)], 1).astype(np.int64)
        res = int(min(max_side, int(np.ceil(side.max()))))
        scale = res / (boxes[:, 2] - boxes[:, 0]).astype(np.float64)
        return cls(boxes, scale, (res, res))

    def camera(self, K: np.ndarray, world_to_camera: np.ndarray,
               frames: np.ndarray | None = None) -> Camera:
        """A Camera stack rendering the crops of `frames` (default all), float32."""
        idx = np.arange(len(self.boxes)) if frames is None else np.asarray(frames)
        Ks = np.repeat(np.asarray(K, np.float64)[None], len(idx), 0)
        s = self.scale[idx]
        Ks[:, 0, 0] *= s
        Ks[:, 1, 1] *= s
        Ks[:, 0, 1] *= s
        Ks[:, 0, 2] = (Ks[:, 0, 2] - self.boxes[idx, 0] + 0.5) * s - 0.5
        Ks[:, 1, 2] = (Ks[:, 1, 2] - self.boxes[idx, 1] + 0.5) * s - 0.5
        return Camera(torch.from_numpy(Ks).float(),
                      torch.from_numpy(np.asarray(world_to_camera, np.float64)).float(),
                      self.size[1], self.size[0])

    def crop(self, images: np.ndarray, frames: np.ndarray | None = None,
             interpolation: int | None = None) -> np.ndarray:
        """Crop and resize (N, H, W[, C]) frame images to (n, h, w[, C]); outside = 0."""
        import cv2

        idx = np.arange(len(self.boxes)) if frames is None else np.asarray(frames)
        out = []
        for k, i in enumerate(idx):
            img = images[k] if len(images) == len(idx) else images[i]
            x0, y0, x1, y1 = self.boxes[i]
            pad = ((max(0, -y0), max(0, y1 - img.shape[0])),
                   (max(0, -x0), max(0, x1 - img.shape[1]))) + ((0, 0),) * (img.ndim - 2)
            padded = np.pad(img, pad)
            patch = padded[y0 + pad[0][0]:y1 + pad[0][0], x0 + pad[1][0]:x1 + pad[1][0]]
            interp = interpolation if interpolation is not None else cv2.INTER_AREA
            out.append(cv2.resize(patch, (self.size[1], self.size[0]), interpolation=interp))
        return np.stack(out)

    def uncrop(self, crop: np.ndarray, frame: int, frame_size: tuple[int, int],
               interpolation: int | None = None) -> np.ndarray:
        """One crop image (h, w[, C]) back into a frame-sized image (H, W[, C]), 0 outside."""
        import cv2

        x0, y0, x1, y1 = self.boxes[frame]
        interp = interpolation if interpolation is not None else cv2.INTER_LINEAR
        patch = cv2.resize(crop, (int(x1 - x0), int(y1 - y0)), interpolation=interp)
        H, W = frame_size
        out = np.zeros((H, W) + crop.shape[2:], crop.dtype)
        sx0, sy0 = max(0, -x0), max(0, -y0)
        fx0, fy0, fx1, fy1 = max(0, x0), max(0, y0), min(W, x1), min(H, y1)
        out[fy0:fy1, fx0:fx1] = patch[sy0:sy0 + fy1 - fy0, sx0:sx0 + fx1 - fx0]
        return out


def render_silhouettes(camera: Camera, verts: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Antialiased body silhouettes (B, h, w) float32 in [0, 1], differentiable in verts."""
    return render_silhouette(rasterize_mesh(camera, verts, faces))


def render_face_ids(camera: Camera, verts: torch.Tensor, faces: torch.Tensor) -> np.ndarray:
    """(B, h, w) int64 index of the visible face, -1 where the body is not."""
    with torch.no_grad():
        frags = rasterize_mesh(camera, verts, faces)
    return frags.rast[..., 3].long().numpy() - 1
