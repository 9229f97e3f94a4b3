"""Camera projection, back-projection, batching and the Blender conversion."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from d3human_addon.core.errors import InputError
from d3human_addon.core.render import Camera, from_blender, rasterize, to_blender

from .conftest import look_at_camera


def _euler_xyz(rx, ry, rz):
    """Blender's XYZ Euler rotation matrix (applied X, then Y, then Z)."""
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def test_known_vertex_projects_to_known_pixel_non_square():
    K = torch.tensor([[100.0, 0, 31.5], [0, 120.0, 19.5], [0, 0, 1]])
    cam = Camera(K, torch.eye(4), width=64, height=40)
    # Camera at the origin looking down +Z: u = fx X/Z + cx, v = fy Y/Z + cy.
    pt = torch.tensor([[0.2, -0.1, 2.0]])
    uv = cam.world_to_pixels(pt)[0, 0]
    assert torch.allclose(uv, torch.tensor([100 * 0.1 + 31.5, 120 * -0.05 + 19.5]))
    clip = cam.project_to_clip(pt)[0, 0]
    ndc = clip[:3] / clip[3]
    assert torch.allclose(ndc[0], (2 * uv[0] + 1) / 64 - 1)
    assert torch.allclose(ndc[1], (2 * uv[1] + 1) / 40 - 1)
    assert clip[3] == pytest.approx(2.0)


def test_depth_maps_near_far_to_minus_one_one():
    cam = Camera(torch.tensor([[50.0, 0, 15.5], [0, 50.0, 15.5], [0, 0, 1]]), torch.eye(4), 32, 32,
                 near=0.5, far=20.0)
    clip = cam.project_to_clip(torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, 20.0], [0, 0, 3.0]]))[0]
    zw = clip[:, 2] / clip[:, 3]
    assert zw[0] == pytest.approx(-1.0, abs=1e-6)
    assert zw[1] == pytest.approx(1.0, abs=1e-6)
    assert -1 < zw[2] < 1


def test_look_at_camera_sees_up_as_up():
    cam = look_at_camera((0, -5, 1), (0, 0, 1), 48, 80, focal=60.0)
    uv = cam.world_to_pixels(torch.tensor([[0.0, 0, 1], [0, 0, 2], [1, 0, 1]], dtype=torch.float64))[0]
    assert torch.allclose(uv[0], torch.tensor([23.5, 39.5], dtype=torch.float64))
    assert uv[1, 1] < uv[0, 1]      # world up (+Z) is image up (smaller v)
    assert uv[2, 0] > uv[0, 0]      # world +X is image right for a camera looking along +Y


def test_pixels_to_rays_inverts_world_to_pixels():
    cam = look_at_camera((0.3, -4, 1.2), (0, 0, 1), 70, 50, focal=80.0, principal=(33.2, 26.9))
    pts = torch.tensor([[0.1, 0.2, 1.3], [-0.4, 0.5, 0.7], [0.0, -0.3, 1.0]], dtype=torch.float64)
    uv = cam.world_to_pixels(pts)
    origins, dirs = cam.pixels_to_rays(uv)
    to_pts = pts[None] - origins
    # The points lie on their rays: the rejection from the direction is zero.
    along = (to_pts * dirs).sum(-1, keepdim=True)
    assert torch.allclose(to_pts, along * dirs, atol=1e-9)
    assert torch.allclose(dirs.norm(dim=-1), torch.ones(1, 3, dtype=torch.float64))
    assert (along > 0).all()


def test_batched_cameras_project_per_frame():
    cams = [look_at_camera((math.sin(a) * 3, -math.cos(a) * 3, 1), (0, 0, 1), 40, 30, 50.0)
            for a in (0.0, 0.7, 2.0)]
    stack = Camera.stack(cams)
    assert stack.batch_size == 3 and len(stack[1]) == 1
    pts = torch.randn(5, 3, dtype=torch.float64) * 0.3 + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    clip = stack.project_to_clip(pts)
    assert clip.shape == (3, 5, 4)
    for i, cam in enumerate(cams):
        assert torch.allclose(clip[i], cam.project_to_clip(pts)[0])
    per_frame = stack.project_to_clip(pts.expand(3, 5, 3))
    assert torch.allclose(per_frame, clip)
    with pytest.raises(InputError):
        stack.project_to_clip(torch.zeros(2, 5, 3))


def test_projection_is_differentiable():
    cam = look_at_camera((0, -3, 1), (0, 0, 1), 32, 32, 40.0)
    pts = torch.tensor([[0.1, 0.0, 1.2]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(cam.project_to_clip, (pts,))


@pytest.mark.parametrize("size,fxy,principal", [((64, 64), (80.0, 80.0), None),
                                                 ((96, 48), (90.0, 90.0), (40.3, 30.1)),
                                                 ((40, 72), (70.0, 55.0), (18.0, 37.7)),
                                                 ((50, 30), (40.0, 61.0), (25.5, 14.0))])
def test_blender_round_trip(size, fxy, principal):
    W, H = size
    cx, cy = principal if principal is not None else ((W - 1) / 2, (H - 1) / 2)
    K = torch.tensor([[fxy[0], 0, cx], [0, fxy[1], cy], [0, 0, 1]], dtype=torch.float64)
    base = look_at_camera((0.7, -3.5, 1.6), (0.1, 0.2, 0.9), W, H, 1.0)
    cam = Camera(K, base.world_to_camera, W, H, near=0.1, far=30.0)
    params = to_blender(cam)
    assert params["sensor_fit"] == "HORIZONTAL"
    assert min(params["pixel_aspect_x"], params["pixel_aspect_y"]) == pytest.approx(1.0)
    back = from_blender(params)
    assert (back.width, back.height, back.near, back.far) == (W, H, 0.1, 30.0)
    assert torch.allclose(back.K, cam.K, atol=1e-9)
    assert torch.allclose(back.world_to_camera, cam.world_to_camera, atol=1e-9)
    if principal is None:
        assert params["shift_x"] == pytest.approx(0.0) and params["shift_y"] == pytest.approx(0.0)


def test_from_blender_matches_known_blender_cameras():
    # Blender's default camera: 50 mm on a 36 mm sensor, 1920x1080, no shift -> optical centre at
    # the image middle, which is (959.5, 539.5) with OpenCV's integer pixel centres.
    rot = _euler_xyz(math.radians(90), 0, 0)         # looks along +Y, up +Z
    mw = np.eye(4)
    mw[:3, :3], mw[:3, 3] = rot, (0, -5, 1)
    cam = from_blender({"lens": 50.0, "sensor_width": 36.0, "sensor_fit": "AUTO",
                        "resolution_x": 1920, "resolution_y": 1080, "matrix_world": mw.tolist()})
    fx = 50.0 / 36.0 * 1920
    assert torch.allclose(cam.K[0], torch.tensor([[fx, 0, 959.5], [0, fx, 539.5], [0, 0, 1]],
                                                 dtype=torch.float64))
    uv = cam.world_to_pixels(torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]], dtype=torch.float64))[0]
    assert torch.allclose(uv[0], torch.tensor([959.5, 539.5], dtype=torch.float64))
    assert uv[1, 1] < 539.5
    # Portrait with AUTO fit: the sensor width spans the (larger) height. Shift 0.1 of that.
    cam = from_blender({"lens": 50.0, "sensor_width": 36.0, "sensor_fit": "AUTO", "shift_x": 0.1,
                        "shift_y": -0.05, "resolution_x": 1080, "resolution_y": 1920,
                        "matrix_world": mw.tolist()})
    fx = 50.0 / 36.0 * 1920
    assert cam.K[0, 0, 0].item() == pytest.approx(fx)
    assert cam.K[0, 0, 2].item() == pytest.approx(539.5 - 0.1 * 1920)
    assert cam.K[0, 1, 2].item() == pytest.approx(959.5 - 0.05 * 1920)
    # VERTICAL fit uses sensor_height for the image height.
    cam = from_blender({"lens": 35.0, "sensor_width": 36.0, "sensor_height": 24.0,
                        "sensor_fit": "VERTICAL", "resolution_x": 600, "resolution_y": 400,
                        "resolution_percentage": 50, "matrix_world": mw.tolist()})
    assert (cam.width, cam.height) == (300, 200)
    assert cam.K[0, 1, 1].item() == pytest.approx(35.0 / 24.0 * 200)


def test_clip_to_pixel_matches_rasterizer():
    """A tiny triangle around pixel (u, v) must cover exactly row v, column u."""
    W, H = 37, 23
    cam = look_at_camera((0.2, -2, 1.1), (0, 0, 1), W, H, 30.0, principal=(17.3, 10.8))
    for (u, v) in [(0, 0), (5, 17), (36, 22), (20, 3)]:
        corners = torch.tensor([[u - 0.3, v - 0.3], [u + 0.35, v - 0.2], [u, v + 0.3]], dtype=torch.float64)
        origins, dirs = cam.pixels_to_rays(corners)
        verts = (origins + 2.0 * dirs)[0]
        rast = rasterize(cam.project_to_clip(verts), torch.tensor([[0, 1, 2]]), cam.resolution,
                         backend="torch")
        covered = (rast[0, ..., 3] > 0).nonzero().tolist()
        assert covered == [[v, u]]


def test_camera_rejects_bad_input():
    with pytest.raises(InputError):
        Camera(torch.eye(2), torch.eye(4), 10, 10)
    with pytest.raises(InputError):
        Camera(torch.eye(3), torch.eye(4), 0, 10)
    with pytest.raises(InputError):
        Camera(torch.eye(3), torch.eye(4), 10, 10, near=1.0, far=0.5)
    with pytest.raises(InputError):
        to_blender(Camera(torch.tensor([[10.0, 1.0, 5], [0, 10, 5], [0, 0, 1]]), torch.eye(4), 10, 10))
    with pytest.raises(InputError):
        from_blender({"lens": 50.0})
