"""The parts of a body skeleton from its hierarchy: anny's, SMPL's and SMPL-X's, with their
own names and with names that say nothing."""

import numpy as np
import pytest

from d3human_addon.core.body.skeleton_layout import floor_shift, skeleton_layout
from d3human_addon.core.errors import InputError
from tests.core.body.body_reference import SMPL_PARENTS
from tests.core.body.skeletons import anny_skeleton, smpl_skeleton


def named(names, bones):
    return [names[j] for j in bones]


@pytest.fixture(scope="module")
def anny(anny_body):
    return anny_skeleton(anny_body)


def test_anny_spine_neck_head_and_limbs(anny):
    names, parents, joints = anny
    lay = skeleton_layout(names, parents, joints)
    assert names[lay.hips] == "root" and names[lay.head] == "head"
    assert named(names, lay.spine) == ["spine05", "spine04", "spine03", "spine02", "spine01"]
    assert named(names, lay.neck) == ["neck01", "neck02", "neck03"]
    arm, leg = lay.arms["Left"], lay.legs["Right"]
    assert named(names, arm.clavicle) == ["clavicle.L", "shoulder01.L"]
    assert named(names, arm.upper) == ["upperarm01.L", "upperarm02.L"]
    assert named(names, arm.lower) == ["lowerarm01.L", "lowerarm02.L"]
    assert names[arm.hand] == "wrist.L"
    assert named(names, leg.hip) == ["pelvis.R"]
    assert named(names, leg.upper) == ["upperleg01.R", "upperleg02.R"]
    assert named(names, leg.lower) == ["lowerleg01.R", "lowerleg02.R"]
    assert names[leg.foot] == "foot.R" and leg.toes == ()  # five toes: no single toe base
    # anny numbers its fingers thumb (1) to pinky (5); the layout tells them by position.
    for side, s in (("Left", "L"), ("Right", "R")):
        fingers = lay.arms[side].fingers
        assert list(fingers) == ["Thumb", "Index", "Middle", "Ring", "Pinky"]
        for k, chain in enumerate(fingers.values()):
            assert named(names, chain[-3:]) == [f"finger{k + 1}-{i}.{s}" for i in (1, 2, 3)]


def test_anny_bone_groups(anny):
    names, parents, joints = anny
    groups = dict(zip(names, skeleton_layout(names, parents, joints).bone_groups()))
    fingers = [n for n in names if n.startswith(("finger", "metacarpal"))]
    assert len(fingers) == 38 and {groups[n] for n in fingers} == {"Fingers"}
    assert [n for n in names if groups[n] == "Face"] == ["eye.L", "eye.R"]
    assert groups["wrist.L"] == groups["head"] == groups["toe3-2.R"] == "Body"


def test_the_structure_alone_finds_the_same_parts(anny):
    """Names that say nothing: the same spine, hands, feet, fingers and groups, found from
    the hierarchy and the joints."""
    names, parents, joints = anny
    blank = [f"bone{j}" for j in range(len(names))]
    by_name = skeleton_layout(names, parents, joints)
    lay = skeleton_layout(blank, parents, joints)
    assert (lay.up, lay.hips, lay.head) == (by_name.up, by_name.hips, by_name.head)
    assert lay.bone_groups() == by_name.bone_groups()
    for side in ("Left", "Right"):
        arm, leg = lay.arms[side], lay.legs[side]
        assert arm.hand == by_name.arms[side].hand and arm.fingers == by_name.arms[side].fingers
        assert arm.lower == by_name.arms[side].lower  # the elbow, halfway down the arm
        assert (leg.foot, leg.upper, leg.lower) == (by_name.legs[side].foot,
                                                    by_name.legs[side].upper,
                                                    by_name.legs[side].lower)


def test_smpl_wrist_ankle_and_toes_come_from_its_names():
    names, parents, joints = smpl_skeleton("smpl")
    assert parents.tolist() == SMPL_PARENTS
    lay = skeleton_layout(names, parents, joints)
    assert named(names, lay.spine) == ["spine1", "spine2", "spine3"]
    assert named(names, lay.neck) == ["neck"] and names[lay.head] == "head"
    arm, leg = lay.arms["Right"], lay.legs["Left"]
    assert named(names, arm.clavicle + arm.upper + arm.lower) == [
        "right_collar", "right_shoulder", "right_elbow"]
    assert names[arm.hand] == "right_wrist" and arm.fingers == {}
    assert named(names, leg.upper + leg.lower) == ["left_hip", "left_knee"]
    assert names[leg.foot] == "left_ankle" and named(names, leg.toes) == ["left_foot"]
    groups = dict(zip(names, lay.bone_groups()))
    assert groups["left_hand"] == "Fingers" and "Face" not in groups.values()


def test_smplx_fingers_jaw_and_eyes():
    names, parents, joints = smpl_skeleton("smplx")
    lay = skeleton_layout(names, parents, joints)
    assert names[lay.head] == "head"  # the jaw hangs below it, the eyes are a pair
    fingers = lay.arms["Left"].fingers
    assert {k: named(names, v) for k, v in fingers.items()} == {
        f: [f"left_{f.lower()}{k}" for k in (1, 2, 3)]
        for f in ("Thumb", "Index", "Middle", "Ring", "Pinky")}
    groups = dict(zip(names, lay.bone_groups()))
    assert [n for n in names if groups[n] == "Face"] == ["jaw", "left_eye_smplhf",
                                                        "right_eye_smplhf"]
    assert sum(g == "Fingers" for g in groups.values()) == 30


def test_children_and_descendants_follow_the_parents():
    names, parents, joints = smpl_skeleton("smplx")
    lay = skeleton_layout(names, parents, joints)
    assert lay.children == tuple(tuple(j for j, p in enumerate(parents) if p == k)
                                 for k in range(len(names)))
    wrist = names.index("left_wrist")
    assert named(names, lay.descendants(wrist)[:4]) == [
        "left_index1", "left_index2", "left_index3", "left_middle1"]
    for bone in range(len(names)):  # parents before children, each below `bone`
        below = lay.descendants(bone)
        assert lay.subtrees[bone] == (bone, *below) and len(set(below)) == len(below)
        assert all(parents[j] in (bone, *below[:k]) for k, j in enumerate(below))


def test_a_skeleton_without_arms_is_named_with_its_source():
    names = ["root", "spine", "head", "thigh.L", "shin.L", "thigh.R", "shin.R"]
    parents = [-1, 0, 1, 0, 3, 0, 5]
    joints = np.array([[0, 0, 1.0], [0, 0, 1.3], [0, 0, 1.7], [0.1, 0, 0.95], [0.1, 0, 0.5],
                       [-0.1, 0, 0.95], [-0.1, 0, 0.5]])
    with pytest.raises(InputError) as err:
        skeleton_layout(names, parents, joints, source="/r/skin.npz")
    assert str(err.value).startswith("/r/skin.npz:")
    assert "two legs and two arms" in str(err.value) and "root, spine, head" in str(err.value)


@pytest.mark.parametrize("parents, reason", [([-1, 0, -1], "has 2"), ([-1, 2, 1], "loop"),
                                             ([-1, 0, 7], "not a bone")])
def test_a_broken_hierarchy_is_refused(parents, reason):
    with pytest.raises(InputError) as err:
        skeleton_layout(["a", "b", "c"], parents, np.zeros((3, 3)), source="skin.npz")
    assert str(err.value).startswith("skin.npz:") and reason in str(err.value)


def test_floor_shift_lifts_the_lowest_vertex_to_zero():
    verts = np.array([[0.3, 0.1, -0.82], [0.0, 0.0, 0.9], [0.1, -0.2, -0.5]])
    shift = floor_shift(verts)
    assert shift.tolist() == [0.0, 0.0, 0.82]
    assert (verts + shift)[:, 2].min() == 0.0
