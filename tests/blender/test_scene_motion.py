"""Apply motion: from a BVH written here, and from another person's motion.npz."""

import bpy
import numpy as np

from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_rig import evaluated_world_verts

CHANNELS = "CHANNELS 3 Zrotation Xrotation Yrotation"


def joint(name, offset, children, end=None):
    # Blender's reader is line based: braces and OFFSET each on their own line.
    inner = "\n".join(children) if children else f"End Site\n{{\nOFFSET {end}\n}}"
    return f"JOINT {name}\n{{\nOFFSET {offset}\n{CHANNELS}\n{inner}\n}}"


def arm(side, sign):
    hand = joint(f"{side}Hand", f"{sign * 25} 0 0", [], end=f"{sign * 10} 0 0")
    fore = joint(f"{side}ForeArm", f"{sign * 28} 0 0", [hand])
    return joint(f"{side}Arm", f"{sign * 15} 35 0", [fore])


def leg(side, sign):
    foot = joint(f"{side}Foot", "0 -40 0", [], end="0 -5 12")
    shin = joint(f"{side}Leg", "0 -42 0", [foot])
    return joint(f"{side}UpLeg", f"{sign * 9} 0 0", [shin])


def write_bvh(path):
    """A T-posed CMU-named skeleton (cm, Y up, facing +Z): rest; elbow bent 90 degrees;
    then the hips moved 20 cm to the performer's left."""
    head = joint("Head", "0 10 0", [], end="0 15 0")
    neck = joint("Neck", "0 40 0", [head])
    spine = joint("Spine", "0 10 0", [neck, arm("Left", 1), arm("Right", -1)])
    hierarchy = (f"HIERARCHY\nROOT Hips\n{{\nOFFSET 0 95 0\nCHANNELS 6 Xposition Yposition "
                 f"Zposition Zrotation Xrotation Yrotation\n{spine}\n{leg('Left', 1)}\n"
                 f"{leg('Right', -1)}\n}}\n")
    # channel order: Hips 6, Spine, Neck, Head, LArm, LFore, LHand, RArm, RFore, RHand,
    # LUpLeg, LLeg, LFoot, RUpLeg, RLeg, RFoot (3 each)
    rest = np.zeros(6 + 15 * 3)
    bent = rest.copy()
    bent[6 + 4 * 3 + 2] = 90.0  # LeftForeArm Yrotation
    moved = bent.copy()
    moved[0] = 20.0
    frames = "\n".join(" ".join(f"{v:g}" for v in f) for f in (rest, bent, moved))
    path.write_text(hierarchy + f"MOTION\nFrames: 3\nFrame Time: 0.0333333\n{frames}\n")


def pose_heads(rig, names):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = rig.evaluated_get(depsgraph)
    world = np.array(evaluated.matrix_world)
    return {n: (world @ np.append(np.array(evaluated.pose.bones[n].head), 1))[:3]
            for n in names}


def angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b),
                                        -1, 1)))


def test_bvh_motion_drives_the_reconstruction(addon_module, clean_scene, tmp_path):
    result = make_gt_result(tmp_path / "b", 2)
    bpy.context.scene.d3human.result_dir = str(result.path)
    bpy.context.scene.d3human.texture_size = "0"
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    bvh = tmp_path / "walk.bvh"
    write_bvh(bvh)
    assert bpy.ops.d3human.apply_motion(filepath=str(bvh)) == {'FINISHED'}
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (0, 2)
    rig = next(o for o in bpy.data.objects if o.get("d3human_role") == "armature")
    names = ["root", "upperarm01.L", "lowerarm01.L", "wrist.L", "upperleg01.L",
             "upperleg01.R"]
    heads = []
    for frame in range(3):
        scene.frame_set(frame)
        heads.append(pose_heads(rig, names))
    upper = heads[0]["lowerarm01.L"] - heads[0]["upperarm01.L"]
    left = heads[0]["upperleg01.L"] - heads[0]["upperleg01.R"]
    # T-pose: the left arm is horizontal, pointing to the body's left.
    assert abs(upper[2]) < 0.1 * np.linalg.norm(upper)
    assert angle(upper, left) < 15
    bend = angle(heads[1]["lowerarm01.L"] - heads[1]["upperarm01.L"],
                 heads[1]["wrist.L"] - heads[1]["lowerarm01.L"])
    assert abs(bend - 90) < 12
    shift = heads[2]["root"] - heads[1]["root"]
    assert 0.1 < np.linalg.norm(shift) < 0.3 and angle(shift, left) < 10
    assert all(m.type != 'MESH_CACHE' for o in bpy.data.objects if o.type == 'MESH'
               for m in o.modifiers)


def test_motion_of_another_person_is_skinned_exactly(addon_module, clean_scene, tmp_path):
    import torch

    from d3human_addon.core.body import load_body_model, load_motion

    a = make_gt_result(tmp_path / "a", 3, "gender=0.9,weight=0.8,age=0.67")
    b = make_gt_result(tmp_path / "b", 2, "gender=0.1,weight=0.3,age=0.67")
    bpy.context.scene.d3human.result_dir = str(b.path)
    bpy.context.scene.d3human.texture_size = "0"
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    assert bpy.ops.d3human.apply_motion(filepath=str(a.path)) == {'FINISHED'}
    body_model = load_body_model("anny")
    pose = body_model.params_from_motion(load_motion(a.path / "motion.npz"))["pose"]
    with torch.no_grad():
        out = body_model.forward(torch.from_numpy(b.shape), pose)
    body = next(o for o in bpy.data.objects if o.get("d3human_role") == "body")
    for frame in range(3):
        bpy.context.scene.frame_set(frame)
        assert np.abs(evaluated_world_verts(body) - out.verts[frame].numpy()).max() < 1e-3
