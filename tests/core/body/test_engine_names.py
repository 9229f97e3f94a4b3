"""Mixamo and Unreal names for the bones of anny, SMPL and SMPL-X skeletons."""

import pytest

from d3human_addon.core.body.engine_names import engine_bone_names
from d3human_addon.core.body.retarget import ANNY_BONE_MAP
from d3human_addon.core.body.skeleton_layout import skeleton_layout
from tests.core.body.skeletons import anny_skeleton, smpl_skeleton


def renamed(names, parents, joints, engine):
    return dict(zip(names, engine_bone_names(names, skeleton_layout(names, parents, joints),
                                             engine)))


@pytest.fixture(scope="module")
def anny(anny_body):
    return anny_skeleton(anny_body)


def test_mixamo_names_of_anny_agree_with_the_bvh_bone_map(anny):
    """The BVH retargeting map (CMU / Mixamo joint -> anny bone) read backwards."""
    names = renamed(*anny, "mixamo")
    for joint, bone in ANNY_BONE_MAP.items():
        assert names[bone] == "mixamorig:" + joint
    assert names["finger1-1.L"] == "mixamorig:LeftHandThumb1"
    assert names["finger3-3.R"] == "mixamorig:RightHandMiddle3"
    assert names["finger5-2.L"] == "mixamorig:LeftHandPinky2"
    # No counterpart: their own names.
    for bone in ("pelvis.L", "spine04", "spine02", "neck02", "shoulder01.R", "upperarm02.L",
                 "metacarpal1.L", "toe1-1.L", "eye.R"):
        assert names[bone] == bone
    assert len(set(names.values())) == len(names)


def test_unreal_names_of_anny(anny):
    names = renamed(*anny, "unreal")
    expected = {
        "root": "pelvis", "spine05": "spine_01", "spine04": "spine_02", "spine01": "spine_05",
        "neck01": "neck_01", "neck02": "neck_02", "neck03": "neck03", "head": "head",
        "clavicle.R": "clavicle_r", "shoulder01.R": "shoulder01.R",
        "upperarm01.R": "upperarm_r", "upperarm02.R": "upperarm_twist_01_r",
        "lowerarm01.L": "lowerarm_l", "lowerarm02.L": "lowerarm_twist_01_l",
        "wrist.L": "hand_l", "finger1-2.L": "thumb_02_l", "metacarpal1.L": "index_metacarpal_l",
        "finger2-1.L": "index_01_l", "finger4-3.R": "ring_03_r",
        "upperleg01.L": "thigh_l", "upperleg02.L": "thigh_twist_01_l",
        "lowerleg01.R": "calf_r", "lowerleg02.R": "calf_twist_01_r", "foot.R": "foot_r",
        "toe2-1.R": "toe2-1.R", "pelvis.L": "pelvis.L"}
    assert {bone: names[bone] for bone in expected} == expected


def test_smpl_names():
    names, parents, joints = smpl_skeleton("smpl")
    mixamo = renamed(names, parents, joints, "mixamo")
    assert [mixamo[b] for b in ("pelvis", "spine1", "spine2", "spine3", "neck", "head")] == [
        "mixamorig:" + n for n in ("Hips", "Spine", "Spine1", "Spine2", "Neck", "Head")]
    assert [mixamo[b] for b in ("left_collar", "left_shoulder", "left_elbow", "left_wrist",
                                "right_hip", "right_knee", "right_ankle", "right_foot")] == [
        "mixamorig:" + n for n in ("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
                                   "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")]
    assert mixamo["left_hand"] == "left_hand"
    unreal = renamed(names, parents, joints, "unreal")
    assert [unreal[b] for b in ("pelvis", "spine1", "spine3", "neck", "left_shoulder",
                                "right_elbow", "left_knee", "left_foot")] == [
        "pelvis", "spine_01", "spine_03", "neck_01", "upperarm_l", "lowerarm_r", "calf_l",
        "ball_l"]


def test_smplx_fingers_and_a_kept_name_that_an_engine_took():
    names, parents, joints = smpl_skeleton("smplx")
    unreal = renamed(names, parents, joints, "unreal")
    assert unreal["left_thumb1"] == "thumb_01_l" and unreal["right_pinky3"] == "pinky_03_r"
    assert unreal["jaw"] == "jaw"
    # A bone with no counterpart whose own name is an engine name gets numbered.
    names = ["head" if n == "jaw" else n for n in names]
    names[names.index("head")] = "skull"
    unreal = engine_bone_names(names, skeleton_layout(names, parents, joints), "unreal")
    assert unreal[names.index("skull")] == "head"
    assert unreal[names.index("head")] == "head.001"
