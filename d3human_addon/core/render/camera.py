"""Pinhole cameras in OpenCV convention, their clip-space projection, and the Blender conversion.

Conventions (docs/conventions.md is the full page):
- World: Blender's (Z up, right-handed, metres). Camera: OpenCV (x right, y down, z forward).
- Pixels: OpenCV, pixel (0, 0) is centred at (0, 0); the image spans -0.5..W-0.5 by -0.5..H-0.5.
- Clip space (what the rasterizer consumes): pixel (u, v) maps to ndc x = (2u + 1)/W - 1,
  y = (2v + 1)/H - 1, so rendered row 0 is image row v = 0 (top of the photo) and no flip is ever
  needed; z/w runs from -1 at `near` to +1 at `far` (smaller is closer); w is the camera depth.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..errors import InputError

# OpenCV camera axes (x right, y down, z forward) -> Blender camera axes (x right, y up, z back).
_CV_TO_BLENDER_AXES = np.diag([1.0, -1.0, -1.0, 1.0])
# Blender's default full-frame sensor; any width works, the focal length scales with it.
_SENSOR_WIDTH_MM = 36.0


def _as_matrix_stack(value, size: int, name: str) -> torch.Tensor:
    tensor = torch.as_tensor(value)
    if not tensor.is_floating_point():
        tensor = tensor.to(torch.float64)
    if tensor.dtype not in (torch.float32, torch.float64):
        tensor = tensor.to(torch.float32)
    if tensor.dim() == 2:
        tensor = tensor.unsqueeze(0)
    if tensor.dim() != 3 or tuple(tensor.shape[1:]) != (size, size):
        raise InputError(f"Camera {name} must have shape ({size},{size}) or (N,{size},{size}), "
                         f"got {tuple(tensor.shape)}")
    if not bool(torch.isfinite(tensor).all()):
        raise InputError(f"Camera {name} contains NaN or infinite values")
    return tensor


@dataclass(frozen=True, eq=False)
class Camera:
    """A stack of N pinhole cameras (one per frame, or N = 1 for a static camera).

    Attributes:
        K: (N, 3, 3) float32/float64, pixels; OpenCV intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]].
            Accepts (3, 3); stored as (N, 3, 3).
        world_to_camera: (N, 4, 4) same dtype, metres; maps homogeneous world points (Blender world)
            to OpenCV camera coordinates. Accepts (4, 4).
        width, height: image size in pixels (any, non-square included).
        near, far: clip distances along the optical axis, metres, 0 < near < far.
    """

    K: torch.Tensor
    world_to_camera: torch.Tensor
    width: int
    height: int
    near: float = 0.01
    far: float = 100.0

    def __post_init__(self):
        K = _as_matrix_stack(self.K, 3, "K")
        w2c = _as_matrix_stack(self.world_to_camera, 4, "world_to_camera")
        if K.shape[0] != w2c.shape[0] and 1 not in (K.shape[0], w2c.shape[0]):
            raise InputError(f"Camera K has {K.shape[0]} frames but world_to_camera has {w2c.shape[0]}")
        n = max(K.shape[0], w2c.shape[0])
        dtype = torch.promote_types(K.dtype, w2c.dtype)
        device = w2c.device
        object.__setattr__(self, "K", K.to(device, dtype).expand(n, 3, 3).contiguous())
        object.__setattr__(self, "world_to_camera", w2c.to(device, dtype).expand(n, 4, 4).contiguous())
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(f"Camera image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        if not (0.0 < float(self.near) < float(self.far)):
            raise InputError(f"Camera needs 0 < near < far, got near={self.near}, far={self.far}")
        object.__setattr__(self, "near", float(self.near))
        object.__setattr__(self, "far", float(self.far))

    # ----------------------------------------------------------------------------- batching
    @property
    def batch_size(self) -> int:
        """Number of cameras N in the stack."""
        return int(self.K.shape[0])

    @property
    def resolution(self) -> tuple[int, int]:
        """(height, width) in pixels, the order `rasterize` takes."""
        return (self.height, self.width)

    def __len__(self) -> int:
        return self.batch_size

    def __getitem__(self, index) -> "Camera":
        """Select frames; an int keeps a batch of one. Index with ints, slices or index tensors."""
        if isinstance(index, int):
            index = slice(index, index + 1 if index != -1 else None)
        return Camera(self.K[index], self.world_to_camera[index], self.width, self.height,
                      self.near, self.far)

    @staticmethod
    def stack(cameras: Sequence["Camera"]) -> "Camera":
        """Concatenate cameras sharing image size and clip planes into one stack (frames in order)."""
        if not cameras:
            raise InputError("Camera.stack needs at least one camera")
        first = cameras[0]
        for cam in cameras[1:]:
            if (cam.width, cam.height, cam.near, cam.far) != (first.width, first.height, first.near,
                                                              first.far):
                raise InputError("Camera.stack: cameras differ in image size or clip planes")
        return Camera(torch.cat([c.K for c in cameras]), torch.cat([c.world_to_camera for c in cameras]),
                      first.width, first.height, first.near, first.far)

    def to(self, device=None, dtype=None) -> "Camera":
        """Copy with matrices on `device` / in `dtype`."""
        return Camera(self.K.to(device, dtype), self.world_to_camera.to(device, dtype), self.width,
                      self.height, self.near, self.far)

    # ----------------------------------------------------------------------------- matrices
    def projection_matrix(self) -> torch.Tensor:
        """Clip-from-camera matrices.

        Returns:
            (N, 4, 4), camera dtype/device; maps OpenCV camera points (x, y, z, 1), metres, to clip
            coordinates with w = z, ndc x = (2u + 1)/W - 1, ndc y = (2v + 1)/H - 1 for pixel (u, v),
            and z/w = -1 at near, +1 at far.
        """
        K = self.K
        W, H, n, f = self.width, self.height, self.near, self.far
        P = torch.zeros(self.batch_size, 4, 4, dtype=K.dtype, device=K.device)
        # x_clip = (2 (fx x + s y + cx z) + z)/W - z: the +z/W is the half pixel that moves OpenCV's
        # integer pixel centres onto the rasterizer's centres at -1 + (2j + 1)/W.
        P[:, 0, 0] = 2.0 * K[:, 0, 0] / W
        P[:, 0, 1] = 2.0 * K[:, 0, 1] / W
        P[:, 0, 2] = (2.0 * K[:, 0, 2] + 1.0) / W - 1.0
        P[:, 1, 1] = 2.0 * K[:, 1, 1] / H
        P[:, 1, 2] = (2.0 * K[:, 1, 2] + 1.0) / H - 1.0
        P[:, 2, 2] = (f + n) / (f - n)
        P[:, 2, 3] = -2.0 * f * n / (f - n)
        P[:, 3, 2] = 1.0
        return P

    def world_to_clip_matrix(self) -> torch.Tensor:
        """(N, 4, 4) clip-from-world matrices, `projection_matrix() @ world_to_camera`."""
        return self.projection_matrix() @ self.world_to_camera

    # ----------------------------------------------------------------------------- points
    def _apply(self, matrices: torch.Tensor, verts: torch.Tensor, name: str) -> torch.Tensor:
        if not torch.is_tensor(verts) or not verts.is_floating_point():
            raise InputError(f"{name}: verts must be a floating-point tensor")
        if verts.dim() == 2:
            verts = verts.unsqueeze(0)
        if verts.dim() != 3 or verts.shape[-1] != 3:
            raise InputError(f"{name}: verts must be (V,3) or (B,V,3), got {tuple(verts.shape)}")
        B, N = verts.shape[0], self.batch_size
        if B != N and B != 1 and N != 1:
            raise InputError(f"{name}: {B} vertex sets for {N} cameras (need equal counts, or one of them 1)")
        m = matrices.to(verts.device, verts.dtype)
        # x' = M[:, :3] x + M[:, 3]; broadcasting (B or 1) sets against (N or 1) cameras.
        return verts @ m[:, :, :3].transpose(1, 2) + m[:, None, :, 3]

    def world_to_camera_points(self, verts: torch.Tensor) -> torch.Tensor:
        """OpenCV camera coordinates of world points.

        Args:
            verts: (V, 3) or (B, V, 3) float, metres, world space; B equal to N, or 1, or N = 1.
        Returns:
            (max(B, N), V, 3), verts' dtype/device, metres; z is the depth along the optical axis.
        """
        return self._apply(self.world_to_camera[:, :3], verts, "world_to_camera_points")

    def project_to_clip(self, verts: torch.Tensor) -> torch.Tensor:
        """Clip-space positions for the rasterizer (differentiable in verts and camera matrices).

        Args:
            verts: (V, 3) or (B, V, 3) float, metres, world space.
        Returns:
            (max(B, N), V, 4), verts' dtype/device, homogeneous clip coordinates (see module doc).
        """
        return self._apply(self.world_to_clip_matrix(), verts, "project_to_clip")

    def world_to_pixels(self, verts: torch.Tensor) -> torch.Tensor:
        """OpenCV pixel coordinates of world points (pixel centres at integers).

        Args:
            verts: (V, 3) or (B, V, 3) float, metres, world space; points must be in front (z > 0).
        Returns:
            (max(B, N), V, 2), verts' dtype/device, pixels (u right, v down).
        """
        cam = self.world_to_camera_points(verts)
        K = self.K.to(verts.device, verts.dtype)
        uvw = cam @ K.transpose(1, 2)
        return uvw[..., :2] / uvw[..., 2:3]

    def pixels_to_rays(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Back-project pixels to world-space rays (the inverse of `world_to_pixels`).

        Args:
            pixels: (P, 2) or (B, P, 2) float, OpenCV pixel coordinates (centres at integers).
        Returns:
            origins: (max(B, N), P, 3), metres, world space (the camera centres).
            directions: (max(B, N), P, 3), unit length, world space; a point at camera depth d along
                the ray is origin + direction * d / (direction . optical_axis).
        """
        if not torch.is_tensor(pixels) or not pixels.is_floating_point():
            raise InputError("pixels_to_rays: pixels must be a floating-point tensor")
        if pixels.dim() == 2:
            pixels = pixels.unsqueeze(0)
        if pixels.dim() != 3 or pixels.shape[-1] != 2:
            raise InputError(f"pixels_to_rays: pixels must be (P,2) or (B,P,2), got {tuple(pixels.shape)}")
        K = self.K.to(pixels.device, pixels.dtype)
        w2c = self.world_to_camera.to(pixels.device, pixels.dtype)
        ones = torch.ones_like(pixels[..., :1])
        cam_dirs = torch.cat([pixels, ones], -1) @ torch.linalg.inv(K).transpose(1, 2)
        c2w = torch.linalg.inv(w2c)
        dirs = cam_dirs @ c2w[:, :3, :3].transpose(1, 2)
        dirs = dirs / dirs.norm(dim=-1, keepdim=True)
        origins = c2w[:, None, :3, 3].expand_as(dirs)
        return origins, dirs


# --------------------------------------------------------------------------------- Blender
def to_blender(camera: Camera) -> dict:
    """Blender camera and render settings that reproduce a single OpenCV camera exactly.

    Blender's optical centre (shift 0) sits at the middle of the image, (W - 1)/2, (H - 1)/2 in
    OpenCV pixels, because Blender's image spans pixel edges 0..W while OpenCV puts pixel centres
    on integers; shifts are in units of the image width (sensor_fit HORIZONTAL).

    Args:
        camera: a Camera with batch_size 1 (index a stack with camera[i]); no skew.
    Returns:
        dict of plain floats/ints/str/lists, keys: type ("PERSP"), lens (mm), sensor_width,
        sensor_height (mm), sensor_fit ("HORIZONTAL"), shift_x, shift_y, clip_start, clip_end
        (metres), resolution_x, resolution_y, resolution_percentage (100), pixel_aspect_x,
        pixel_aspect_y, matrix_world (4x4 nested list, rows; camera object to world, Blender camera
        axes: looks down -Z, +Y up).
    """
    if camera.batch_size != 1:
        raise InputError(f"to_blender takes one camera, got a stack of {camera.batch_size}; "
                         "convert each frame with camera[i]")
    K = camera.K[0].detach().cpu().double().numpy()
    w2c = camera.world_to_camera[0].detach().cpu().double().numpy()
    fx, fy, skew, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    if abs(skew) > 1e-9 * abs(fx) or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InputError(f"to_blender: K must be [[fx,0,cx],[0,fy,cy],[0,0,1]] (Blender cameras have "
                         f"no skew), got {K.tolist()}")
    if fx <= 0 or fy <= 0:
        raise InputError(f"to_blender: focal lengths must be positive, got fx={fx}, fy={fy}")
    W, H = camera.width, camera.height
    # Blender's pixel aspect ratio ycor = aspect_y / aspect_x gives fy = fx / ycor; both >= 1.
    ycor = fx / fy
    aspect_x, aspect_y = (1.0, ycor) if ycor >= 1.0 else (1.0 / ycor, 1.0)
    matrix_world = np.linalg.inv(w2c) @ _CV_TO_BLENDER_AXES
    return {
        "type": "PERSP",
        "lens": float(fx * _SENSOR_WIDTH_MM / W),
        "sensor_width": _SENSOR_WIDTH_MM,
        "sensor_height": float(_SENSOR_WIDTH_MM * H * ycor / W),
        "sensor_fit": "HORIZONTAL",
        "shift_x": float(((W - 1) / 2.0 - cx) / W),
        "shift_y": float((cy - (H - 1) / 2.0) * ycor / W),
        "clip_start": camera.near,
        "clip_end": camera.far,
        "resolution_x": W,
        "resolution_y": H,
        "resolution_percentage": 100,
        "pixel_aspect_x": float(aspect_x),
        "pixel_aspect_y": float(aspect_y),
        "matrix_world": matrix_world.tolist(),
    }


def from_blender(params: dict) -> Camera:
    """OpenCV Camera from Blender camera/render settings (the inverse of `to_blender`).

    Follows Blender's view-plane rules: sensor_fit AUTO fits the larger of (aspect_x * res_x,
    aspect_y * res_y) and then uses sensor_width as that dimension's size; VERTICAL uses
    sensor_height; shifts are in units of the fitted dimension.

    Args:
        params: dict with lens (mm), sensor_width, resolution_x, resolution_y, matrix_world (4x4,
            camera object to world, Blender camera axes) and optionally sensor_height (24),
            sensor_fit ("AUTO"), shift_x, shift_y (0), pixel_aspect_x/y (1),
            resolution_percentage (100), clip_start (0.01 here; 0.1 in Blender), clip_end (100).
    Returns:
        Camera with batch_size 1, float64 matrices.
    """
    try:
        lens = float(params["lens"])
        sensor_w = float(params["sensor_width"])
        sensor_h = float(params.get("sensor_height", 24.0))
        fit = str(params.get("sensor_fit", "AUTO")).upper()
        pct = float(params.get("resolution_percentage", 100))
        W = int(int(params["resolution_x"]) * pct / 100.0)
        H = int(int(params["resolution_y"]) * pct / 100.0)
        aspect_x = float(params.get("pixel_aspect_x", 1.0))
        aspect_y = float(params.get("pixel_aspect_y", 1.0))
        shift_x = float(params.get("shift_x", 0.0))
        shift_y = float(params.get("shift_y", 0.0))
        matrix_world = np.asarray(params["matrix_world"], dtype=np.float64)
    except KeyError as exc:
        raise InputError(f"from_blender: missing camera parameter {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"from_blender: malformed camera parameters ({exc})") from None
    if fit not in ("AUTO", "HORIZONTAL", "VERTICAL"):
        raise InputError(f"from_blender: sensor_fit must be AUTO, HORIZONTAL or VERTICAL, got {fit!r}")
    if matrix_world.shape != (4, 4):
        raise InputError(f"from_blender: matrix_world must be 4x4, got shape {matrix_world.shape}")
    if lens <= 0 or sensor_w <= 0 or sensor_h <= 0 or W <= 0 or H <= 0 or aspect_x <= 0 or aspect_y <= 0:
        raise InputError("from_blender: lens, sensor size, resolution and pixel aspect must be positive")
    ycor = aspect_y / aspect_x
    fitted = fit if fit != "AUTO" else ("HORIZONTAL" if aspect_x * W >= aspect_y * H else "VERTICAL")
    sensor = sensor_h if fit == "VERTICAL" else sensor_w
    view_fac = W if fitted == "HORIZONTAL" else ycor * H
    fx = lens * view_fac / sensor
    fy = fx / ycor
    # Principal point in Blender's edge coordinates is W/2 - shift_x * view_fac; OpenCV's pixel
    # centres sit half a pixel further in.
    cx = W / 2.0 - shift_x * view_fac - 0.5
    cy = H / 2.0 + shift_y * view_fac / ycor - 0.5
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    w2c = np.linalg.inv(matrix_world @ _CV_TO_BLENDER_AXES)
    return Camera(torch.from_numpy(K), torch.from_numpy(w2c), W, H,
                  float(params.get("clip_start", 0.01)), float(params.get("clip_end", 100.0)))
