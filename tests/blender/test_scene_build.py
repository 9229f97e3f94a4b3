"""The scene built from a result folder made of synthetic ground truth reproduces it."""

import bpy
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.core.io.result import load_result
from d3human_addon.scene import objects
from d3human_addon.scene.build import build_scene
from tests.blender.conftest import make_detailed_gt_result

FRAMES = 3


@pytest.fixture(scope="module")
def gt_result(tmp_path_factory):
    return make_detailed_gt_result(tmp_path_factory.mktemp("build"), FRAMES)


def lbs(points, weights, T):
    blended = np.einsum("pj,jrc->prc", weights, T)
    return np.einsum("prc,pc->pr", blended[:, :3, :3], points) + blended[:, :3, 3]


def world_verts(obj):
    from tests.blender.test_scene_rig import evaluated_world_verts

    return evaluated_world_verts(obj)


def test_built_scene_matches_the_result_folder(clean_scene, gt_result, tmp_path):
    built = build_scene(gt_result, name="gt", cache_dir=str(tmp_path), texture_size=256,
                        shape_keys=False)
    result = gt_result
    scene = clean_scene
    assert (scene.frame_start, scene.frame_end) == (0, FRAMES - 1)
    assert len(built.body.data.vertices) == len(result.body_verts)
    assert sum(len(g.data.vertices) for g in built.garments) == len(result.cloth_verts)
    assert len(built.garments) == 2  # shirt and shorts are separate pieces
    assert [m.type for m in built.body.modifiers] == ['MESH_CACHE', 'ARMATURE']
    assert all([m.type for m in g.modifiers] == ['ARMATURE'] for g in built.garments)
    assert all(g.parent == built.armature for g in [built.body, *built.garments])

    weights = objects.read_vertex_groups(built.body, result.bone_names)
    pruned = np.where(result.body_weights >= 1e-3, result.body_weights, 0)
    assert np.abs(weights - pruned).max() < 1e-4

    channelbag = built.armature.animation_data.action.layers[0].strips[0].channelbag(
        built.armature.animation_data.action_slot)
    assert all(len(c.keyframe_points) == FRAMES for c in channelbag.fcurves)
    assert len(channelbag.fcurves) >= 7 * len(result.bone_names)

    gt_frames = result.path / "frames"
    for frame in range(FRAMES):
        scene.frame_set(frame)
        gt_body, _ = read_mesh(gt_frames / f"body_{frame:06d}.ply")
        expected = lbs(result.body_verts + result.body_detail[frame], result.body_weights,
                       result.bone_transforms[frame])
        # The detail-free ground truth confirms the motion, the LBS twin the detail cache.
        assert np.abs(lbs(result.body_verts, result.body_weights,
                          result.bone_transforms[frame]) - gt_body).max() < 1e-3
        assert np.abs(world_verts(built.body) - expected).max() < 1e-3, frame
        posed_cloth = np.concatenate([world_verts(g) for g in built.garments])
        gt_cloth, _ = read_mesh(gt_frames / f"cloth_{frame:06d}.ply")
        # Ground-truth cloth was pushed out of the body where skinning let it sink in;
        # nearly every vertex is still exactly skinned.
        from scipy.spatial import cKDTree

        distance, _ = cKDTree(gt_cloth).query(posed_cloth)
        assert np.mean(distance < 1e-3) > 0.95, frame

    assert built.camera is not None and scene.camera == built.camera
    assert scene.render.resolution_x == result.width

    # Albedo baked from the input frames into image textures on UVs (not vertex colours).
    for obj in [built.body, *built.garments]:
        assert obj.data.uv_layers, obj.name
        texture = next(n for n in obj.active_material.node_tree.nodes
                       if n.type == 'TEX_IMAGE')
        assert texture.image.size[0] == 256
    cloth_png = tmp_path / "gt_cloth_albedo.png"
    import cv2

    image = cv2.imread(str(cloth_png))[..., ::-1]
    assert image.std() > 5  # the striped garment texture came through, not a flat fill


def test_build_blend_command_writes_a_blend_and_preview(gt_result, tmp_path):
    out, preview = tmp_path / "scene.blend", tmp_path / "preview.png"
    assert cli.main(["build-blend", str(gt_result.path), "--out", str(out), "--preview",
                     str(preview), "--texture-size", "128"]) == 0
    assert out.stat().st_size > 100_000 and preview.stat().st_size > 1000
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
    # Textures and caches beside the .blend, under the collection's name.
    assert (tmp_path / "scene_d3human" / "reconstruction" /
            "reconstruction_body_albedo.png").exists()


def test_operators_build_prepare_cloth_and_export(addon_module, clean_scene, gt_result,
                                                  tmp_path):
    settings = bpy.context.scene.d3human
    settings.result_dir = str(gt_result.path)
    settings.texture_size = "256"
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    assert bpy.ops.d3human.prepare_cloth(preset="shirt") == {'FINISHED'}
    garments = [o for o in bpy.data.objects if o.get("d3human_role") == "garment"]
    assert garments and all(g.modifiers[-1].type == 'CLOTH' for g in garments)
    body = next(o for o in bpy.data.objects if o.get("d3human_role") == "body")
    assert body.modifiers[-1].type == 'COLLISION'
    assert bpy.ops.d3human.export(filepath=str(tmp_path / "avatar.glb"),
                                  format="GLB") == {'FINISHED'}
    assert (tmp_path / "avatar.glb").stat().st_size > 100_000
    images_before = set(bpy.data.images)
    bpy.ops.import_scene.gltf(filepath=str(tmp_path / "avatar.glb"))
    new_images = [i for i in bpy.data.images if i not in images_before]
    assert len(new_images) >= 2  # body and garment textures travel inside the .glb


def test_a_result_moved_with_its_sequence_builds_from_another_folder(clean_scene, gt_result,
                                                                     tmp_path, monkeypatch):
    """The pair copied elsewhere, then run from an unrelated working folder: the sequence
    is found beside the result (camera and media come along)."""
    import shutil

    moved = tmp_path / "moved"
    shutil.copytree(gt_result.path.parent, moved)
    monkeypatch.chdir(tmp_path)
    result = load_result(moved / gt_result.path.name)
    assert result.sequence == (moved / "seq").resolve()
    built = build_scene(result, name="moved", cache_dir=str(tmp_path / "cache"),
                        texture_size=64)
    assert built.camera is not None and clean_scene.render.resolution_x == result.width
    assert len(built.body.data.vertices) == len(result.body_verts)


def test_a_failed_rigify_build_leaves_no_half_built_collection(clean_scene, gt_result,
                                                               tmp_path, monkeypatch):
    from d3human_addon.scene import build

    def failing(deform, *args):
        """Stops as Rigify can: a meta-rig left in edit mode, widgets already made."""
        collection = deform.users_collection[0]
        name = collection.name
        metarig = bpy.data.objects.new(f"{name}_metarig",
                                       bpy.data.armatures.new(f"{name}_metarig"))
        collection.objects.link(metarig)
        widgets = bpy.data.collections.new(f"{name}_widgets")
        collection.children.link(widgets)
        widgets.objects.link(bpy.data.objects.new("WGT-hand", bpy.data.meshes.new("WGT")))
        bpy.context.view_layer.objects.active = metarig
        metarig.select_set(True)
        bpy.ops.object.mode_set(mode='EDIT')
        raise RuntimeError("Rigify generated no bone 'hand.L'")

    def data_names():
        return {kind: sorted(getattr(bpy.data, kind).keys())
                for kind in ("collections", "objects", "meshes", "armatures", "actions")}

    monkeypatch.setattr(build.rigging, "add_rigify_controls", failing)
    before = data_names()
    with pytest.raises(RuntimeError, match="generated no bone 'hand.L'"):
        build_scene(gt_result, name="half", cache_dir=str(tmp_path), texture_size=0,
                    with_camera=False, rig="rigify")
    assert data_names() == before
    assert bpy.context.object is None


def test_a_failed_build_leaves_no_cache_folder_of_its_own(clean_scene, gt_result, tmp_path,
                                                          monkeypatch):
    """A build that fails while preparing removes the cache folder it made beside the .blend
    (an existing one it was given is left alone)."""
    import os

    from d3human_addon.core.errors import InputError
    from d3human_addon.scene import build_job

    def failing(result, name, cache_dir, *args, **kwargs):
        """Fails as a bake can, after writing its first texture."""
        os.makedirs(cache_dir, exist_ok=True)
        with open(os.path.join(cache_dir, "body_albedo.png"), "wb") as fh:
            fh.write(b"partial")
        raise InputError("the bake failed")

    monkeypatch.setattr(build_job, "prepare_build", failing)
    blend = tmp_path / "shot.blend"
    with pytest.raises(InputError, match="bake failed"):
        build_scene(gt_result, name="fails", blend_path=str(blend), texture_size=0)
    assert not (tmp_path / "shot_d3human" / "fails").exists()
    given = tmp_path / "given"
    given.mkdir()
    (given / "kept.txt").write_text("x")
    with pytest.raises(InputError, match="bake failed"):
        build_scene(gt_result, name="fails", cache_dir=str(given), texture_size=0)
    assert (given / "kept.txt").is_file()
