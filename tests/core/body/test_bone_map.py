"""Bone maps: checking one against a BVH and the body, guessing one, a BVH's joint names."""

import pytest

from d3human_addon.core.body.retarget import (ANNY_BONE_MAP, bvh_joint_names,
                                              guess_bone_map, resolve_bone_map)
from d3human_addon.core.errors import InputError

CMU = ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RHipJoint",
       "RightUpLeg", "RightLeg", "RightFoot", "LowerBack", "Spine", "Spine1", "Neck",
       "Neck1", "Head", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
       "RightShoulder", "RightArm", "RightForeArm", "RightHand"]
BONES = ["root", "spine05", "spine03", "spine01", "neck01", "head", "clavicle.L",
         "upperarm01.L", "lowerarm01.L", "wrist.L", "clavicle.R", "upperarm01.R",
         "lowerarm01.R", "wrist.R", "upperleg01.L", "lowerleg01.L", "foot.L", "upperleg01.R",
         "lowerleg01.R", "foot.R", "toe1-1.L"]


def test_the_default_map_fits_cmu_and_prefixed_mixamo_joints():
    drives, missing = resolve_bone_map(ANNY_BONE_MAP, CMU, BONES, "walk.bvh")
    assert drives["root"] == "Hips" and drives["foot.L"] == "LeftFoot"
    assert list(drives) == [b for b in BONES if b in drives]  # the body's order
    assert missing == ["Spine2"]  # CMU has no third spine joint: it drives nothing
    mixamo = ["mixamorig:" + name for name in ANNY_BONE_MAP]
    drives, missing = resolve_bone_map(ANNY_BONE_MAP, mixamo, BONES, "jump.bvh")
    assert drives["root"] == "mixamorig:Hips" and not missing


def test_a_map_given_as_pairs_may_drive_two_bones_from_one_joint():
    pairs = [*ANNY_BONE_MAP.items(), ("LeftFoot", "toe1-1.L"), ("LeftToeBase", "")]
    drives, _ = resolve_bone_map(pairs, CMU, BONES, "walk.bvh")
    assert drives["toe1-1.L"] == drives["foot.L"] == "LeftFoot"


def test_a_bone_the_body_lacks_is_named_with_the_file_and_joint():
    bad = {**ANNY_BONE_MAP, "LeftHand": "hand.L"}
    with pytest.raises(InputError) as err:
        resolve_bone_map(bad, CMU, BONES, "/data/walk.bvh")
    message = str(err.value)
    assert message.startswith("/data/walk.bvh:")
    assert "'LeftHand'" in message and "'hand.L'" in message and "not a bone" in message


def test_a_bvh_without_the_hips_joint_is_named():
    joints = ["Pelvis", *CMU[1:]]
    with pytest.raises(InputError) as err:
        resolve_bone_map(ANNY_BONE_MAP, joints, BONES, "/data/smpl.bvh")
    message = str(err.value)
    assert message.startswith("/data/smpl.bvh:") and "no joint 'Hips'" in message
    assert "Pelvis" in message  # what it has instead


def test_a_map_without_a_root_entry_says_what_is_missing():
    no_root = {s: t for s, t in ANNY_BONE_MAP.items() if t != "root"}
    with pytest.raises(InputError, match=r"^walk\.bvh: .*no joint to the body's 'root'.*"
                                         r"'Hips'"):
        resolve_bone_map(no_root, CMU, BONES, "walk.bvh")
    no_neck = {s: t for s, t in ANNY_BONE_MAP.items() if t != "neck01"}
    with pytest.raises(InputError, match="'neck01'"):
        resolve_bone_map(no_neck, CMU, BONES, "walk.bvh")


def test_a_bone_driven_twice_is_refused():
    pairs = [*ANNY_BONE_MAP.items(), ("Neck1", "neck01")]
    with pytest.raises(InputError, match=r"walk\.bvh: .*'Neck' and 'Neck1' to 'neck01'"):
        resolve_bone_map(pairs, CMU, BONES, "walk.bvh")


def test_guess_reads_cmu_and_mixamo_names():
    guess = guess_bone_map(CMU)
    assert {s: t for s, t in guess.items()} == {s: t for s, t in ANNY_BONE_MAP.items()
                                                 if s in CMU}
    mixamo = guess_bone_map(["mixamorig:" + name for name in ANNY_BONE_MAP])
    assert mixamo == {"mixamorig:" + s: t for s, t in ANNY_BONE_MAP.items()}


@pytest.mark.parametrize("joints", [
    # SMPL: 'Shoulder' is the upper arm beside a 'Collar'; the wrist and ankle are the
    # hand and foot bones ('Hand' and 'Foot' are the fingers and toes).
    ["Pelvis", "L_Hip", "L_Knee", "L_Ankle", "L_Foot", "R_Hip", "R_Knee", "R_Ankle",
     "R_Foot", "Spine1", "Neck", "Head", "L_Collar", "L_Shoulder", "L_Elbow", "L_Wrist",
     "L_Hand", "R_Collar", "R_Shoulder", "R_Elbow", "R_Wrist", "R_Hand"],
    ["hips", "spine", "neck", "head", "shoulder.L", "upper_arm.L", "forearm.L", "hand.L",
     "shoulder.R", "upper_arm.R", "forearm.R", "hand.R", "thigh.L", "shin.L", "foot.L",
     "thigh.R", "shin.R", "foot.R"],
    ["hip", "abdomen", "neck", "head", "lCollar", "lShldr", "lForeArm", "lHand", "rCollar",
     "rShldr", "rForeArm", "rHand", "lThigh", "lShin", "lFoot", "rThigh", "rShin", "rFoot"],
    ["Bip01_Pelvis", "Bip01_Spine", "Bip01_Neck", "Bip01_Head", "Bip01_L_Clavicle",
     "Bip01_L_UpperArm", "Bip01_L_Forearm", "Bip01_L_Hand", "Bip01_R_Clavicle",
     "Bip01_R_UpperArm", "Bip01_R_Forearm", "Bip01_R_Hand", "Bip01_L_Thigh",
     "Bip01_L_Calf", "Bip01_L_Foot", "Bip01_R_Thigh", "Bip01_R_Calf", "Bip01_R_Foot"],
    ["Root", "UpLeg_Left", "Leg_Left", "Foot_Left", "UpLeg_Right",
     "Leg_Right", "Foot_Right", "Neck", "Arm_Left", "ForeArm_Left", "Hand_Left",
     "Arm_Right", "ForeArm_Right", "Hand_Right"],
], ids=["smpl", "dot-sides", "daz", "biped", "left-suffix"])
def test_guess_reads_other_skeletons_names(joints):
    guess = guess_bone_map(joints)
    wanted = {"root", "neck01", "upperleg01.L", "lowerleg01.L", "foot.L", "upperleg01.R",
              "lowerleg01.R", "foot.R", "upperarm01.L", "lowerarm01.L", "wrist.L",
              "upperarm01.R", "lowerarm01.R", "wrist.R"}
    assert wanted <= set(guess.values()), sorted(wanted - set(guess.values()))
    assert len(set(guess.values())) == len(guess)  # each bone guessed once
    by_bone = {t: s for s, t in guess.items()}
    if "L_Wrist" in joints:
        assert (by_bone["wrist.L"], by_bone["foot.L"], by_bone["upperarm01.L"],
                by_bone["clavicle.L"]) == ("L_Wrist", "L_Ankle", "L_Shoulder", "L_Collar")
    # The guess always resolves: it drives every bone the retarget needs.
    drives, _ = resolve_bone_map(guess, joints, sorted(wanted | {"clavicle.L", "clavicle.R",
                                                                 "spine05", "spine03",
                                                                 "spine01", "head"}),
                                 "x.bvh")
    assert drives["root"] == joints[0]


def test_joint_names_follow_blenders_importer(tmp_path):
    path = tmp_path / "odd.bvh"
    path.write_text("HIERARCHY\nROOT Bip01\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition "
                    "Yposition Zposition Zrotation Xrotation Yrotation\n  JOINT Bip01 L "
                    "Thigh\n  {\n    OFFSET 1 0 0\n    CHANNELS 3 Zrotation Xrotation "
                    "Yrotation\n    End Site\n    {\n      OFFSET 0 -1 0\n    }\n  }\n"
                    "  joint Knee\n  {\n    OFFSET 1 0 0\n    CHANNELS 3 Zrotation "
                    "Xrotation Yrotation\n  JOINT Knee\n  {\n    OFFSET 0 -1 0\n  }\n  }\n"
                    "}\nMOTION\nFrames: 1\nFrame Time: 0.03\n" + "0 " * 15 + "\n")
    assert bvh_joint_names(str(path)) == ["Bip01", "Bip01_L_Thigh", "Knee", "Knee.001"]


def test_a_file_that_is_no_bvh_is_named(tmp_path):
    path = tmp_path / "motion.bvh"
    path.write_text("Frames: 3\n")
    with pytest.raises(InputError, match=r"motion\.bvh: not a BVH file"):
        bvh_joint_names(str(path))
    path.write_text("HIERARCHY\nMOTION\nFrames: 0\n")
    with pytest.raises(InputError, match=r"motion\.bvh: .*no ROOT"):
        bvh_joint_names(str(path))
    with pytest.raises(InputError, match=r"absent\.bvh: BVH file not found"):
        bvh_joint_names(str(tmp_path / "absent.bvh"))
