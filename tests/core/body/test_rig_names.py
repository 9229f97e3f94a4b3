"""The bones of each rig worked out from the skeleton alone, and refused before a build."""

from types import SimpleNamespace

import numpy as np
import pytest

from d3human_addon.core.body.rig_names import read_rig_bones, result_rig_bones, rig_bones
from d3human_addon.core.body.skeleton_layout import skeleton_layout
from d3human_addon.core.errors import InputError
from d3human_addon.core.io.atomic import save_npz
from d3human_addon.core.io.result import update_info
from tests.core.body.skeletons import smpl_skeleton

CHAIN = (["a", "b", "c"], np.array([-1, 0, 1]), np.array([[0, 0, 0.0], [0, 0, 0.5],
                                                          [0, 0, 1.0]]))


def without_neck():
    """SMPL's skeleton with its head on the chest, the neck a leaf beside it."""
    names, parents, joints = smpl_skeleton("smpl")
    neck, head = names.index("neck"), names.index("head")
    parents, joints = parents.copy(), joints.copy()
    parents[head], parents[neck] = parents[neck], head
    joints[neck] = joints[head] + [0, -0.05, 0.0]
    return names, parents, joints


def result_folder(path, names, parents, joints, **drop):
    update_info(path, {"body_model": "smpl"})
    arrays = {"bone_names": np.asarray(names, np.str_), "parents": parents,
              "rest_joints": joints}
    save_npz(path / "skin.npz", **{k: v for k, v in arrays.items() if k not in drop})
    return path


def test_each_rig_names_and_groups_the_bones():
    names, parents, joints = smpl_skeleton("smplx")
    layout = skeleton_layout(names, parents, joints)
    body = rig_bones(names, parents, joints, "body")
    assert (body.kind, body.names, body.groups) == ("body", names, layout.bone_groups())
    assert body.layout.head == names.index("head")
    assert {"Body", "Fingers", "Face"} == set(body.groups)
    mixamo = rig_bones(names, parents, joints, "mixamo")
    assert mixamo.names[names.index("left_shoulder")] == "mixamorig:LeftArm"
    assert mixamo.groups == body.groups
    rigify = rig_bones(names, parents, joints, "rigify")
    assert rigify.names == names and rigify.layout is not None


def test_a_skeleton_without_limbs_gets_only_the_body_rig():
    bones = rig_bones(*CHAIN, "body", source="/r/skin.npz")
    assert (bones.names, bones.groups, bones.layout) == (["a", "b", "c"], ["Body"] * 3, None)
    for kind in ("mixamo", "unreal", "rigify"):
        with pytest.raises(InputError) as err:
            rig_bones(*CHAIN, kind, source="/r/skin.npz")
        assert str(err.value).startswith("/r/skin.npz: ")
        assert "two legs and two arms" in str(err.value)
    with pytest.raises(InputError) as err:
        rig_bones(*CHAIN, "maya")
    assert "'maya'" in str(err.value) and "rigify" in str(err.value)


def test_rigify_is_refused_on_a_skeleton_without_a_neck():
    names, parents, joints = without_neck()
    assert rig_bones(names, parents, joints, "unreal").layout.neck == ()
    with pytest.raises(InputError) as err:
        rig_bones(names, parents, joints, "rigify", source="/r/skin.npz")
    assert str(err.value) == ("/r/skin.npz: a Rigify rig needs neck bones between the chest "
                              "and the head")


def test_a_result_s_rig_errors_name_its_skin_file(tmp_path):
    names, parents, joints = CHAIN
    result = SimpleNamespace(path=tmp_path, bone_names=names, parents=parents,
                             rest_joints=joints)
    with pytest.raises(InputError) as err:
        result_rig_bones(result, "unreal")
    assert str(err.value).startswith(f"{tmp_path / 'skin.npz'}: ")


def test_the_rig_is_checked_from_the_result_folder_s_skin_file(tmp_path):
    folder = result_folder(tmp_path / "ok", *smpl_skeleton("smpl"))
    assert read_rig_bones(folder, "unreal").names[0] == "pelvis"
    folder = result_folder(tmp_path / "no_neck", *without_neck())
    with pytest.raises(InputError) as err:
        read_rig_bones(folder, "rigify")
    assert str(err.value).startswith(f"{folder / 'skin.npz'}: a Rigify rig needs neck bones")
    folder = result_folder(tmp_path / "no_joints", *without_neck(), rest_joints=True)
    with pytest.raises(InputError) as err:
        read_rig_bones(folder, "body")
    assert str(err.value) == f"{folder / 'skin.npz'}: missing 'rest_joints'"
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError) as err:
        read_rig_bones(tmp_path / "empty", "body")
    assert str(err.value).startswith(f"{tmp_path / 'empty' / 'result.json'}: not found")
