"""An SMPL sequence through the add-on: the SMPL preference is what lets the reconstruct
operator run it (headless, synchronous), and the result builds into a rigged scene.

The model file is the stand-in of tests/smpl_standin.py (SMPL's own files cannot ship)."""

import json

import bpy
import numpy as np
import pytest

from d3human_addon.core.body.smpl_backend import SMPL_BONES
from tests.smpl_standin import SMPL_PARENTS, make_smpl_sequence, write_standin_model

FRAMES = 4
OVERRIDES = ("steps=12 resolution=96 frames_per_step=2 grid.cell=0.03 grid.margin=0.09 "
             "extract.previews=1 detail.steps=2 detail.previews=1")
PATH_PREFERENCES = ("smpl_model_path", "smplx_model_path", "perceptual_weights", "cache_dir",
                    "device")


@pytest.fixture(scope="module")
def smpl_inputs(tmp_path_factory):
    """(sequence folder, folder holding SMPL_NEUTRAL.npz) shared by this module's tests."""
    root = tmp_path_factory.mktemp("smpl")
    model = write_standin_model(root / "models" / "SMPL_NEUTRAL.npz")
    return make_smpl_sequence(root / "seq", model, frames=FRAMES), model


@pytest.fixture
def preferences(addon_module):
    """The add-on's preferences, with their path settings restored after the test."""
    prefs = bpy.context.preferences.addons[addon_module].preferences
    saved = {name: getattr(prefs, name) for name in PATH_PREFERENCES}
    yield prefs
    for name, value in saved.items():
        setattr(prefs, name, value)


def _point_scene_at(seq, result):
    settings = bpy.context.scene.d3human
    settings.sequence_dir, settings.result_dir = str(seq), str(result)
    settings.device, settings.stages = "cpu", {"template", "detail"}
    settings.template_steps = settings.detail_steps = settings.resolution = 0
    settings.grid_cell = 0.0
    settings.overrides = OVERRIDES
    settings.texture_size = "0"
    assert bpy.ops.d3human.validate_sequence() == {'FINISHED'}
    assert settings.sequence_valid, settings.validation_report
    return settings


def test_smpl_sequence_reconstructs_with_the_preference_and_builds_a_scene(
        preferences, clean_scene, smpl_inputs, tmp_path):
    seq, model = smpl_inputs
    preferences.smpl_model_path = str(model.parent)   # a folder: SMPL_NEUTRAL.npz inside
    preferences.smplx_model_path = ""
    preferences.perceptual_weights = ""
    preferences.cache_dir = str(tmp_path / "cache")
    result = tmp_path / "result"
    settings = _point_scene_at(seq, result)
    assert bpy.app.background
    assert bpy.ops.d3human.reconstruct() == {'FINISHED'}   # synchronous under -b
    assert settings.job_status == "done" and not settings.job_running, settings.job_error
    info = json.loads((result / "result.json").read_text())
    assert info["body_model"] == "smpl" and info["frames"] == FRAMES
    assert info["meshes"]["body"]["watertight"], info["meshes"]
    assert (result / "detail.npz").is_file()
    assert list((tmp_path / "cache").rglob("*.npz")), "the cache folder preference is unused"
    with np.load(result / "skin.npz", allow_pickle=False) as skin:
        assert [str(n) for n in skin["bone_names"]] == SMPL_BONES

    # The scene needs no model file: the result folder carries the motion's bone transforms.
    preferences.smpl_model_path = ""
    assert bpy.ops.d3human.build_scene() == {'FINISHED'}
    (collection,) = [c for c in bpy.data.collections
                     if any(o.type == 'ARMATURE' for o in c.objects)]
    roles = {}
    for obj in collection.all_objects:
        roles.setdefault(obj.get("d3human_role"), []).append(obj)
    (rig,) = roles["armature"]
    bones = rig.data.bones
    assert sorted(b.name for b in bones) == sorted(SMPL_BONES)
    for name, parent in zip(SMPL_BONES, SMPL_PARENTS):
        assert (bones[name].parent.name if bones[name].parent else None) == \
            (SMPL_BONES[parent] if parent >= 0 else None), name
    (body,) = roles["body"]
    assert body.type == 'MESH' and len(body.data.vertices) > 0
    assert roles.get("garment") and all(g.type == 'MESH' for g in roles["garment"])
    assert all(o.parent == rig for o in [body, *roles["garment"]])
    assert {g.name for g in body.vertex_groups} <= set(SMPL_BONES)
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == (0, FRAMES - 1)
    # The rig moves: the wrist is somewhere else once the turn has happened.
    scene.frame_set(0)
    start = np.array(rig.pose.bones["left_wrist"].matrix.translation)
    scene.frame_set(FRAMES - 1)
    assert np.linalg.norm(np.array(rig.pose.bones["left_wrist"].matrix.translation)
                          - start) > 0.01


def test_without_the_preference_the_operator_names_it(preferences, clean_scene, smpl_inputs,
                                                       tmp_path):
    seq, _ = smpl_inputs
    preferences.smpl_model_path = ""
    result = tmp_path / "result"
    settings = _point_scene_at(seq, result)
    # In background mode an operator's error report is raised by bpy.ops.
    with pytest.raises(RuntimeError) as err:
        bpy.ops.d3human.reconstruct()
    message = str(err.value)
    label = preferences.bl_rna.properties["smpl_model_path"].name     # as the user sees it
    assert label in message or "smpl_model_path" in message, message
    assert not settings.job_running
    assert not (result / "template").exists()


def test_the_panel_request_takes_each_setting_from_its_one_source(addon_module, preferences,
                                                                  clean_scene, smpl_inputs,
                                                                  tmp_path):
    """The scene's folders, profile, stages and settings; its device, or the preferences'
    when it says so; the preferences' model file for the sequence's model (SMPL here, so
    the SMPL-X one is never used), weights and cache folder."""
    import importlib

    # The installed extension's module: its preferences are the ones set here.
    request_from_scene = importlib.import_module(
        addon_module + ".operators.reconstruct").request_from_scene
    seq, model = smpl_inputs
    preferences.smpl_model_path = str(model)
    preferences.smplx_model_path = str(tmp_path / "not_used.npz")
    preferences.perceptual_weights = str(tmp_path / "mobilenet.pth")
    preferences.cache_dir = str(tmp_path / "cache")
    preferences.device = "cpu"
    settings = _point_scene_at(seq, tmp_path / "result")
    settings.profile, settings.stages = "standard", {"detail"}
    settings.device = "PREFERENCES"
    # The typed fields give their settings (0: the profile's); the free text wins.
    settings.template_steps, settings.detail_steps, settings.grid_cell = 40, 7, 0.045
    request = request_from_scene(bpy.context.scene)
    assert (request.sequence, request.out) == (seq, tmp_path / "result")
    assert (request.profile, request.stages, request.device) == ("standard", ("detail",), "cpu")
    assert request.overrides["detail"]["steps"] == 2 and request.overrides["steps"] == 12
    assert request.overrides["grid"]["cell"] == pytest.approx(0.03)
    settings.overrides = "grid.margin=0.1"
    typed = request_from_scene(bpy.context.scene).overrides
    assert (typed["steps"], typed["detail"]["steps"]) == (40, 7)
    assert typed["grid"] == {"cell": pytest.approx(0.045), "margin": pytest.approx(0.1)}
    assert "resolution" not in typed
    settings.overrides = OVERRIDES
    assert request.body_model_path == model
    assert request.perceptual_weights == tmp_path / "mobilenet.pth"
    assert request.cache_dir == tmp_path / "cache"
    settings.device = "auto"
    assert request_from_scene(bpy.context.scene).device == "auto"
    preferences.smpl_model_path = preferences.perceptual_weights = preferences.cache_dir = ""
    empty = request_from_scene(bpy.context.scene)
    assert empty.body_model_path is None and empty.perceptual_weights is None
    assert empty.cache_dir is None
