"""Apply motion: from a BVH written here (both root conventions, tilted rest thighs, other
joint names through the bone map), and from another person's motion.npz."""

import bpy
import numpy as np
import pytest

from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_rig import evaluated_world_verts

CHANNELS = "CHANNELS 3 Zrotation Xrotation Yrotation"
HIP = 95.0  # cm
DETAIL_DROP = 0.03  # m: frame 0's detail lowers the whole body by this much
SMPL_NAMES = {"Hips": "Pelvis", "Spine": "Spine1", "LeftArm": "L_Shoulder",
              "LeftForeArm": "L_Elbow", "LeftHand": "L_Wrist", "RightArm": "R_Shoulder",
              "RightForeArm": "R_Elbow", "RightHand": "R_Wrist", "LeftUpLeg": "L_Hip",
              "LeftLeg": "L_Knee", "LeftFoot": "L_Ankle", "RightUpLeg": "R_Hip",
              "RightLeg": "R_Knee", "RightFoot": "R_Ankle"}


def joint(name, offset, children, end=None):
    # Blender's reader is line based: braces and OFFSET each on their own line.
    inner = "\n".join(children) if children else f"End Site\n{{\nOFFSET {end}\n}}"
    return f"JOINT {name}\n{{\nOFFSET {offset}\n{CHANNELS}\n{inner}\n}}"


def write_bvh(path, root_offset=HIP, thigh_tilt=0.0, names=None):
    """A T-posed CMU-named skeleton (cm, Y up, facing +Z). The root's position channels
    hold the hip height (Blender reads them as absolute positions); its OFFSET is the hip
    height too (Mixamo-like) or 0 (CMU-like). The thighs are tilted outwards by
    `thigh_tilt` degrees at rest. Frames: rest; left elbow turned 90 degrees about the
    vertical; then the hips moved 20 cm to the performer's left. `names`: renamed joints."""
    n = (names or {}).get
    tilt = np.radians(thigh_tilt)

    def arm(side, sign):
        hand = joint(n(f"{side}Hand", f"{side}Hand"), f"{sign * 25} 0 0", [],
                     end=f"{sign * 10} 0 0")
        fore = joint(n(f"{side}ForeArm", f"{side}ForeArm"), f"{sign * 28} 0 0", [hand])
        return joint(n(f"{side}Arm", f"{side}Arm"), f"{sign * 15} 35 0", [fore])

    def leg(side, sign):
        foot = joint(n(f"{side}Foot", f"{side}Foot"), "0 -40 0", [], end="0 -5 12")
        shin = joint(n(f"{side}Leg", f"{side}Leg"),
                     f"{sign * 42 * np.sin(tilt):.5f} {-42 * np.cos(tilt):.5f} 0", [foot])
        return joint(n(f"{side}UpLeg", f"{side}UpLeg"), f"{sign * 9} 0 0", [shin])

    head = joint(n("Head", "Head"), "0 10 0", [], end="0 15 0")
    neck = joint(n("Neck", "Neck"), "0 40 0", [head])
    spine = joint(n("Spine", "Spine"), "0 10 0", [neck, arm("Left", 1), arm("Right", -1)])
    hierarchy = (f"HIERARCHY\nROOT {n('Hips', 'Hips')}\n{{\nOFFSET 0 {root_offset:g} 0\n"
                 f"CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
                 f"{spine}\n{leg('Left', 1)}\n{leg('Right', -1)}\n}}\n")
    # channel order: Hips 6, Spine, Neck, Head, LArm, LFore, LHand, RArm, RFore, RHand,
    # LUpLeg, LLeg, LFoot, RUpLeg, RLeg, RFoot (3 each)
    rest = np.zeros(6 + 15 * 3)
    rest[1] = HIP
    bent = rest.copy()
    bent[6 + 4 * 3 + 2] = 90.0  # LeftForeArm Yrotation
    moved = bent.copy()
    moved[0] = 20.0
    frames = "\n".join(" ".join(f"{v:g}" for v in f) for f in (rest, bent, moved))
    path.write_text(hierarchy + f"MOTION\nFrames: 3\nFrame Time: 0.0333333\n{frames}\n")
    return path


@pytest.fixture(scope="module")
def detailed_result(tmp_path_factory):
    """A result folder with per-frame detail: frame 0's lowers the body by DETAIL_DROP."""
    from d3human_addon.core.io.atomic import save_npz

    result = make_gt_result(tmp_path_factory.mktemp("motion") / "b", 2)
    body = np.zeros((result.frames, len(result.body_verts), 3), np.float32)
    body[0, :, 2] = -DETAIL_DROP
    save_npz(result.path / "detail.npz", body_offsets=body,
             cloth_offsets=np.zeros((result.frames, len(result.cloth_verts), 3), np.float32))
    return result.path


@pytest.fixture
def built(addon_module, clean_scene, detailed_result):
    """The detailed result built in an empty scene, with the default bone map."""
    settings = bpy.context.scene.d3human
    settings.bone_map.clear()
    settings.result_dir = str(detailed_result)
    settings.texture_size = "0"
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    yield next(o for o in bpy.data.objects if o.get("d3human_role") == "armature")
    settings.bone_map.clear()


def body():
    return next(o for o in bpy.data.objects if o.get("d3human_role") == "body")


def posed(rig, frame):
    """{bone: (canonical -> posed rotation (3, 3), posed head (3,))} at `frame`."""
    bpy.context.scene.frame_set(frame)
    evaluated = rig.evaluated_get(bpy.context.evaluated_depsgraph_get())
    out = {}
    for bone in rig.data.bones:
        pose = np.array(evaluated.pose.bones[bone.name].matrix)
        out[bone.name] = ((pose @ np.linalg.inv(np.array(bone.matrix_local)))[:3, :3],
                          pose[:3, 3])
    return out


def rest_heads(rig):
    return {b.name: np.array(b.head_local) for b in rig.data.bones}


def angle(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b),
                                        -1, 1)))


def rotation_angle(R):
    return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def datablock_counts():
    return {kind: len(getattr(bpy.data, kind)) for kind in ("objects", "actions", "armatures")}


@pytest.mark.parametrize("root_offset", [HIP, 0.0], ids=["offset-hip-height", "offset-zero"])
def test_bvh_stands_on_the_floor_from_its_rest_pose(built, tmp_path, root_offset):
    rig, scene = built, bpy.context.scene
    scene.frame_set(0)
    floor = evaluated_world_verts(body())[:, 2].min()
    root_before = posed(rig, 0)["root"][1]
    counts = datablock_counts()
    bvh = write_bvh(tmp_path / "walk.bvh", root_offset=root_offset, thigh_tilt=9.0)
    assert bpy.ops.d3human.apply_motion(filepath=str(bvh)) == {'FINISHED'}
    assert (scene.frame_start, scene.frame_end) == (0, 2)
    # Nothing of the imported rig is left: its object, armature and action are gone, and
    # the new action replaced the old one.
    assert datablock_counts() == counts
    assert all(m.type != 'MESH_CACHE' for o in bpy.data.objects if o.type == 'MESH'
               for m in o.modifiers)

    frames = [posed(rig, k) for k in range(3)]
    scene.frame_set(0)
    assert abs(evaluated_world_verts(body())[:, 2].min() - floor) < 1e-3
    assert np.allclose(frames[0]["root"][1][:2], root_before[:2], atol=1e-3)
    # The BVH's rest frame gives the body's rest pose (turned as a whole to the BVH's
    # facing): its thighs are not pulled onto the BVH's tilted ones, nor its arms into
    # the BVH's T-pose.
    heads = rest_heads(rig)
    facing = frames[0]["root"][0]
    for start, end in (("upperleg01.L", "lowerleg01.L"), ("upperleg01.R", "lowerleg01.R"),
                       ("upperarm01.L", "lowerarm01.L")):
        rest_dir = heads[end] - heads[start]
        assert angle(facing.T @ (frames[0][end][1] - frames[0][start][1]), rest_dir) < 1.0
    # The elbow turns by the BVH's 90 degrees about the vertical.
    turn = frames[1]["lowerarm01.L"][0] @ frames[0]["lowerarm01.L"][0].T
    assert abs(rotation_angle(turn) - 90) < 1.0
    axis = np.array([turn[2, 1] - turn[1, 2], turn[0, 2] - turn[2, 0], turn[1, 0] - turn[0, 1]])
    assert angle(abs(axis), [0, 0, 1]) < 1.0
    # The hips move 20 cm (scaled to this body's legs) to the body's left.
    shift = frames[2]["root"][1] - frames[1]["root"][1]
    left = frames[0]["upperleg01.L"][1] - frames[0]["upperleg01.R"][1]
    assert 0.15 < np.linalg.norm(shift) < 0.3 and angle(shift, left) < 5


def test_matching_rest_poses_lifts_the_arms_into_the_bvhs_t_pose(built, tmp_path):
    bvh = write_bvh(tmp_path / "walk.bvh")
    assert bpy.ops.d3human.apply_motion(filepath=str(bvh), match_rest=True) == {'FINISHED'}
    frame = posed(built, 0)
    upper = frame["lowerarm01.L"][1] - frame["upperarm01.L"][1]
    left = frame["upperleg01.L"][1] - frame["upperleg01.R"][1]
    assert abs(upper[2]) < 0.1 * np.linalg.norm(upper) and angle(upper, left) < 15


def test_removing_the_per_frame_detail_is_reported(built, tmp_path, capfd):
    from d3human_addon.core.io.result import load_result
    from d3human_addon.scene.build import reconstruction_parts
    from d3human_addon.scene.motion import apply_motion

    bvh = str(write_bvh(tmp_path / "walk.bvh"))
    parts = reconstruction_parts(built.users_collection[0])
    with_detail = sorted(o.name for o in [parts["body"], *parts["garments"]])
    assert bpy.ops.d3human.apply_motion(filepath=bvh) == {'FINISHED'}
    report = capfd.readouterr().out
    assert "per-frame detail removed from" in report, report
    assert "it belongs to the reconstructed motion" in report
    assert all(name in report for name in with_detail)
    # A second motion finds no cache left; the default map's joints this BVH lacks
    # drive nothing.
    applied = apply_motion(parts, load_result(bpy.context.scene.d3human.result_dir), bvh)
    assert (applied.frames, applied.detail_removed) == (3, [])
    assert sorted(applied.missing_joints) == ["LeftShoulder", "RightShoulder", "Spine1",
                                              "Spine2"]


def test_a_bone_map_read_from_the_bvh_drives_other_joint_names(built, tmp_path):
    settings = bpy.context.scene.d3human
    bvh = write_bvh(tmp_path / "smpl.bvh", thigh_tilt=9.0, names=SMPL_NAMES)
    counts = datablock_counts()
    # The default map wants CMU / Mixamo names: the error names the file and the joint.
    with pytest.raises(RuntimeError) as err:
        bpy.ops.d3human.apply_motion(filepath=str(bvh))
    assert str(bvh) in str(err.value) and "'Hips'" in str(err.value)
    assert datablock_counts() == counts
    assert bpy.ops.d3human.bone_map_from_bvh(filepath=str(bvh)) == {'FINISHED'}
    rows = {row.source: row.target for row in settings.bone_map}
    assert len(rows) == 16  # every joint listed, the unknown ones driving nothing
    assert (rows["Pelvis"], rows["L_Hip"], rows["L_Elbow"], rows["L_Wrist"],
            rows["Neck"]) == ("root", "upperleg01.L", "lowerarm01.L", "wrist.L", "neck01")
    assert bpy.ops.d3human.apply_motion(filepath=str(bvh)) == {'FINISHED'}
    assert datablock_counts() == counts
    frames = [posed(built, k) for k in range(2)]
    heads = rest_heads(built)
    facing = frames[0]["root"][0]
    thigh = frames[0]["lowerleg01.L"][1] - frames[0]["upperleg01.L"][1]
    assert angle(facing.T @ thigh, heads["lowerleg01.L"] - heads["upperleg01.L"]) < 1.0
    turn = frames[1]["lowerarm01.L"][0] @ frames[0]["lowerarm01.L"][0].T
    assert abs(rotation_angle(turn) - 90) < 1.0


def test_an_edited_bone_map_with_a_bone_the_body_lacks_is_refused(built, tmp_path):
    from d3human_addon.core.body.retarget import ANNY_BONE_MAP

    settings = bpy.context.scene.d3human
    assert bpy.ops.d3human.bone_map(action='DEFAULTS') == {'FINISHED'}
    rows = {row.source: row for row in settings.bone_map}
    assert {s: r.target for s, r in rows.items()} == ANNY_BONE_MAP
    rows["LeftHand"].target = "hand.L"
    bvh = write_bvh(tmp_path / "walk.bvh")
    counts = datablock_counts()
    with pytest.raises(RuntimeError) as err:
        bpy.ops.d3human.apply_motion(filepath=str(bvh))
    message = str(err.value)
    assert str(bvh) in message and "'LeftHand'" in message and "'hand.L'" in message
    assert datablock_counts() == counts
    # Without its hips row the map says which bone it no longer drives.
    settings.bone_map_index = next(k for k, r in enumerate(settings.bone_map)
                                   if r.source == "Hips")
    assert bpy.ops.d3human.bone_map(action='REMOVE') == {'FINISHED'}
    next(r for r in settings.bone_map if r.source == "LeftHand").target = "wrist.L"
    assert len(settings.bone_map) == 19
    with pytest.raises(RuntimeError, match="no joint to the body's 'root'"):
        bpy.ops.d3human.apply_motion(filepath=str(bvh))
    assert bpy.ops.d3human.bone_map(action='ADD') == {'FINISHED'}
    settings.bone_map[-1].source, settings.bone_map[-1].target = "Hips", "root"
    assert bpy.ops.d3human.apply_motion(filepath=str(bvh)) == {'FINISHED'}


def test_the_panel_shows_the_bone_map_under_apply_motion(built):
    from tests.blender.test_addon import LayoutRecorder

    settings, calls = bpy.context.scene.d3human, []
    panel = type("Panel", (), {"layout": LayoutRecorder(calls)})()
    bpy.types.D3HUMAN_PT_cloth_swap.draw(panel, bpy.context)
    assert ("label", "Default: CMU / Mixamo joint names") in calls
    assert ("operator", "d3human.bone_map_from_bvh") in calls
    assert bpy.ops.d3human.bone_map(action='DEFAULTS') == {'FINISHED'}
    calls.clear()
    bpy.types.D3HUMAN_PT_cloth_swap.draw(panel, bpy.context)
    assert any(kind == "template_list" for kind, _ in calls)
    calls.clear()
    # A row: the joint's name, and the bone picked among the reconstruction's bones.
    bpy.types.D3HUMAN_UL_bone_map.draw_item(None, bpy.context, LayoutRecorder(calls),
                                            settings, settings.bone_map[0], 0, settings,
                                            "bone_map_index", 0)
    assert ("prop", "source") in calls and ("prop_search", "") in calls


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
