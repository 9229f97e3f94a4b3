"""Garment swap between two reconstructions of different people."""

import bpy
import numpy as np

from d3human_addon.core.geometry.sdf import MeshSDF
from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_rig import evaluated_world_verts


def test_swapped_garment_fits_body_b_at_rest_and_in_motion(addon_module, clean_scene,
                                                           tmp_path):
    a = make_gt_result(tmp_path / "a", 3, "gender=0.1,weight=0.3,height=0.6,age=0.67")
    b = make_gt_result(tmp_path / "b", 3, "gender=0.9,weight=0.8,height=0.4,age=0.67")
    bpy.context.scene.d3human.result_dir = str(b.path)
    bpy.context.scene.d3human.texture_size = "0"
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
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
    assert MeshSDF(b.body_verts, b.body_faces)(rest.reshape(-1, 3)).min() > -0.002
    for frame in range(3):
        bpy.context.scene.frame_set(frame)
        posed_body = evaluated_world_verts(body)
        posed_cloth = evaluated_world_verts(swapped)
        sdf = MeshSDF(posed_body, b.body_faces)(posed_cloth)
        assert sdf.min() > -0.002, frame
