"""Fixtures of the Blender suite: the add-on built as an extension zip and installed."""

import glob
import os
import subprocess
import sys
import tempfile

import bpy
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ADDON_DIR = os.path.join(ROOT, "d3human_addon")


def build_extension_zip(out_dir: str) -> str:
    """Build the extension zip with Blender's own tooling (ships inside Blender/bpy)."""
    tool = os.path.join(bpy.utils.system_resource('SCRIPTS'), "addons_core", "bl_pkg",
                        "cli", "blender_ext.py")
    python = sys.executable if "python" in os.path.basename(sys.executable) else "python3"
    subprocess.run([python, tool, "build", "--source-dir", ADDON_DIR, "--output-dir",
                    out_dir], check=True, capture_output=True, text=True)
    (zip_path,) = glob.glob(os.path.join(out_dir, "d3human-*.zip"))
    return zip_path


@pytest.fixture(scope="session")
def addon_module() -> str:
    """Install and enable the add-on as a user would; return its module name."""
    zip_path = build_extension_zip(tempfile.mkdtemp(prefix="d3human-dist-"))
    result = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True)
    assert result == {'FINISHED'}, result
    module = "bl_ext.user_default.d3human"
    assert module in bpy.context.preferences.addons, "extension was not enabled"
    return module


@pytest.fixture
def clean_scene():
    """The current scene emptied of data-blocks (without resetting preferences)."""
    for collection in (bpy.data.objects, bpy.data.meshes, bpy.data.armatures,
                       bpy.data.actions, bpy.data.materials, bpy.data.cameras,
                       bpy.data.images):
        for block in list(collection):
            collection.remove(block)
    for child in list(bpy.data.collections):
        bpy.data.collections.remove(child)
    yield bpy.context.scene


@pytest.fixture
def saved_blend(clean_scene, tmp_path):
    """The open file saved as project/scene.blend; an unsaved empty one afterwards."""
    blend = tmp_path / "project" / "scene.blend"
    blend.parent.mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
    yield blend
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)


def make_detailed_gt_result(root, frames: int):
    """`make_gt_result` with random per-frame body detail (3 mm), as stage 2 writes it."""
    import numpy as np

    from d3human_addon.core.io.atomic import save_npz
    from d3human_addon.core.io.result import load_result

    result = make_gt_result(root, frames)
    offsets = np.random.default_rng(0).normal(scale=0.003,
                                              size=(frames, len(result.body_verts), 3))
    save_npz(result.path / "detail.npz", body_offsets=offsets.astype(np.float32))
    return load_result(result.path)


def make_gt_result(root, frames: int, phenotype: str | None = None):
    """A result folder holding the exact ground truth of a tiny synthetic sequence
    (templates, weights, motion, posed frames), as `core.io.result.ResultFolder`."""
    import shutil

    import numpy as np
    import torch

    from d3human_addon import cli
    from d3human_addon.core.body import load_body_model, load_motion
    from d3human_addon.core.body.registry import posed_motion
    from d3human_addon.core.io.atomic import save_npz
    from d3human_addon.core.io.result import (load_result, sequence_reference, update_info,
                                              write_bones)
    from d3human_addon.core.recon.template.settings import load_settings

    seq, result = root / "seq", root / "result"
    extra = ["--phenotype", phenotype] if phenotype else []
    assert cli.main(["synth", str(seq), "--frames", str(frames), "--resolution", "64",
                     *extra]) == 0
    gt = seq / "ground_truth"
    (result / "template").mkdir(parents=True)
    shutil.copy(gt / "canonical_cloth.ply", result / "template" / "cloth.ply")
    shutil.copy(gt / "canonical_body.ply", result / "template" / "body.ply")
    shutil.copy(gt / "motion.npz", result / "motion.npz")
    shutil.copytree(gt / "frames", result / "frames")
    body = load_body_model("anny")
    shape = body.params_from_motion(load_motion(gt / "motion.npz"), "motion.npz")["shape"]
    with torch.no_grad():
        _, joints = body.canonical(shape)
    save_npz(result / "skin.npz", bone_names=np.asarray(body.bone_names, np.str_),
             parents=body.parents.numpy().astype(np.int32), rest_joints=joints.numpy(),
             cloth_weights=np.load(gt / "cloth_skin.npz")["weights"],
             body_weights=body.skinning_weights().numpy())
    write_bones(result, posed_motion(gt / "motion.npz")[0])
    update_info(result, {"sequence": sequence_reference(result, seq), "body_model": "anny"},
                stage="template", config=load_settings("quick").to_dict())
    return load_result(result)
