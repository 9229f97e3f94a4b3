"""Rigify's human meta-rig fitted to anny and SMPL skeletons, and what each bone follows."""

import numpy as np
import pytest

from d3human_addon.core.body.metarig_fit import _fit_chain, fit_metarig
from d3human_addon.core.body.skeleton_layout import skeleton_layout
from d3human_addon.core.errors import InputError
from tests.core.body.skeletons import anny_skeleton, smpl_skeleton


@pytest.fixture(scope="module")
def anny(anny_body):
    names, parents, joints = anny_skeleton(anny_body)
    return names, parents, joints + np.array([0, 0, 0.82])  # standing on the floor


def test_a_chain_takes_joints_where_it_has_enough_and_spreads_points_where_not():
    points = np.array([[0, 0, 0.0], [0, 0, 0.0], [0, 0, 1], [0, 0, 2], [0, 0, 3], [0, 0, 4]])
    joints, owner = _fit_chain(points, 2)  # five segments, the first empty
    assert joints[:, 2].tolist() == [0, 2, 4]
    assert owner.tolist() == [0, 0, 0, 1, 1]
    joints, owner = _fit_chain(points[[0, 5]], 4)  # one segment, four bones along it
    assert np.allclose(joints[:, 2], [0, 1, 2, 3, 4]) and owner.tolist() == [0]


def test_anny_meta_rig_sits_on_its_joints(anny):
    names, parents, joints = anny
    fit = fit_metarig(skeleton_layout(names, parents, joints), joints)
    at = dict(zip(names, joints))
    for meta, head, tail in (("upper_arm.L", "upperarm01.L", "lowerarm01.L"),
                             ("forearm.R", "lowerarm01.R", "wrist.R"),
                             ("thigh.L", "upperleg01.L", "lowerleg01.L"),
                             ("shin.R", "lowerleg01.R", "foot.R"),
                             ("spine.004", "neck01", "neck03"), ("spine.005", "neck03", "head"),
                             ("f_index.01.L", "finger2-1.L", "finger2-2.L"),
                             ("thumb.02.R", "finger1-2.R", "finger1-3.R"),
                             ("palm.04.L", "metacarpal4.L", "finger5-1.L")):
        assert np.allclose(fit.bones[meta], (at[head], at[tail])), meta
    assert np.allclose(fit.bones["spine"][0], at["root"])
    assert np.allclose(fit.bones["spine.003"][1], at["neck01"])
    # Connected chains stay connected, the heel lies on the floor behind the ankle.
    for child, parent in (("spine.001", "spine"), ("forearm.L", "upper_arm.L"),
                          ("toe.R", "foot.R"), ("f_ring.03.L", "f_ring.02.L")):
        assert np.allclose(fit.bones[child][0], fit.bones[parent][1]), child
    heel = fit.bones["heel.02.L"]
    assert heel[0][2] < 0.05 and heel[0][1] > at["foot.L"][1] and heel[1][0] > heel[0][0]
    assert fit.segments == {"upper_arm.L": 2, "thigh.L": 2, "upper_arm.R": 2, "thigh.R": 2}
    assert "face" not in fit.bones and "breast.L" not in fit.bones
    assert all(np.linalg.norm(t - h) > 1e-3 for h, t in fit.bones.values())


def test_every_anny_bone_follows_a_generated_bone(anny):
    names, parents, joints = anny
    follows = dict(zip(names, fit_metarig(skeleton_layout(names, parents, joints),
                                          joints).follows))
    assert follows["root"] == follows["spine05"] == follows["pelvis.R"] == "DEF-spine"
    assert follows["upperarm01.L"] == "DEF-upper_arm.L"
    assert follows["upperarm02.L"] == "DEF-upper_arm.L.001"  # the twist segment
    assert follows["lowerleg02.R"] == "DEF-shin.R.001"
    assert follows["clavicle.R"] == follows["shoulder01.R"] == "DEF-shoulder.R"
    assert follows["metacarpal2.L"] == "DEF-palm.02.L"
    assert follows["finger2-3.L"] == "DEF-f_index.03.L"
    assert follows["toe4-2.L"] == "DEF-toe.L" and follows["eye.R"] == "DEF-spine.006"
    assert follows["neck01"] == "DEF-spine.004" and follows["head"] == "DEF-spine.006"


def test_the_rest_body_places_the_head_top_heels_and_toe_tips():
    names, parents, joints = smpl_skeleton("smpl")
    layout = skeleton_layout(names, parents, joints)
    rng = np.random.default_rng(0)
    foot = joints[names.index("left_ankle")] + rng.uniform([-0.05, -0.18, -0.08],
                                                           [0.05, 0.06, -0.02], (200, 3))
    top = np.array([[0.0, 0.0, 1.71]])
    fit = fit_metarig(layout, joints, np.concatenate([foot, top]))
    assert np.isclose(fit.bones["spine.006"][1][2], 1.71)
    toe = fit.bones["toe.L"]
    assert np.allclose(toe[0], joints[names.index("left_foot")])  # SMPL's foot: the toes
    assert np.isclose(toe[1][1], foot[:, 1].min())
    heel = fit.bones["heel.02.L"]
    assert np.isclose(heel[0][1], foot[:, 1].max()) and np.isclose(heel[0][2], foot[:, 2].min())
    assert not any(name.startswith(("f_", "palm", "thumb")) for name in fit.bones)


def test_a_skeleton_without_a_neck_is_refused():
    names, parents, joints = smpl_skeleton("smpl")
    neck, head = names.index("neck"), names.index("head")
    parents = parents.copy()
    parents[head] = parents[neck]
    parents[neck] = head  # neck below the head: a leaf over the chest no more
    joints = joints.copy()
    joints[neck] = joints[head] + [0, -0.05, 0.0]
    layout = skeleton_layout(names, parents, joints)
    with pytest.raises(InputError) as err:
        fit_metarig(layout, joints, source="/r/skin.npz")
    assert str(err.value) == ("/r/skin.npz: a Rigify rig needs neck bones between the chest "
                              "and the head")
