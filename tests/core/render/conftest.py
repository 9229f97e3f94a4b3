"""Shared scenes and cameras for the render tests."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from d3human_addon.core.render import Camera


def look_at_camera(eye, target, width: int, height: int, focal: float, up=(0.0, 0.0, 1.0),
                   near: float = 0.05, far: float = 50.0, principal=None) -> Camera:
    """OpenCV camera at `eye` looking at `target` (world Z up), focal in pixels."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = R, -R @ eye
    cx, cy = principal if principal is not None else ((width - 1) / 2, (height - 1) / 2)
    K = np.array([[focal, 0, cx], [0, focal, cy], [0, 0, 1.0]])
    return Camera(torch.tensor(K), torch.tensor(w2c), width, height, near, far)


def occlusion_scene():
    """A sphere in front of a box (world Z up, metres): (V, 3) float64 numpy, (F, 3) int64 numpy."""
    box = trimesh.creation.box(extents=(1.2, 0.6, 0.9))
    box.apply_translation((0.1, 0.6, 1.0))
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.35)
    sphere.apply_translation((-0.05, 0.0, 1.05))
    verts = np.concatenate([box.vertices, sphere.vertices])
    faces = np.concatenate([box.faces, sphere.faces + len(box.vertices)])
    return verts, faces


@pytest.fixture(autouse=True)
def _two_threads():
    """Tests run on 2 shared cores; keep torch from oversubscribing them."""
    old = torch.get_num_threads()
    torch.set_num_threads(min(old, 2))
    yield
    torch.set_num_threads(old)


@pytest.fixture
def scene_camera():
    def make(width, height):
        return look_at_camera((0.4, -3.0, 1.4), (0.0, 0.3, 1.0), width, height,
                              focal=2.0 * max(width, height))
    return make
