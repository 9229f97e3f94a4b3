"""A built scene finds its result folder from any working directory: after the project
folder moved as a whole, and after the .blend alone was saved elsewhere."""

import shutil

import bpy
import pytest

from d3human_addon import cli
from d3human_addon.core.errors import InputError
from d3human_addon.core.io.result import load_result
from d3human_addon.scene.build import RESULT_PATH, RESULT_RELATIVE, build_scene, result_path
from tests.blender.conftest import make_gt_result


def _collection():
    return next(c for c in bpy.data.collections if RESULT_PATH in c)


def test_result_path_survives_moves_and_other_working_directories(addon_module, clean_scene,
                                                                  tmp_path, monkeypatch):
    project = tmp_path / "project"
    make_gt_result(project, 2)
    blend = project / "scene.blend"
    assert cli.main(["build-blend", str(project / "result"), "--out", str(blend),
                     "--texture-size", "0"]) == 0
    moved = tmp_path / "moved"
    shutil.move(str(project), str(moved))            # the absolute path is stale now
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    bpy.ops.wm.open_mainfile(filepath=str(moved / "scene.blend"), load_ui=False)
    collection = _collection()
    assert collection[RESULT_RELATIVE] == "//result"
    assert result_path(collection) == str(moved / "result")

    # The operators that read the result folder work from here.
    bpy.context.view_layer.objects.active = next(
        o for o in collection.all_objects if o.get("d3human_role") == "armature")
    assert bpy.ops.d3human.apply_motion(filepath=str(moved / "result")) == {'FINISHED'}

    # A rebuild goes into a collection of its own; the first keeps its objects.
    first = {o.name for o in collection.all_objects}
    rebuilt = build_scene(load_result(moved / "result"), name=collection.name, texture_size=0)
    assert rebuilt.collection.name == f"{collection.name}.001"
    assert {o.name for o in collection.all_objects} == first
    assert not first & {o.name for o in rebuilt.collection.all_objects}
    bpy.data.collections.remove(rebuilt.collection)

    # The .blend alone saved somewhere else: the relative path misses, the absolute holds.
    collection[RESULT_PATH] = str(moved / "result")
    other = tmp_path / "other" / "copy.blend"
    other.parent.mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(other), check_existing=False)
    assert result_path(_collection()) == str(moved / "result")

    shutil.rmtree(moved / "result")
    with pytest.raises(InputError, match="its result folder is gone"):
        result_path(_collection())


def test_cache_folder_is_beside_the_blend_else_under_the_base_else_temporary(clean_scene,
                                                                              tmp_path):
    import os
    import re

    from d3human_addon.scene.build import cache_folder

    if bpy.data.filepath:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    blend = tmp_path / "shot" / "scene.blend"
    assert cache_folder("gt", str(blend)) == str(tmp_path / "shot" / "scene_d3human" / "gt")
    assert cache_folder("gt", str(blend), str(tmp_path / "base")) == \
        str(tmp_path / "shot" / "scene_d3human" / "gt")
    unsaved = cache_folder("gt", unsaved_base=str(tmp_path / "base"))
    assert os.path.dirname(unsaved) == str(tmp_path / "base" / "unsaved_builds")
    assert re.fullmatch(r"gt-\d{8}-\d{6}", os.path.basename(unsaved))
    assert not os.path.exists(unsaved)  # made by whoever writes into it
    temporary = cache_folder("gt")
    try:
        assert os.path.isdir(temporary) and not os.listdir(temporary)
        assert os.path.basename(temporary).startswith("d3human-build-")
    finally:
        os.rmdir(temporary)
