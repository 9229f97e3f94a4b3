"""to_blender checked against Blender itself (bpy in a subprocess, skipped without bpy).

Blender projects with its own camera code (`world_to_camera_view`, i.e. the camera's view frame:
sensor fit, shift, pixel aspect); its normalized frame coordinates (0, 0 at the bottom-left image
corner, 1, 1 at the top-right) become OpenCV pixels as u = x W - 0.5, v = (1 - y) H - 0.5.
"""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest
import torch

from d3human_addon.core.render import Camera, from_blender, to_blender

from .conftest import look_at_camera

pytestmark = pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="bpy not installed")

_SCRIPT = r"""
import json, sys
import bpy
from mathutils import Matrix, Vector
from bpy_extras.object_utils import world_to_camera_view
cases = json.loads(sys.stdin.read())
scene = bpy.context.scene
data = bpy.data.cameras.new("probe")
obj = bpy.data.objects.new("probe", data)
scene.collection.objects.link(obj)
out = []
for case in cases:
    p = case["params"]
    for key in ("lens", "sensor_width", "sensor_height", "sensor_fit", "shift_x", "shift_y",
                "clip_start", "clip_end", "type"):
        setattr(data, key, p[key])
    r = scene.render
    r.resolution_x, r.resolution_y = p["resolution_x"], p["resolution_y"]
    r.resolution_percentage = p["resolution_percentage"]
    r.pixel_aspect_x, r.pixel_aspect_y = p["pixel_aspect_x"], p["pixel_aspect_y"]
    obj.matrix_world = Matrix(p["matrix_world"])
    bpy.context.view_layer.update()
    out.append([list(world_to_camera_view(scene, obj, Vector(pt)))[:3] for pt in case["points"]])
print(json.dumps(out))
"""


def _cases():
    cams = []
    for (W, H, fx, fy, cx, cy) in [(64, 64, 70.0, 70.0, 31.5, 31.5),
                                   (120, 60, 100.0, 100.0, 50.2, 33.9),
                                   (45, 90, 60.0, 60.0, 25.0, 40.0),
                                   (80, 50, 90.0, 60.0, 41.0, 22.5),
                                   (50, 80, 55.0, 77.0, 20.0, 44.0)]:
        base = look_at_camera((0.6, -3.2, 1.5), (0.0, 0.1, 1.0), W, H, 1.0)
        K = torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=torch.float64)
        cams.append(Camera(K, base.world_to_camera, W, H, 0.1, 20.0))
    return cams


def test_to_blender_matches_blender_projection():
    cams = _cases()
    pts = torch.tensor([[0.0, 0.1, 1.0], [0.3, -0.2, 1.4], [-0.4, 0.5, 0.6], [0.2, 0.0, 0.8]],
                       dtype=torch.float64)
    payload = [{"params": to_blender(c), "points": pts.tolist()} for c in cams]
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], input=json.dumps(payload), text=True,
                          capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    frames = json.loads(proc.stdout.strip().splitlines()[-1])
    for cam, frame in zip(cams, frames):
        f = torch.tensor(frame, dtype=torch.float64)
        blender_uv = torch.stack([f[:, 0] * cam.width - 0.5, (1 - f[:, 1]) * cam.height - 0.5], -1)
        ours = cam.world_to_pixels(pts)[0]
        assert torch.allclose(blender_uv, ours, atol=1e-6), (cam.width, cam.height, blender_uv, ours)
        depth = cam.world_to_camera_points(pts)[0, :, 2]
        assert torch.allclose(f[:, 2], depth, atol=1e-6)
        # And back: Blender parameters -> the same OpenCV camera.
        back = from_blender(to_blender(cam))
        assert torch.allclose(back.K, cam.K, atol=1e-9)
