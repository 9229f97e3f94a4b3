"""Garment swap between two reconstructions of different people."""

import os
import shutil

import bpy
import numpy as np
import pytest

from d3human_addon.core.geometry.sdf import MeshSDF
from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_rig import evaluated_world_verts


@pytest.fixture(scope="module")
def people(tmp_path_factory):
    """Results a and b (ground truth of two tiny synthetic people), built once."""
    root = tmp_path_factory.mktemp("swap")
    return (make_gt_result(root / "a", 3, "gender=0.1,weight=0.3,height=0.6,age=0.67"),
            make_gt_result(root / "b", 3, "gender=0.9,weight=0.8,height=0.4,age=0.67"))


def build_b(b):
    bpy.context.scene.d3human.result_dir = str(b.path)
    bpy.context.scene.d3human.texture_size = "0"
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}


def snapshot(folder):
    return sorted((str(p), p.stat().st_size) for p in folder.rglob("*"))


def texture_images(obj):
    return [n.image for n in obj.active_material.node_tree.nodes if n.type == 'TEX_IMAGE']


def test_swapped_garment_fits_body_b_at_rest_and_in_motion(addon_module, clean_scene, people):
    a, b = people
    build_b(b)
    assert bpy.ops.d3human.swap_garment(source=str(a.path)) == {'FINISHED'}
    swapped = bpy.context.view_layer.objects.active
    rig = next(o for o in bpy.data.objects if o.get("d3human_role") == "armature")
    body = next(o for o in bpy.data.objects if o.get("d3human_role") == "body")
    assert swapped.parent == rig
    assert [m.type for m in swapped.modifiers] == ['ARMATURE']
    assert swapped.modifiers[0].object == rig
    assert len(swapped.data.vertices) == len(a.cloth_verts)

    rest = np.empty(len(swapped.data.vertices) * 3)
    swapped.data.vertices.foreach_get("co", rest)
    from d3human_addon.scene.armature import rest_shift

    rest = rest.reshape(-1, 3) - rest_shift(rig)  # the rest pose stands on the floor
    assert MeshSDF(b.body_verts, b.body_faces)(rest).min() > -0.002
    for frame in range(3):
        bpy.context.scene.frame_set(frame)
        posed_body = evaluated_world_verts(body)
        posed_cloth = evaluated_world_verts(swapped)
        sdf = MeshSDF(posed_body, b.body_faces)(posed_cloth)
        assert sdf.min() > -0.002, frame


def test_swapped_garment_keeps_its_uvs_and_texture(addon_module, saved_blend, people):
    a, b = people
    build_b(b)
    before = [snapshot(r.path) for r in people]
    bpy.context.scene.d3human.texture_size = "256"
    assert bpy.ops.d3human.swap_garment(source=str(a.path)) == {'FINISHED'}
    swapped = bpy.context.view_layer.objects.active
    assert len(swapped.data.uv_layers) == 1
    uvs = np.empty(len(swapped.data.loops) * 2)
    swapped.data.uv_layers[0].data.foreach_get("uv", uvs)
    assert 0 <= uvs.min() and uvs.max() <= 1 and np.ptp(uvs) > 0.5
    (image,) = texture_images(swapped)
    collection = swapped.users_collection[0]
    assert image.filepath == f"//scene_d3human/{collection.name}/{swapped.name}_albedo.png"
    assert os.path.isfile(bpy.path.abspath(image.filepath))
    pixels = np.empty(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_get(pixels)
    rgb = pixels.reshape(-1, 4)[:, :3]
    assert tuple(image.size) == (256, 256) and rgb.std(axis=0).max() > 0.02
    assert [snapshot(r.path) for r in people] == before  # the result folders are only read


def test_a_garment_without_its_sequence_keeps_a_flat_material(addon_module, clean_scene,
                                                              people, tmp_path, capfd):
    a, b = people
    # A copy of a's result where its relative sequence path leads nowhere.
    moved = tmp_path / "moved" / "result"
    shutil.copytree(a.path, moved)
    build_b(b)
    bpy.context.scene.d3human.texture_size = "256"
    capfd.readouterr()
    assert bpy.ops.d3human.swap_garment(source=str(moved)) == {'FINISHED'}
    swapped = bpy.context.view_layer.objects.active
    assert len(swapped.data.uv_layers) == 0 and not texture_images(swapped)
    assert swapped.active_material.name.startswith("d3human_cloth")
    out = capfd.readouterr()
    assert "flat material" in out.out + out.err and str(moved) in out.out + out.err


def test_a_swapped_garment_texture_is_never_written_into_a_result_folder(people):
    from d3human_addon.scene.build import swapped_garment_texture

    a, b = people
    before = [snapshot(r.path) for r in people]
    for inside in (a.path / "textures", b.path):
        loop_uvs, png = swapped_garment_texture(a, 32, str(inside), "swap", read_only=(b.path,))
        assert os.path.isfile(png) and os.path.basename(png) == "swap_albedo.png"
        assert not any(os.path.commonpath([png, str(r.path)]) == str(r.path) for r in people)
        assert loop_uvs.shape == (3 * len(a.cloth_faces), 2)
        shutil.rmtree(os.path.dirname(png))
    assert [snapshot(r.path) for r in people] == before


def test_a_swapped_garment_texture_needs_a_size_and_the_source_sequence(people, tmp_path):
    from d3human_addon.scene.build import swapped_garment_texture

    a, _ = people
    assert swapped_garment_texture(a, 0, str(tmp_path / "none"), "swap") is None
    assert not (tmp_path / "none").exists()


def test_a_folder_on_another_drive_is_not_inside_a_result(monkeypatch, tmp_path):
    from d3human_addon.scene import build

    assert build._inside(str(tmp_path / "result" / "textures"), str(tmp_path / "result"))
    assert not build._inside(str(tmp_path / "results"), str(tmp_path / "result"))

    def other_drives(paths):
        raise ValueError("Paths don't have the same drive")

    monkeypatch.setattr(build.os.path, "commonpath", other_drives)
    assert not build._inside("D:\\cache\\textures", "C:\\shots\\result")


def test_an_unsaved_blend_keeps_the_swapped_texture_under_the_cache_folder(
        addon_module, clean_scene, people, tmp_path):
    a, b = people
    if bpy.data.filepath:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    prefs = bpy.context.preferences.addons[addon_module].preferences
    prefs.cache_dir = str(tmp_path / "cache")
    try:
        build_b(b)
        bpy.context.scene.d3human.texture_size = "256"
        assert bpy.ops.d3human.swap_garment(source=str(a.path)) == {'FINISHED'}
    finally:
        prefs.cache_dir = ""
    (image,) = texture_images(bpy.context.view_layer.objects.active)
    assert image.filepath.startswith(str(tmp_path / "cache" / "unsaved_builds" / ""))
    assert os.path.isfile(image.filepath)
