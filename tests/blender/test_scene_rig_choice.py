"""Build Scene's rig choice: the rest pose on the floor with the posed world unchanged,
bone collections, engine names (Mixamo, Unreal) and a Rigify control rig driving the body."""

import bpy
import numpy as np
import pytest

from d3human_addon import cli
from d3human_addon.core.errors import InputError
from d3human_addon.core.io.atomic import save_npz
from d3human_addon.core.io.pc2 import read_pc2
from d3human_addon.core.io.result import load_result
from d3human_addon.scene import armature, objects
from d3human_addon.scene.build import build_scene
from tests.blender.conftest import make_gt_result
from tests.blender.test_scene_rig import evaluated_world_verts, lbs

FRAMES = 2


@pytest.fixture(scope="module")
def detailed(tmp_path_factory):
    """A ground-truth result with per-frame detail on the body and the garment."""
    result = make_gt_result(tmp_path_factory.mktemp("rig"), FRAMES)
    rng = np.random.default_rng(3)
    save_npz(result.path / "detail.npz",
             body_offsets=rng.normal(scale=0.004, size=(FRAMES, len(result.body_verts), 3))
             .astype(np.float32),
             cloth_offsets=rng.normal(scale=0.004, size=(FRAMES, len(result.cloth_verts), 3))
             .astype(np.float32))
    return load_result(result.path)


def rest_coords(obj) -> np.ndarray:
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def expected_world(obj, result, shift, frame, names=None):
    """LBS of the object's canonical rest shape (its rest less the shift), plus the
    frame's detail, with its own vertex groups, by the body model's transforms."""
    names = names or list(result.bone_names)
    detail = 0.0
    if obj.get("d3human_role") == "body":
        detail = result.body_detail[frame]
    else:  # a garment piece: its detail by matching its rest vertices to the template
        from scipy.spatial import cKDTree

        _, index = cKDTree(result.cloth_verts).query(rest_coords(obj) - shift)
        detail = result.cloth_detail[frame][index]
    weights = objects.read_vertex_groups(obj, names)
    weights /= weights.sum(axis=1, keepdims=True)
    return lbs(rest_coords(obj) - shift + detail, weights, result.bone_transforms[frame])


@pytest.mark.parametrize("shape_keys", [True, False], ids=["shape-keys", "mesh-cache"])
def test_rest_pose_stands_on_the_floor_and_the_posed_world_is_unchanged(
        clean_scene, detailed, tmp_path, shape_keys):
    built = build_scene(detailed, name="floor", cache_dir=str(tmp_path), texture_size=0,
                        shape_keys=shape_keys, with_camera=False)
    shift = armature.rest_shift(built.armature)
    assert shift[:2].tolist() == [0.0, 0.0] and shift[2] > 0.5  # anny's feet were at -0.8 m
    body_rest = rest_coords(built.body)
    assert abs(body_rest[:, 2].min()) < 1e-6  # the rest body's lowest vertex at z = 0
    assert np.abs(body_rest - (detailed.body_verts + shift)).max() < 1e-5
    heads = np.array([built.armature.data.bones[n].head_local for n in detailed.bone_names])
    assert np.abs(heads - (detailed.rest_joints + shift)).max() < 1e-5
    if not shape_keys:  # the caches hold absolute rest positions, shifted alike
        cache = read_pc2(tmp_path / "floor_body.pc2")[0]
        assert np.abs(cache - (detailed.body_verts + detailed.body_detail + shift)).max() < 1e-5
    for frame in range(FRAMES):
        clean_scene.frame_set(frame)
        for obj in [built.body, *built.garments]:
            error = np.abs(evaluated_world_verts(obj)
                           - expected_world(obj, detailed, shift, frame)).max()
            assert error < 1e-4, (obj.name, frame, error)  # 0.1 mm


def test_body_rig_has_body_fingers_and_face_collections(clean_scene, detailed, tmp_path):
    built = build_scene(detailed, name="groups", cache_dir=str(tmp_path), texture_size=0,
                        with_camera=False)
    data = built.armature.data
    assert [c.name for c in data.collections] == ["Body", "Fingers", "Face"]
    assert [c.is_visible for c in data.collections] == [True, False, False]
    assert all(len(b.collections) == 1 for b in data.bones)
    groups = {b.name: b.collections[0].name for b in data.bones}
    below_wrist = [b.name for b in data.bones["wrist.L"].children_recursive]
    assert len(below_wrist) == 19 and all(groups[n] == "Fingers" for n in below_wrist)
    assert groups["eye.L"] == groups["eye.R"] == "Face"
    assert {groups[n] for n in ("wrist.L", "head", "root", "foot.R", "toe1-1.L")} == {"Body"}
    assert [b.name for b in data.bones] == list(detailed.bone_names)


@pytest.mark.parametrize("engine, expected", [
    ("mixamo", {"root": "mixamorig:Hips", "spine03": "mixamorig:Spine1",
                "upperarm01.L": "mixamorig:LeftArm", "wrist.R": "mixamorig:RightHand",
                "finger2-1.L": "mixamorig:LeftHandIndex1",
                "finger1-3.R": "mixamorig:RightHandThumb3", "foot.L": "mixamorig:LeftFoot",
                "pelvis.L": "pelvis.L", "toe1-1.L": "toe1-1.L"}),
    ("unreal", {"root": "pelvis", "spine05": "spine_01", "neck01": "neck_01",
                "clavicle.L": "clavicle_l", "upperarm02.L": "upperarm_twist_01_l",
                "lowerarm01.R": "lowerarm_r", "metacarpal4.L": "pinky_metacarpal_l",
                "finger5-3.L": "pinky_03_l", "upperleg01.R": "thigh_r",
                "lowerleg01.L": "calf_l", "eye.L": "eye.L"})])
def test_engine_names_rename_bones_and_vertex_groups_alike(clean_scene, detailed, tmp_path,
                                                           engine, expected):
    built = build_scene(detailed, name=engine, cache_dir=str(tmp_path), texture_size=0,
                        with_camera=False, rig=engine)
    names = armature.deform_names(built.armature, detailed.bone_names)
    assert dict((a, b) for a, b in zip(detailed.bone_names, names) if a in expected) == expected
    assert [b.name for b in built.armature.data.bones] == names
    bones = set(names)
    for obj in [built.body, *built.garments]:
        assert {g.name for g in obj.vertex_groups} <= bones, obj.name
    weights = objects.read_vertex_groups(built.body, names)
    pruned = np.where(detailed.body_weights >= 1e-3, detailed.body_weights, 0)
    assert np.abs(weights - pruned).max() < 1e-4
    shift = armature.rest_shift(built.armature)
    clean_scene.frame_set(1)
    assert np.abs(evaluated_world_verts(built.body)
                  - expected_world(built.body, detailed, shift, 1, names)).max() < 1e-4


def test_an_unknown_rig_is_refused_before_anything_is_built(clean_scene, detailed, tmp_path):
    with pytest.raises(InputError) as err:
        build_scene(detailed, cache_dir=str(tmp_path), texture_size=0, rig="maya")
    assert "'maya'" in str(err.value) and "rigify" in str(err.value)
    assert not list(tmp_path.iterdir()) and not bpy.data.objects


def test_the_operator_refuses_rigify_without_a_neck_before_the_build(
        addon_module, clean_scene, detailed, tmp_path):
    """The head moved onto the chest: Rigify's meta-rig has no neck to fit, and the
    operator says so before it starts the background job."""
    import shutil

    folder = tmp_path / "no_neck"
    shutil.copytree(detailed.path, folder)
    names = list(detailed.bone_names)
    parents = np.asarray(detailed.parents).copy()
    parents[names.index("head")] = parents[names.index("neck01")]
    skin = dict(np.load(folder / "skin.npz"))
    save_npz(folder / "skin.npz", **dict(skin, parents=parents.astype(np.int32)))
    settings = bpy.context.scene.d3human
    settings.result_dir, settings.texture_size, settings.rig = str(folder), "0", 'RIGIFY'
    settings.job_status = "before"
    with pytest.raises(RuntimeError) as err:
        bpy.ops.d3human.build_scene()
    assert (f"{folder / 'skin.npz'}: a Rigify rig needs neck bones between the chest and "
            "the head") in str(err.value)
    assert settings.job_status == "before" and not bpy.data.objects


def arm_and_feet(result):
    """Body vertices mostly skinned to the left arm (below the shoulder), to the feet."""
    names = list(result.bone_names)
    w = result.body_weights

    def weight(bones):
        return w[:, [names.index(b) for b in bones]].sum(axis=1)

    arm = ["lowerarm01.L", "lowerarm02.L", "wrist.L"] + \
        [n for n in names if n.startswith(("finger", "metacarpal")) and n.endswith(".L")]
    feet = [n for n in names if n.startswith(("foot", "toe"))]
    return weight(arm) > 0.9, weight(feet) > 0.9


def test_rigify_controls_pose_the_body(clean_scene, detailed, tmp_path):
    built = build_scene(detailed, name="rigify", cache_dir=str(tmp_path), texture_size=0,
                        with_camera=False, rig="rigify")
    controls = built.controls
    assert controls is not None and controls.get("d3human_role") == "controls"
    assert built.armature.get("d3human_role") == "armature"
    metarig = next(o for o in built.collection.objects if o.get("d3human_role") == "metarig")
    assert "face" not in metarig.data.bones and "f_index.01.L" in metarig.data.bones
    # The meta-rig's bones sit on the reconstruction's joints.
    shift = armature.rest_shift(built.armature)
    joint = dict(zip(detailed.bone_names, detailed.rest_joints + shift))
    bones = metarig.data.bones
    for meta, ours in (("upper_arm.L", "upperarm01.L"), ("forearm.L", "lowerarm01.L"),
                       ("hand.R", "wrist.R"), ("thigh.R", "upperleg01.R"),
                       ("shin.L", "lowerleg01.L"), ("foot.L", "foot.L"),
                       ("spine.006", "head"), ("f_index.01.L", "finger2-1.L")):
        assert np.abs(np.array(bones[meta].head_local) - joint[ours]).max() < 1e-5, meta
    assert all(len(b.constraints) == 1 for b in built.armature.pose.bones)

    arm, feet = arm_and_feet(detailed)
    assert arm.sum() > 50 and feet.sum() > 50
    clean_scene.frame_set(0)
    rest = evaluated_world_verts(built.body)
    # Controls at rest: the body in its rest pose (with the frame's detail).
    assert np.abs(rest - (rest_coords(built.body) + detailed.body_detail[0])).max() < 1e-4
    fk = controls.pose.bones["upper_arm_fk.L"]
    fk.rotation_mode = 'XYZ'
    fk.rotation_euler = (0.0, 0.0, np.radians(60.0))
    bpy.context.view_layer.update()
    posed = evaluated_world_verts(built.body)
    moved = np.linalg.norm(posed - rest, axis=1)
    assert np.median(moved[arm]) > 0.1, np.median(moved[arm])
    assert moved[feet].max() < 1e-5
    # Drive 0: the reconstructed motion again.
    controls["d3human_drive"] = 0.0
    controls.update_tag()  # as the panel's slider does
    clean_scene.frame_set(0)
    assert np.abs(evaluated_world_verts(built.body)
                  - expected_world(built.body, detailed, shift, 0)).max() < 1e-4


def test_build_blend_takes_the_rig(detailed, tmp_path, capsys):
    out = tmp_path / "unreal.blend"
    assert cli.main(["build-blend", str(detailed.path), "--out", str(out), "--texture-size",
                     "0", "--rig", "unreal"]) == 0
    rig_obj = next(o for o in bpy.data.objects if o.get("d3human_role") == "armature")
    assert "pelvis" in rig_obj.data.bones
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["build-blend", str(detailed.path), "--out", str(out), "--rig", "maya"])
    assert exit_info.value.code == 2 and "invalid choice: 'maya'" in capsys.readouterr().err


def test_the_operator_builds_the_panel_s_rig(addon_module, clean_scene, detailed):
    settings = bpy.context.scene.d3human
    settings.result_dir = str(detailed.path)
    settings.texture_size = "0"
    settings.rig = 'MIXAMO'
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    rig_obj = next(o for o in bpy.data.objects if o.get("d3human_role") == "armature")
    assert "mixamorig:Hips" in rig_obj.data.bones
    body = next(o for o in bpy.data.objects if o.get("d3human_role") == "body")
    assert "mixamorig:LeftArm" in body.vertex_groups
