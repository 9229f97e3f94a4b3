"""Body completion: watertight, manifold, hidden body inside the garment, visible body kept."""

import numpy as np
import pytest
import torch

from d3human_addon.core.errors import OptimizationError
from d3human_addon.core.geometry.completion import boundary_vertices, complete_body
from d3human_addon.core.geometry.marching_tets import marching_tets
from d3human_addon.core.geometry.mesh import is_manifold, is_watertight, signed_volume
from d3human_addon.core.geometry.sdf import MeshSDF
from d3human_addon.core.geometry.tetgrid import build_band_grid

CELL = 0.02


def sphere_sdf(radius, centre=(0.0, 0.0, 0.0)):
    centre = np.asarray(centre, np.float32)
    return lambda p: np.linalg.norm(np.asarray(p) - centre, axis=1) - radius


@pytest.fixture(scope="module")
def scene():
    """A clothed 'person': a 0.3 m sphere; the garment is its upper half (z > 0.05); the
    body model is a 0.27 m sphere, so the garment is 3 cm loose."""
    grid = build_band_grid(sphere_sdf(0.3), [-0.45] * 3, [0.45] * 3, CELL, 0.1, use_cache=False)
    clothed = grid.sdf
    body = torch.from_numpy(sphere_sdf(0.27)(grid.verts.numpy()).astype(np.float32))
    surf_v, surf_f, _ = marching_tets(grid.verts, clothed, grid)
    v, f = surf_v.numpy(), surf_f.numpy()
    cloth_faces = v[f].mean(1)[:, 2] > 0.05
    return grid, v, f, cloth_faces, body


def test_boundary_vertices_are_the_band_faces(scene):
    grid = scene[0]
    boundary = boundary_vertices(grid).numpy()
    radius = np.linalg.norm(grid.verts.numpy(), axis=1)
    # Interior band vertices (well within the band) are never on the boundary.
    assert not boundary[np.abs(radius - 0.3) < 0.05].any()
    assert boundary[np.abs(radius - 0.3) > 0.1 + 1.8 * CELL].all()


def test_completion_is_watertight_manifold_and_inside_the_garment(scene):
    grid, v, f, cloth_faces, body = scene
    done = complete_body(grid, grid.verts, v, f, cloth_faces, body,
                         clearance=0.004, visible_depth=0.04, seam_width=0.02)
    assert is_watertight(done.faces) and is_manifold(done.faces)
    assert signed_volume(done.verts, done.faces) > 0  # outward wound
    radius = np.linalg.norm(done.verts, axis=1)
    top = done.verts[:, 2] > 0.12
    bottom = done.verts[:, 2] < -0.05
    # Hidden part (under the garment) is the body model; visible part is the clothed surface.
    assert np.abs(radius[top] - 0.27).max() < 0.004
    assert np.abs(radius[bottom] - 0.3).max() < 0.004
    # No garment point inside the body; away from the seam the hidden body keeps clearance.
    cloth = v[np.unique(f[cloth_faces])]
    assert MeshSDF(done.verts, done.faces)(cloth).min() > 0
    assert MeshSDF(done.verts, done.faces)(cloth[cloth[:, 2] > 0.08]).min() > 0.0039
    assert done.visible.dtype == bool and done.visible.any() and not done.visible.all()


def test_completion_without_overlap_fails_clearly(scene):
    grid, v, f, cloth_faces, body = scene
    far = v + 10.0                         # a clothed surface far away from the body model
    with pytest.raises(OptimizationError, match="empty"):
        complete_body(grid, grid.verts, far, f, cloth_faces, torch.ones_like(body))


def test_body_no_camera_saw_is_the_body_model(scene):
    """An unseen body region (the bottom cap, z < -0.2, as under a skirt's hem) is completed
    from the body model; the seen body below the garment stays the reconstruction."""
    grid, v, f, cloth_faces, body = scene
    centroid_z = v[f].mean(1)[:, 2]
    seen = centroid_z > -0.2
    done = complete_body(grid, grid.verts, v, f, cloth_faces, body, seen_faces=seen)
    assert is_watertight(done.faces) and is_manifold(done.faces)
    radius = np.linalg.norm(done.verts, axis=1)
    # Beyond visible_depth of the seen body, the cap is the 0.27 m body model...
    assert np.abs(radius[done.verts[:, 2] < -0.25] - 0.27).max() < 0.004
    # ... and the seen band between the garment and the cap is still the 0.3 m surface.
    band = (done.verts[:, 2] < -0.08) & (done.verts[:, 2] > -0.15)
    assert np.abs(radius[band] - 0.3).max() < 0.004
    # Without views, the same cap is the reconstruction.
    whole = complete_body(grid, grid.verts, v, f, cloth_faces, body)
    r = np.linalg.norm(whole.verts, axis=1)
    assert np.abs(r[whole.verts[:, 2] < -0.25] - 0.3).max() < 0.004


def test_tight_gap_fills_the_body_out_to_a_tight_garment_only(scene):
    """The garment is 3 cm off the body model: with `tight_gap` over twice that the hidden
    body follows the garment (clearance inside it); below 3 cm it stays the body model."""
    grid, v, f, cloth_faces, body = scene
    top = {}
    for gap in (0.03, 0.07):
        done = complete_body(grid, grid.verts, v, f, cloth_faces, body, clearance=0.004,
                             tight_gap=gap)
        assert is_watertight(done.faces) and is_manifold(done.faces)
        top[gap] = np.linalg.norm(done.verts[done.verts[:, 2] > 0.12], axis=1)
        cloth = v[np.unique(f[cloth_faces])]
        assert MeshSDF(done.verts, done.faces)(cloth).min() > 0
    assert np.abs(top[0.03] - 0.27).max() < 0.004
    assert np.abs(top[0.07] - 0.296).max() < 0.004
