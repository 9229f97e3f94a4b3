"""The last guarantee of body completion: garment points end up outside the body."""

import numpy as np
import trimesh

from d3human_addon.core.geometry.completion import CompletedBody, push_outside
from d3human_addon.core.geometry.sdf import MeshSDF


def test_push_outside_moves_only_points_inside_or_too_close():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    body = CompletedBody(np.asarray(sphere.vertices, np.float32),
                         np.asarray(sphere.faces, np.int32),
                         np.ones(len(sphere.faces), bool))
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(300, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = np.concatenate([np.full(100, 0.095),     # 5 mm inside
                            np.full(100, 0.1005),    # outside, closer than the margin
                            np.full(100, 0.13)])     # well outside: must not move
    points = directions * radii[:, None]
    moved, count, largest = push_outside(points, body, margin=0.002)
    distance = MeshSDF(body.verts, body.faces)(moved)
    assert count == 200
    assert distance.min() > 0.0019
    np.testing.assert_allclose(moved[200:], points[200:], atol=1e-6)
    # Each pushed point went to its nearest body point plus the margin, not somewhere else.
    assert np.linalg.norm(moved[:200] - points[:200], axis=1).max() < 0.0075
    assert 0.0065 < largest < 0.0075
