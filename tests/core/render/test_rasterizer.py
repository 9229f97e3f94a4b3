"""Rasterizer coverage, ids, barycentrics and depth against independent references."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from trimesh.ray.ray_triangle import ray_triangle_id

from d3human_addon.core.errors import ConfigError, InputError
from d3human_addon.core.render import Rasterizer, rasterize
from d3human_addon.core.render import _torch_raster

from .conftest import look_at_camera, occlusion_scene
from .rasterizer_reference import rasterize_reference


class _BoxTree:
    """Stand-in for trimesh's rtree index (not installed): exact AABB overlap queries in numpy."""

    def __init__(self, triangles):
        self.lo, self.hi = triangles.min(1), triangles.max(1)
        self.bounds = np.concatenate([self.lo.min(0), self.hi.max(0)])  # rtree's interleaved order

    def intersection(self, bounds):
        lo, hi = np.asarray(bounds[:3]), np.asarray(bounds[3:])
        return np.nonzero(((self.lo <= hi) & (self.hi >= lo)).all(1))[0]


def _ray_cast_ids(camera, verts, faces):
    """(H, W) int64 face id + 1 of the first hit through each pixel centre (0 = miss), and its depth."""
    H, W = camera.height, camera.width
    v, u = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    pix = torch.tensor(np.stack([u.ravel(), v.ravel()], -1), dtype=torch.float64)
    origins, dirs = (t[0].numpy() for t in camera.pixels_to_rays(pix))
    tris = verts[faces]
    tri, ray, loc = ray_triangle_id(tris, origins, dirs, tree=_BoxTree(tris), multiple_hits=False)
    ids = np.zeros(H * W, dtype=np.int64)
    ids[ray] = tri + 1
    return ids.reshape(H, W)


@pytest.mark.parametrize("width,height", [(64, 64), (80, 48), (48, 80)])
def test_ids_match_trimesh_ray_casting_with_occlusion(scene_camera, width, height):
    verts, faces = occlusion_scene()
    cam = scene_camera(width, height)
    expected = _ray_cast_ids(cam, verts, faces)
    rast = rasterize(cam.project_to_clip(torch.tensor(verts)), torch.tensor(faces), cam.resolution,
                     backend="torch")
    ids = rast[0, ..., 3].long().numpy()
    assert (expected > 0).mean() > 0.3 and (expected > len(faces) - 320).any()  # sphere is in view
    assert (ids == expected).mean() >= 0.995
    assert ((ids > 0) == (expected > 0)).mean() >= 0.995


def test_ground_plane_crossing_behind_camera_matches_ray_casting():
    """Triangles with vertices behind the camera (w < 0) are rasterized without clipping artefacts."""
    cam = look_at_camera((0, -1, 1.0), (0, 2, 0.2), 40, 30, 30.0, far=1000.0)
    verts = np.array([[-50.0, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0], [0.0, 3, 0.5],
                      [0.6, 3, 0.5], [0.3, 3, 1.2]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    clip = cam.project_to_clip(torch.tensor(verts))
    assert (clip[0, :4, 3] < 0).any() and (clip[0, :4, 3] > 0).any()
    ids = rasterize(clip, torch.tensor(faces), cam.resolution, backend="torch")[0, ..., 3].long().numpy()
    expected = _ray_cast_ids(cam, verts, faces)
    assert (expected == 1).any() and (expected == 2).any() and (expected == 3).any()
    assert (ids == expected).mean() >= 0.995


def _random_scene(seed, n_small=10, n_big=3):
    """Random triangles in front of the camera: small ones (tile path) and big ones (span path)."""
    g = torch.Generator().manual_seed(seed)
    tris = []
    for n, scale in ((n_small, 0.25), (n_big, 1.6)):
        centre = torch.rand(n, 1, 2, generator=g, dtype=torch.float64) * 2.4 - 1.2
        xy = centre + (torch.rand(n, 3, 2, generator=g, dtype=torch.float64) - 0.5) * scale
        w = 1.0 + 2.0 * torch.rand(n, 3, 1, generator=g, dtype=torch.float64)
        zw = torch.rand(n, 3, 1, generator=g, dtype=torch.float64) * 1.8 - 0.9
        tris.append(torch.cat([xy * w, zw * w, w], -1))
    clip = torch.cat(tris).reshape(-1, 4)
    faces = torch.arange(clip.shape[0]).reshape(-1, 3)
    return clip, faces


@pytest.mark.parametrize("seed,height,width", [(0, 12, 16), (1, 17, 9), (2, 10, 10)])
def test_matches_reference_twin(seed, height, width):
    clip, faces = _random_scene(seed)
    ref = rasterize_reference(clip.numpy(), faces.numpy(), height, width)
    for dtype in (torch.float64, torch.float32):
        rast = rasterize(clip.to(dtype), faces, (height, width), backend="torch")[0].double().numpy()
        assert (rast[..., 3] == ref[..., 3]).all()
        assert np.abs(rast[..., :3] - ref[..., :3]).max() < 1e-5


def test_batch_and_chunking_do_not_change_results():
    clip_a, faces = _random_scene(3, n_small=40, n_big=6)
    clip_b, _ = _random_scene(4, n_small=40, n_big=6)
    clip = torch.stack([clip_a, clip_b]).float()
    big = Rasterizer("torch").rasterize(clip, faces, (40, 56))
    small = Rasterizer("torch", max_candidates=1024).rasterize(clip, faces, (40, 56))
    single = torch.cat([Rasterizer("torch").rasterize(c, faces, (40, 56)) for c in clip])
    assert torch.equal(big, small) and torch.equal(big, single)


def test_depth_keys_order_like_floats():
    zw = torch.tensor([-1.0, -0.5, -1e-30, 0.0, 1e-30, 0.25, 1.0])
    keys = _torch_raster._depth_keys(zw, torch.zeros(7, dtype=torch.int64))
    assert (keys[1:] > keys[:-1]).all()


def test_near_far_clipping_and_empty_pixels():
    # One triangle in range, one beyond far (z/w > 1), one before near (z/w < -1).
    tri = torch.tensor([[-0.9, -0.9], [0.9, -0.9], [0.0, 0.9]], dtype=torch.float64)
    clip = torch.cat([torch.cat([tri, torch.full((3, 1), zw), torch.ones(3, 1)], 1)
                      for zw in (1.5, 0.3, -1.2)]).double()
    faces = torch.arange(9).reshape(3, 3)
    rast = rasterize(clip, faces, (8, 8), backend="torch")[0]
    assert set(rast[..., 3].unique().tolist()) == {0.0, 2.0}
    assert (rast[rast[..., 3] == 0] == 0).all()
    assert torch.allclose(rast[rast[..., 3] == 2][:, 2], torch.tensor(0.3, dtype=torch.float64))


def test_no_backface_culling():
    tri = torch.tensor([[-0.8, -0.8, 0, 1], [0.8, -0.8, 0, 1], [0, 0.8, 0, 1]], dtype=torch.float64)
    a = rasterize(tri, torch.tensor([[0, 1, 2]]), (16, 16), backend="torch")[0, ..., 3]
    b = rasterize(tri, torch.tensor([[0, 2, 1]]), (16, 16), backend="torch")[0, ..., 3]
    assert a.sum() > 20 and torch.equal(a, b)


def test_invalid_input_raises_actionable_errors():
    clip = torch.zeros(1, 3, 4)
    with pytest.raises(InputError):
        rasterize(clip, torch.tensor([[0, 1, 3]]), (4, 4), backend="torch")
    with pytest.raises(InputError):
        rasterize(clip, torch.tensor([[0.0, 1, 2]]), (4, 4), backend="torch")
    with pytest.raises(InputError):
        rasterize(torch.zeros(1, 3, 3), torch.tensor([[0, 1, 2]]), (4, 4), backend="torch")
    with pytest.raises(InputError):
        rasterize(clip, torch.tensor([[0, 1, 2]]), (0, 4), backend="torch")
    with pytest.raises(ConfigError):
        Rasterizer("opengl")
    if not torch.cuda.is_available():
        with pytest.raises((ConfigError, InputError)):
            rasterize(clip, torch.tensor([[0, 1, 2]]), (4, 4), backend="nvdiffrast")


def test_a_fine_closed_mesh_has_no_cracks_in_float32():
    """A closed sphere of 82k small faces: inside its outline every pixel shows a face turned
    towards the camera. In float32 plane set-up the determinant's rounding let pixels fall
    through between adjacent triangles to the far side (16 of ~10k here)."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=6, radius=0.3)
    verts = torch.tensor(sphere.vertices, dtype=torch.float32)
    faces = torch.tensor(sphere.faces, dtype=torch.int64)
    depth = verts[:, 2] + 2.0            # camera 2 m in front of the centre, looking along +z
    near, far = 0.1, 10.0
    clip = torch.stack([3.0 * verts[:, 0], 3.0 * verts[:, 1],
                        depth * (far + near) / (far - near) - 2 * far * near / (far - near),
                        depth], -1)[None]
    face = rasterize(clip, faces, (256, 256), backend="torch")[0, ..., 3].long() - 1
    seen = face[face >= 0]
    normals = torch.tensor(sphere.face_normals, dtype=torch.float32)[seen]
    towards = torch.tensor(sphere.triangles_center, dtype=torch.float32)[seen] - torch.tensor(
        [0.0, 0.0, -2.0])
    assert seen.numel() > 10000
    assert int(((normals * towards).sum(-1) > 0).sum()) == 0
