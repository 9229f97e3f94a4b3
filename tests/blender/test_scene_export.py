"""A rigged, textured, animated avatar survives export and re-import."""

import bpy
import numpy as np

from d3human_addon.scene import armature, export, materials, objects
from tests.blender.test_scene_cloth import tube, turning_motion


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
