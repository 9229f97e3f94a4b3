"""Bake an albedo texture for a mesh from the input frames where it is visible.

UVs come from xatlas. Every texel of the UV layout is located on the mesh (rasterized in
UV space with the same rasterizer), followed into each posed frame, tested for visibility
against a depth render of the whole posed scene (the garment hides the body), and coloured
from the frame, weighted by how squarely the camera sees it. Texels never seen (the body
under the garment) are filled from their neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..body.lbs import linear_blend_skinning
from .camera import Camera
from .rasterizer import get_rasterizer
from .shading import rasterize_mesh, vertex_normals

DEPTH_TOLERANCE_M = 0.01


@dataclass(frozen=True)
class BakedTexture:
    """loop_uvs: (F*3, 2) float32 UV per face corner, Blender's convention (v up);
    image: (S, S, 3) uint8 RGB, row 0 at the top (as stored in a PNG);
    coverage: fraction of the used texels seen in at least one frame."""

    loop_uvs: np.ndarray
    image: np.ndarray
    coverage: float


def unwrap(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F*3, 2) per-corner UVs of the mesh's faces (xatlas keeps face and corner order)."""
    import xatlas

    vmapping, indices, uvs = xatlas.parametrize(np.asarray(verts, np.float32),
                                                np.asarray(faces, np.uint32))
    if not np.array_equal(vmapping[indices], faces):
        raise RuntimeError("xatlas reordered the faces; per-corner UVs would be wrong")
    return uvs[indices].reshape(-1, 2).astype(np.float32)


def _texel_locations(loop_uvs: np.ndarray, faces: np.ndarray, size: int):
    """Face id (T,) and barycentrics (T, 3) of every covered texel, and its flat index."""
    uv = torch.from_numpy(loop_uvs).reshape(-1, 2)
    # One vertex per face corner, so each triangle sits at its own UVs.
    clip = torch.stack([uv[:, 0] * 2 - 1, 1 - uv[:, 1] * 2, torch.zeros(len(uv)),
                        torch.ones(len(uv))], dim=1)[None]
    corners = torch.arange(len(uv), dtype=torch.int64).reshape(-1, 3)
    rast = get_rasterizer("torch").rasterize(clip, corners, (size, size))[0]
    covered = torch.nonzero(rast[..., 3] > 0).numpy()
    texel = covered[:, 0] * size + covered[:, 1]
    hit = rast[covered[:, 0], covered[:, 1]].numpy()
    face = hit[:, 3].astype(np.int64) - 1
    bary = np.stack([hit[:, 0], hit[:, 1], 1 - hit[:, 0] - hit[:, 1]], axis=1)
    return face, bary, texel


def _dilate(image: np.ndarray, known: np.ndarray, rounds: int = 64) -> np.ndarray:
    """Fill unknown texels with the mean of known neighbours, growing outwards."""
    import cv2

    image, known = image.astype(np.float32), known.astype(np.float32)
    kernel = np.ones((3, 3), np.float32)
    for _ in range(rounds):
        if known.all():
            break
        total = cv2.filter2D(image * known[..., None], -1, kernel,
                             borderType=cv2.BORDER_CONSTANT)
        count = cv2.filter2D(known, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        grow = (known == 0) & (count > 0)
        image[grow] = total[grow] / count[grow, None]
        known = np.maximum(known, grow.astype(np.float32))
    return image


def bake_texture(verts: np.ndarray, faces: np.ndarray, posed: np.ndarray,
                 scene_posed: list[tuple[np.ndarray, np.ndarray]], images: np.ndarray,
                 camera: Camera, size: int = 512) -> BakedTexture:
    """Albedo texture of one mesh from the input frames.

    Args:
        verts (V, 3), faces (F, 3): the mesh in canonical space (only its UVs depend on it).
        posed: (N, V, 3) the mesh posed in each frame, world space, metres.
        scene_posed: per frame, (verts, faces) of everything that can hide it (the mesh
            itself included), world space.
        images: (N, H, W, 3) uint8 RGB input frames; camera: a stack of N cameras.
    """
    loop_uvs = unwrap(verts, faces)
    face, bary, texel = _texel_locations(loop_uvs, faces, size)
    corners = faces[face]
    color = np.zeros((len(texel), 3))
    weight = np.zeros(len(texel))
    height, width = images.shape[1:3]
    for n in range(len(posed)):
        cam = camera[n].to(dtype=torch.float32)
        points = np.einsum("tk,tkc->tc", bary, posed[n][corners])
        normals = vertex_normals(torch.from_numpy(posed[n]).float(),
                                 torch.from_numpy(faces)).numpy()
        normal = np.einsum("tk,tkc->tc", bary, normals[corners])
        pts = torch.from_numpy(points).float()
        pixels = cam.world_to_pixels(pts)[0].numpy()
        depth = cam.world_to_camera_points(pts)[0, :, 2].numpy()
        eye = torch.linalg.inv(cam.world_to_camera[0].double())[:3, 3].float().numpy()
        view = eye - points
        facing = np.einsum("tc,tc->t", normal, view) / np.linalg.norm(view, axis=1).clip(1e-9) \
            / np.linalg.norm(normal, axis=1).clip(1e-9)
        scene_v, scene_f = scene_posed[n]
        depth_map = _depth_image(cam, scene_v, scene_f)
        col = np.clip(np.round(pixels[:, 0]).astype(np.int64), 0, width - 1)
        row = np.clip(np.round(pixels[:, 1]).astype(np.int64), 0, height - 1)
        inside = (pixels[:, 0] > -0.5) & (pixels[:, 0] < width - 0.5) & \
            (pixels[:, 1] > -0.5) & (pixels[:, 1] < height - 0.5)
        visible = inside & (facing > 0.2) & \
            (np.abs(depth - depth_map[row, col]) < DEPTH_TOLERANCE_M)
        w = np.where(visible, facing, 0.0)
        color += w[:, None] * images[n][row, col].astype(np.float64)
        weight += w
    seen = weight > 0
    flat = np.zeros((size * size, 3), np.float32)
    known = np.zeros(size * size, np.float32)
    flat[texel[seen]] = color[seen] / weight[seen, None]
    known[texel[seen]] = 1
    image = _dilate(flat.reshape(size, size, 3), known.reshape(size, size))
    return BakedTexture(loop_uvs, np.clip(image, 0, 255).astype(np.uint8),
                        float(seen.mean()) if len(seen) else 0.0)


def _depth_image(camera: Camera, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(H, W) float64 camera depth (metres) of the nearest surface, +inf where empty."""
    v = torch.from_numpy(np.asarray(verts, np.float32))
    f = torch.from_numpy(np.asarray(faces, np.int64))
    with torch.no_grad():
        frags = rasterize_mesh(camera, v, f)
        z = camera.world_to_camera_points(v)[..., 2:3]
        depth = frags.rasterizer.interpolate(z, frags.rast, f)[0, ..., 0]
    return torch.where(frags.mask[0], depth, torch.full_like(depth, np.inf)).double().numpy()


def bake_result_textures(result, size: int = 1024, max_frames: int = 12
                         ) -> dict[str, BakedTexture]:
    """Textures of a `core.io.result.ResultFolder`'s body and cloth from its sequence's
    frames (evenly spaced, at most `max_frames`). Empty when the sequence is unavailable."""
    if result.sequence is None or result.K is None:
        return {}
    from ..io.sequence import load_sequence

    picks = np.unique(np.linspace(0, result.frames - 1, min(max_frames, result.frames))
                      .round().astype(int))
    sequence = load_sequence(result.sequence, check=False)
    images = np.stack([sequence.image(int(i)) for i in picks])
    camera = Camera(torch.from_numpy(result.K[picks]), torch.from_numpy(
        result.world_to_camera[picks]), result.width, result.height)
    transforms = torch.as_tensor(result.bone_transforms[picks], dtype=torch.float64)

    def posed(verts, weights, offsets):
        """(N, V, 3) float64 world: canonical verts plus the picked frames' offsets, skinned."""
        rest = torch.as_tensor(verts, dtype=torch.float64)
        if offsets is not None:
            rest = rest + torch.as_tensor(offsets[picks], dtype=torch.float64)
        weights = torch.as_tensor(weights, dtype=torch.float64)
        return linear_blend_skinning(rest, weights, transforms).numpy()

    body = posed(result.body_verts, result.body_weights, result.body_detail)
    cloth = posed(result.cloth_verts, result.cloth_weights, result.cloth_detail)
    both_faces = np.concatenate([result.body_faces, result.cloth_faces + len(body[0])])
    scene = [(np.concatenate([b, c]), both_faces) for b, c in zip(body, cloth)]
    return {"body": bake_texture(result.body_verts, result.body_faces, body, scene, images,
                                 camera, size),
            "cloth": bake_texture(result.cloth_verts, result.cloth_faces, cloth, scene,
                                  images, camera, size)}
