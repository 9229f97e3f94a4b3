"""A rigged, textured, animated avatar survives export and re-import, from the scene
functions, the operator's menu and `d3human export` alike."""

import bpy
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.export_formats import EXPORT_FORMATS
from d3human_addon.core.io.ply import read_mesh
from d3human_addon.scene import armature, export, materials, objects
from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_cloth import tube, turning_motion
from tests.blender.test_scene_rig import evaluated_world_verts

FRAMES = 3
# Blender's importers, to read each format back (a new format needs one here).
IMPORTERS = {"glb": lambda path: bpy.ops.import_scene.gltf(filepath=path),
             "fbx": lambda path: bpy.ops.import_scene.fbx(filepath=path),
             "abc": lambda path: bpy.ops.wm.alembic_import(filepath=path)}


def build_avatar(tmp_path, frames=5):
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 0, frames - 1
    collection = objects.ensure_collection("avatar")
    names, parents = ["root", "upper"], np.array([-1, 0])
    joints = np.array([[0, 0, 0.0], [0, 0, 0.5]])
    rig = armature.build_armature("rig", names, parents, joints, collection)
    motion = np.repeat(turning_motion(frames), 2, axis=1)
    armature.animate_armature(rig, names, parents, motion)
    verts, faces = tube(0.15, 0.0, 1.0, segments=16, rings=6, capped=True)
    body = objects.mesh_object("body", verts, faces, collection)
    upper = np.clip(verts[:, 2:3] * 2 - 0.5, 0, 1)
    objects.set_vertex_groups(body, names, np.hstack([1 - upper, upper]))
    armature.bind_to_armature(body, rig)
    image = bpy.data.images.new("albedo", 8, 8)
    image.pixels.foreach_set(np.random.default_rng(0).random(8 * 8 * 4).astype(np.float32))
    image.filepath_raw = str(tmp_path / "albedo.png")
    image.file_format = 'PNG'
    image.save()
    uv = np.random.default_rng(1).random((len(faces) * 3, 2))
    materials.set_uvs(body, uv)
    materials.assign_material(body, materials.image_material("skin",
                                                             str(tmp_path / "albedo.png")))
    return rig, body


def test_glb_and_fbx_round_trip(clean_scene, tmp_path):
    rig, body = build_avatar(tmp_path)
    glb, fbx = str(tmp_path / "avatar.glb"), str(tmp_path / "avatar.fbx")
    export.export_glb(glb, [rig, body])
    export.export_fbx(fbx, [rig, body])

    for path, importer in ((glb, bpy.ops.import_scene.gltf), (fbx, bpy.ops.import_scene.fbx)):
        before = set(bpy.data.objects)
        images_before = set(bpy.data.images)
        importer(filepath=path)
        new = [obj for obj in bpy.data.objects if obj not in before]
        rigs = [obj for obj in new if obj.type == 'ARMATURE']
        # (the glTF importer also adds a display shape for bones: skip unskinned meshes)
        meshes = [obj for obj in new if obj.type == 'MESH'
                  and any(m.type == 'ARMATURE' for m in obj.modifiers)]
        assert len(rigs) == 1 and len(meshes) == 1, path
        assert {b.name for b in rigs[0].data.bones} >= {"root", "upper"}, path
        assert len(meshes[0].data.vertices) >= len(body.data.vertices), path
        action = rigs[0].animation_data.action
        assert action is not None and action.frame_range[1] - action.frame_range[0] >= 4
        if path == glb:
            new_images = [img for img in bpy.data.images if img not in images_before]
            assert new_images and new_images[0].size[0] == 8, "texture travels in the .glb"


def test_alembic_export_writes_a_file(clean_scene, tmp_path):
    rig, body = build_avatar(tmp_path)
    path = tmp_path / "baked.abc"
    export.export_alembic(str(path), [body], 0, 4)
    assert path.exists() and path.stat().st_size > 1000


def test_export_menu_and_writers_are_the_format_table(addon_module):
    items = bpy.ops.d3human.export.get_rna_type().properties["format"].enum_items
    assert [(i.identifier, i.name, i.description) for i in items] == \
        [(f.name.upper(), f.label, f.description) for f in EXPORT_FORMATS.values()]
    assert set(export.WRITERS) == set(EXPORT_FORMATS) == set(IMPORTERS)


@pytest.fixture(scope="module")
def tiny_result(tmp_path_factory):
    return make_gt_result(tmp_path_factory.mktemp("export"), FRAMES)


@pytest.mark.parametrize("name", EXPORT_FORMATS)
def test_export_command_writes_each_format(tiny_result, tmp_path, name):
    fmt = EXPORT_FORMATS[name]
    out = tmp_path / f"avatar{fmt.extension}"
    assert cli.main(["export", str(tiny_result.path), "--format", name, "--out", str(out),
                     "--texture-size", "0"]) == 0
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no temporary file left

    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    IMPORTERS[name](str(out))
    # (deformed by the file's rig or cache: the glTF importer adds a bone display shape)
    meshes = [o for o in bpy.data.objects if o.type == 'MESH' and o.modifiers]
    rigs = [o for o in bpy.data.objects if o.type == 'ARMATURE']
    assert len(meshes) == 3, [o.name for o in meshes]  # the body, the shirt, the shorts
    if fmt.baked:
        assert not rigs
        assert sorted(len(o.data.vertices) for o in meshes) == sorted(
            [len(tiny_result.body_verts), *garment_sizes(tiny_result)])
    else:
        assert len(rigs) == 1 and {b.name for b in rigs[0].data.bones} >= set(
            tiny_result.bone_names)
    # The last frame, posed by the file's own rig or cache, is the ground-truth body.
    # Importers disagree on where frame 0 lands (FBX puts it at 1), so look well after the
    # end, where every format holds its last frame.
    bpy.context.scene.frame_set(FRAMES + 10)
    gt_body, _ = read_mesh(tiny_result.path / "frames" / f"body_{FRAMES - 1:06d}.ply")
    body = max(meshes, key=lambda o: len(o.data.vertices))
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(gt_body).query(evaluated_world_verts(body))
    # glTF keeps the 4 largest bone influences of a vertex: a few millimetres at most.
    assert np.median(distance) < 1e-4 and distance.max() < 5e-3, name


def garment_sizes(result):
    from d3human_addon.scene.build import garment_components

    return [len(np.unique(result.cloth_faces[piece]))
            for piece in garment_components(result.cloth_faces)]
