"""The Blender camera built from an OpenCV camera projects points to the same pixels."""

import bpy
import numpy as np
import pytest
import torch
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from d3human_addon.core.render.camera import Camera, to_blender
from d3human_addon.scene import camera as scene_camera
from d3human_addon.scene import objects


def look_at_w2c(eye, target):
    """OpenCV world->camera for a camera at `eye` looking at `target`, Z-up world."""
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, -R @ eye
    return w2c


def project_with_blender(camera_obj, points_world: np.ndarray) -> np.ndarray:
    """Pixel coordinates (OpenCV convention) of world points through Blender's own camera
    model, the independent reference for the conversion."""
    scene = bpy.context.scene
    width = scene.render.resolution_x * scene.render.resolution_percentage / 100
    height = scene.render.resolution_y * scene.render.resolution_percentage / 100
    out = []
    for point in points_world:
        ndc = world_to_camera_view(scene, camera_obj, Vector(point))
        out.append((ndc.x * width - 0.5, (1.0 - ndc.y) * height - 0.5))
    return np.array(out)


@pytest.mark.parametrize("size,K", [
    ((64, 64), [[70.0, 0, 30.2], [0, 70.0, 33.7], [0, 0, 1]]),
    ((80, 48), [[90.0, 0, 41.0], [0, 95.0, 22.5], [0, 0, 1]]),
])
def test_blender_camera_matches_opencv_projection(clean_scene, size, K):
    width, height = size
    w2c = look_at_w2c(np.array([0.3, -3.0, 1.2]), np.array([0, 0, 1.0]))
    cam = Camera(torch.tensor(K, dtype=torch.float64), torch.from_numpy(w2c), width, height)
    points = np.random.default_rng(0).normal(scale=0.3, size=(20, 3)) + [0, 0, 1.0]
    expected = cam.world_to_pixels(torch.from_numpy(points))[0].numpy()
    obj = scene_camera.camera_object("cam", [to_blender(cam)],
                                     objects.ensure_collection("camera-test"))
    got = project_with_blender(obj, points)
    assert np.abs(got - expected).max() < 1e-3


def test_per_frame_cameras_animate_position_rotation_and_focal(clean_scene):
    """A moving, zooming camera: at every frame Blender projects like that frame's camera."""
    width, height = 96, 64
    eyes = [np.array([0.3, -3.0, 1.2]), np.array([1.5, -2.6, 1.4]), np.array([2.8, -0.9, 1.0])]
    focals = [80.0, 95.0, 110.0]
    cams = []
    for eye, f in zip(eyes, focals):
        K = torch.tensor([[f, 0, 47.0], [0, f, 31.5], [0, 0, 1]], dtype=torch.float64)
        w2c = torch.from_numpy(look_at_w2c(eye, np.array([0, 0, 1.0])))
        cams.append(Camera(K, w2c, width, height))
    obj = scene_camera.camera_object("moving", [to_blender(c) for c in cams],
                                     objects.ensure_collection("camera-test"), first_frame=1)
    points = np.random.default_rng(1).normal(scale=0.3, size=(20, 3)) + [0, 0, 1.0]
    errors = []
    for k, cam in enumerate(cams):
        bpy.context.scene.frame_set(1 + k)
        expected = cam.world_to_pixels(torch.from_numpy(points))[0].numpy()
        errors.append(np.abs(project_with_blender(obj, points) - expected).max())
    assert max(errors) < 1e-3, errors
    # Not the first camera held still: frame 3 differs from frame 1 by many pixels.
    first = cams[0].world_to_pixels(torch.from_numpy(points))[0].numpy()
    third = cams[2].world_to_pixels(torch.from_numpy(points))[0].numpy()
    assert np.abs(first - third).max() > 10
