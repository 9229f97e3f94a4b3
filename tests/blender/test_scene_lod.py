"""A game-weight build: Build Scene with a triangle target makes the body and each garment
with about that many triangles, skinned and textured on the decimated meshes, the per-frame
detail carried over as shape keys."""

import bpy
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.geometry.decimate import decimate_result
from d3human_addon.scene import objects
from d3human_addon.scene.build import build_scene
from tests.blender.conftest import make_detailed_gt_result

FRAMES = 2
TRIANGLES = 2000


@pytest.fixture(scope="module")
def gt_result(tmp_path_factory):
    return make_detailed_gt_result(tmp_path_factory.mktemp("lod"), FRAMES)


def test_a_triangle_target_builds_decimated_textured_meshes(clean_scene, gt_result,
                                                           tmp_path):
    built = build_scene(gt_result, name="lod", cache_dir=str(tmp_path), texture_size=128,
                        shape_keys=True, triangles=TRIANGLES)
    assert abs(len(built.body.data.polygons) - TRIANGLES) <= 0.05 * TRIANGLES
    assert built.garments
    garment_triangles = [len(g.data.polygons) for g in built.garments]
    assert max(garment_triangles) <= 1.05 * TRIANGLES
    assert sum(garment_triangles) < len(gt_result.cloth_faces)
    expected = decimate_result(gt_result, TRIANGLES)
    assert len(built.body.data.vertices) == len(expected.body_verts)
    weights = objects.read_vertex_groups(built.body, gt_result.bone_names)
    pruned = np.where(expected.body_weights >= 1e-3, expected.body_weights, 0)
    assert np.abs(weights - pruned).max() < 1e-4
    keys = built.body.data.shape_keys.key_blocks
    assert len(keys) == FRAMES + 1
    basis = np.array([v.co for v in keys[0].data])
    first = np.array([v.co for v in keys[1].data])
    assert np.abs((first - basis) - expected.body_detail[0]).max() < 1e-5
    for obj in [built.body, *built.garments]:
        assert obj.data.uv_layers, obj.name
        texture = next(n for n in obj.active_material.node_tree.nodes
                       if n.type == 'TEX_IMAGE')
        assert texture.image.size[0] == 128
    import cv2

    image = cv2.imread(str(tmp_path / "lod_cloth_albedo.png"))
    assert image.std() > 5  # baked from the frames onto the decimated garment


def test_the_operator_builds_at_the_panels_triangle_target(addon_module, clean_scene,
                                                           gt_result):
    settings = bpy.context.scene.d3human
    settings.result_dir = str(gt_result.path)
    settings.texture_size = "256"
    settings.triangles = TRIANGLES
    try:
        assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    finally:
        settings.triangles = 0
    body = next(o for o in bpy.data.objects if o.get("d3human_role") == "body")
    assert abs(len(body.data.polygons) - TRIANGLES) <= 0.05 * TRIANGLES
    assert any(n.type == 'TEX_IMAGE' for n in body.active_material.node_tree.nodes)


def test_build_blend_refuses_a_target_under_four_triangles(gt_result, tmp_path, capsys):
    out = tmp_path / "scene.blend"
    assert cli.main(["build-blend", str(gt_result.path), "--out", str(out),
                     "--triangles", "3"]) == 1
    assert "triangles 3: " in capsys.readouterr().err
    assert not out.exists()
