"""Per-frame detail as shape keys (a Basis, one key per frame) instead of a Mesh Cache:
the built scene reproduces it, and glTF and FBX exports keep it."""

import bpy
import numpy as np
import pytest

from d3human_addon.core.io.atomic import save_npz
from d3human_addon.core.io.result import load_result
from d3human_addon.scene import export, objects
from d3human_addon.scene.build import build_scene, reconstruction_parts
from d3human_addon.scene.build_job import SHAPE_KEY_MAX_FRAMES, use_shape_keys
from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_build import lbs
from tests.blender.test_scene_rig import evaluated_world_verts

FRAMES = 3


@pytest.fixture(scope="module")
def detailed(tmp_path_factory):
    """A ground-truth result with per-frame detail on the body and the garment: frame k's
    lifts every vertex by (k + 1) cm plus a little noise."""
    result = make_gt_result(tmp_path_factory.mktemp("keys"), FRAMES)
    rng = np.random.default_rng(3)
    lift = np.zeros(3)
    lift[2] = 0.01

    def offsets(count):
        noise = rng.normal(scale=0.002, size=(FRAMES, count, 3))
        return (noise + (np.arange(FRAMES) + 1)[:, None, None] * lift).astype(np.float32)

    save_npz(result.path / "detail.npz", body_offsets=offsets(len(result.body_verts)),
             cloth_offsets=offsets(len(result.cloth_verts)))
    return load_result(result.path)


def garment_detail(result, obj):
    """The detail of one garment piece, matched to the cloth template by position."""
    from scipy.spatial import cKDTree

    from d3human_addon.scene.armature import rest_shift

    rest = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", rest)
    rest = rest.reshape(-1, 3) - rest_shift(obj.parent)  # canonical: the rest is on the floor
    _, index = cKDTree(result.cloth_verts).query(rest)
    return rest, index


def test_the_default_is_shape_keys_up_to_the_limit():
    assert use_shape_keys(1) and use_shape_keys(SHAPE_KEY_MAX_FRAMES)
    assert not use_shape_keys(SHAPE_KEY_MAX_FRAMES + 1)


def test_shape_keys_reproduce_the_detail_without_a_mesh_cache(clean_scene, detailed,
                                                              tmp_path):
    built = build_scene(detailed, name="keys", cache_dir=str(tmp_path), texture_size=0)
    result = detailed
    for obj in [built.body, *built.garments]:
        # One path per object: shape keys, no Mesh Cache (they would add the detail twice).
        assert [m.type for m in obj.modifiers] == ['ARMATURE'], obj.name
        names = [b.name for b in obj.data.shape_keys.key_blocks]
        assert names == ["Basis"] + [f"detail_{k:04d}" for k in range(FRAMES)], obj.name
    assert not list(tmp_path.glob("*.pc2"))
    for frame in range(FRAMES):
        clean_scene.frame_set(frame)
        values = [b.value for b in built.body.data.shape_keys.key_blocks[1:]]
        assert values == [1.0 if k == frame else 0.0 for k in range(FRAMES)], frame
        expected = lbs(result.body_verts + result.body_detail[frame], result.body_weights,
                       result.bone_transforms[frame])
        assert np.abs(evaluated_world_verts(built.body) - expected).max() < 1e-4, frame
        for garment in built.garments:
            rest, index = garment_detail(result, garment)
            expected = lbs(rest + result.cloth_detail[frame][index],
                           result.cloth_weights[index], result.bone_transforms[frame])
            assert np.abs(evaluated_world_verts(garment) - expected).max() < 1e-4, frame


def test_a_mesh_cache_build_has_no_shape_keys(clean_scene, detailed, tmp_path):
    built = build_scene(detailed, name="cache", cache_dir=str(tmp_path), texture_size=0,
                        shape_keys=False)
    for obj in [built.body, *built.garments]:
        assert obj.data.shape_keys is None, obj.name
        assert [m.type for m in obj.modifiers] == ['MESH_CACHE', 'ARMATURE'], obj.name
    assert sorted(p.name for p in tmp_path.glob("*.pc2")) == sorted(
        f"{o.name}.pc2" for o in [built.body, *built.garments])


def test_removing_the_detail_keeps_other_shape_keys(clean_scene, detailed, tmp_path):
    built = build_scene(detailed, name="rm", cache_dir=str(tmp_path), texture_size=0)
    body, garment = built.body, built.garments[0]
    body.shape_key_add(name="smile", from_mix=False)
    assert objects.remove_detail(body) and objects.remove_detail(garment)
    assert [b.name for b in body.data.shape_keys.key_blocks] == ["Basis", "smile"]
    assert garment.data.shape_keys is None
    assert bpy.data.actions[f"{garment.name}_detail"].users == 0
    assert not objects.remove_detail(garment)


def imported_meshes(path, importer):
    before = set(bpy.data.objects)
    importer(filepath=str(path))
    return [o for o in bpy.data.objects if o not in before and o.type == 'MESH'
            and any(m.type == 'ARMATURE' for m in o.modifiers)]


def test_gltf_and_fbx_keep_the_detail_animated_with_the_motion(clean_scene, detailed,
                                                                 tmp_path):
    built = build_scene(detailed, name="glb", cache_dir=str(tmp_path), texture_size=0)
    parts = reconstruction_parts(built.collection)
    export.export_reconstruction(parts, "glb", str(tmp_path / "avatar.glb"))
    export.export_reconstruction(parts, "fbx", str(tmp_path / "avatar.fbx"))
    result = detailed
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    for path, importer in ((tmp_path / "avatar.glb", bpy.ops.import_scene.gltf),
                           (tmp_path / "avatar.fbx", bpy.ops.import_scene.fbx)):
        body = max(imported_meshes(path, importer), key=lambda o: len(o.data.vertices))
        keys = body.data.shape_keys
        assert keys is not None and len(keys.key_blocks) == FRAMES + 1, path.name
        # Well after the end every format holds its last frame: motion and detail of it.
        bpy.context.scene.frame_set(FRAMES + 10)
        posed = evaluated_world_verts(body)
        last = FRAMES - 1
        with_detail = lbs(result.body_verts + result.body_detail[last],
                          result.body_weights, result.bone_transforms[last])
        without = lbs(result.body_verts, result.body_weights, result.bone_transforms[last])
        from scipy.spatial import cKDTree

        near, _ = cKDTree(with_detail).query(posed)
        far, _ = cKDTree(without).query(posed)
        # The detail's noise alone is 2 mm: only the detailed surface is this close.
        assert np.median(near) < 2e-4 and np.median(far) > 5e-3, path.name
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    # One glTF animation drives the bones and the morph target weights together.
    (animation,) = gltf_json(tmp_path / "avatar.glb")["animations"]
    paths = {channel["target"]["path"] for channel in animation["channels"]}
    assert {"rotation", "weights"} <= paths, paths


def gltf_json(path):
    import json
    import struct

    data = path.read_bytes()
    (length,) = struct.unpack("<I", data[12:16])
    return json.loads(data[20:20 + length])
