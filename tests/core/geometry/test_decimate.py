"""Decimation for game use: a dense sphere reduced to N triangles has N +- 5% of them, stays
on the sphere, and its skinning weights and detail offsets follow smooth fields given on
the original; a result's body and each garment part are reduced, the rest kept."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from d3human_addon.core.errors import InputError
from d3human_addon.core.geometry.decimate import decimate_mesh, decimate_result
from d3human_addon.core.io.result import ResultFolder

RADIUS = 0.1


def sphere(centre=(0.0, 0.0, 0.0), subdivisions=5):
    mesh = trimesh.creation.icosphere(subdivisions, radius=RADIUS)
    return np.asarray(mesh.vertices) + centre, np.asarray(mesh.faces)


def weight_field(points):
    """(P, 3) smooth skinning weights: a softmax of three linear functions of position."""
    logits = points @ np.array([[20.0, -10.0, 0.0], [0.0, 15.0, -15.0], [5.0, 5.0, 10.0]])
    e = np.exp(logits - logits.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def detail_field(points, frames=2):
    """(frames, P, 3) smooth offsets, a few millimetres."""
    return np.stack([0.004 * np.sin(8 * points + k) for k in range(frames)])


def test_a_dense_sphere_reduced_to_n_triangles_stays_on_the_sphere():
    verts, faces = sphere()
    out = decimate_mesh(verts, faces, 2000)
    assert abs(len(out.faces) - 2000) <= 100
    assert out.faces.max() < len(out.verts)
    corners = out.verts[out.faces]
    centres = corners.mean(axis=1)            # where a flat face is farthest in
    for points in (out.verts, centres, (corners + np.roll(corners, 1, axis=1)) / 2):
        assert np.abs(np.linalg.norm(points, axis=-1) - RADIUS).max() < 0.002


def test_weights_and_detail_follow_the_fields_of_the_original():
    verts, faces = sphere()
    out = decimate_mesh(verts, faces, 2000)
    weights = out.carry(weight_field(verts), faces)
    assert np.allclose(weights.sum(axis=1), 1, atol=1e-9) and weights.min() >= 0
    assert np.abs(weights - weight_field(out.verts)).max() < 0.02
    detail = out.carry(detail_field(verts), faces, axis=1)
    assert detail.shape == (2, len(out.verts), 3)
    assert np.abs(detail - detail_field(out.verts)).max() < 0.0005


def test_a_mesh_under_the_target_is_kept_as_it_is():
    verts, faces = sphere(subdivisions=2)
    out = decimate_mesh(verts, faces, 5000)
    assert np.array_equal(out.faces, faces) and np.array_equal(out.verts, verts)
    assert np.allclose(out.carry(weight_field(verts), faces), weight_field(verts))


def make_result(frames=2):
    body_verts, body_faces = sphere()
    left, left_faces = sphere((0.3, 0, 0), 4)
    right, right_faces = sphere((-0.3, 0, 0), 4)
    cloth_verts = np.concatenate([left, right])
    cloth_faces = np.concatenate([left_faces, right_faces + len(left)])
    return ResultFolder(
        path=Path("result"), info={}, template_settings={},
        cloth_verts=cloth_verts.astype(np.float32), cloth_faces=cloth_faces,
        body_verts=body_verts.astype(np.float32), body_faces=body_faces,
        bone_names=["a", "b", "c"], parents=np.array([-1, 0, 1]), rest_joints=np.zeros((3, 3)),
        cloth_weights=weight_field(cloth_verts).astype(np.float32),
        body_weights=weight_field(body_verts).astype(np.float32),
        bone_transforms=np.tile(np.eye(4), (frames, 3, 1, 1)), body_model="anny",
        shape=np.zeros(4), cloth_detail=detail_field(cloth_verts, frames).astype(np.float32),
        body_detail=None, fps=30.0, sequence=None, K=None, world_to_camera=None, width=0,
        height=0, media=None)


def test_a_result_has_its_body_and_each_garment_part_reduced():
    result = make_result()
    out = decimate_result(result, 1500)
    assert abs(len(out.body_faces) - 1500) <= 75
    assert abs(len(out.cloth_faces) - 2 * 1500) <= 150   # two parts, each reduced
    for verts, faces, weights in ((out.body_verts, out.body_faces, out.body_weights),
                                  (out.cloth_verts, out.cloth_faces, out.cloth_weights)):
        assert verts.dtype == np.float32 and faces.max() == len(verts) - 1
        assert weights.shape == (len(verts), 3) and weights.dtype == np.float32
        assert np.allclose(weights.sum(axis=1), 1, atol=1e-5)
        assert np.abs(weights - weight_field(verts)).max() < 0.03
    assert out.body_detail is None
    assert out.cloth_detail.shape == (2, len(out.cloth_verts), 3)
    assert np.abs(out.cloth_detail - detail_field(out.cloth_verts)).max() < 0.001
    # Each part's faces stay among its own vertices.
    left = out.cloth_verts[:, 0] > 0
    assert (left[out.cloth_faces].all(axis=1) | ~left[out.cloth_faces].any(axis=1)).all()
    assert out.bone_transforms is result.bone_transforms and out.path == result.path


def test_zero_keeps_the_result():
    result = make_result()
    assert decimate_result(result, 0) is result


@pytest.mark.parametrize("triangles", [-1, 3])
def test_a_target_under_four_triangles_is_refused(triangles):
    with pytest.raises(InputError, match=f"triangles {triangles}: .*at least 4"):
        decimate_result(make_result(), triangles)


def test_folded_duplicate_faces_are_dropped_as_blender_would_lose_their_uvs():
    from d3human_addon.core.geometry.decimate import _without_duplicate_faces

    verts = np.arange(18, dtype=float).reshape(6, 3)
    faces = np.array([[0, 1, 2], [2, 1, 0],            # back to back: both go
                      [1, 3, 2], [3, 2, 1],            # the same face twice: one stays
                      [2, 3, 4]])                      # vertex 5 is used by none
    kept_verts, kept_faces = _without_duplicate_faces(verts, faces)
    assert kept_verts.tolist() == verts[1:5].tolist()
    assert (kept_verts[kept_faces]).tolist() == verts[[[1, 3, 2], [2, 3, 4]]].tolist()
