"""The add-on installs as an extension, registers cleanly and exposes its UI."""

import bpy
import pytest

# In the order they are drawn: the workflow's.
PANELS = ["D3HUMAN_PT_main", "D3HUMAN_PT_input", "D3HUMAN_PT_reconstruct",
          "D3HUMAN_PT_result", "D3HUMAN_PT_cloth_swap", "D3HUMAN_PT_export"]
OPERATORS = ["install_dependencies", "check_environment", "validate_sequence", "import_video",
             "prepare_video", "import_part", "reconstruct", "cancel_reconstruction", "build_scene",
             "prepare_cloth", "export", "swap_garment", "apply_motion", "bone_map",
             "bone_map_from_bvh"]


def operator_exists(name: str) -> bool:
    try:
        getattr(bpy.ops.d3human, name).get_rna_type()
    except KeyError:
        return False
    return True


def d3human_types() -> list[str]:
    return sorted(name for name in dir(bpy.types) if name.startswith("D3HUMAN_")
                  or name == "D3HumanSceneSettings")


def test_panels_and_operators_exist(addon_module):
    for name in PANELS:
        panel = getattr(bpy.types, name)
        assert panel.bl_category == "Reconstruct"
        assert panel.bl_space_type == 'VIEW_3D'
    for name in OPERATORS:
        assert operator_exists(name), name
    assert hasattr(bpy.context.scene, "d3human")


class LayoutRecorder:
    """Stands in for the UILayout that only a window has (none in background mode): every
    property and operator a panel draws must exist, in every state of the job."""

    def __init__(self, calls):
        self.calls = calls

    def prop(self, data, name, **_):
        assert name in data.bl_rna.properties, name
        self.calls.append(("prop", name))

    def operator(self, idname, **_):
        assert operator_exists(idname.split(".", 1)[1]), idname
        self.calls.append(("operator", idname))
        return type("OperatorProperties", (), {})()

    def progress(self, **kw):
        self.calls.append(("progress", kw.get("text", "")))

    def __getattr__(self, name):  # label, separator, template_icon, row, column, box ...
        if name in ("row", "column", "box", "split"):
            return lambda *a, **k: self
        return lambda *a, **k: self.calls.append((name, k.get("text", "")))


@pytest.mark.parametrize("running", [False, True])
def test_every_panel_draws(addon_module, running):
    settings = bpy.context.scene.d3human
    settings.job_running, settings.job_total, settings.job_step = running, 100, 40
    settings.job_stage, settings.job_status = ("prepare" if running else "template"), "running"
    calls = []
    try:
        for name in PANELS:
            panel = getattr(bpy.types, name)
            panel.draw(type("Panel", (), {"layout": LayoutRecorder(calls)})(), bpy.context)
    finally:
        settings.job_running, settings.job_stage, settings.job_status = False, "", ""
    assert ("operator", "d3human.prepare_video") in calls
    assert ("prop", "device") in calls and ("prop", "overrides") in calls
    assert any(kind == "progress" for kind, _ in calls) == running


def test_panels_follow_the_workflow_and_settings_are_widgets(addon_module):
    import importlib

    panels = importlib.import_module(addon_module + ".panels")
    order = [cls.__name__ for cls in panels.CLASSES if issubclass(cls, bpy.types.Panel)]
    assert order == PANELS
    assert [getattr(bpy.types, name).bl_label for name in PANELS[1:]] == \
        ["Input", "Reconstruct", "Result", "Cloth & Swap", "Export"]
    props = bpy.context.scene.d3human.bl_rna.properties
    assert props["stages"].is_enum_flag
    assert {item.identifier for item in props["stages"].enum_items} == {"template", "detail"}
    for name, kind in (("template_steps", "INT"), ("detail_steps", "INT"),
                       ("resolution", "INT"), ("grid_cell", "FLOAT")):
        assert props[name].type == kind, name


def _texts():
    """(where, text) of every tooltip the add-on shows: operators, their properties, the
    scene settings and the preferences."""
    from bl_ext.user_default.d3human import preferences

    for name in OPERATORS:
        rna = getattr(bpy.ops.d3human, name).get_rna_type()
        yield name, rna.description
        for prop in rna.properties:
            yield f"{name}.{prop.identifier}", prop.description
    for owner in (bpy.context.scene.d3human.bl_rna,
                  preferences.D3HUMAN_AP_preferences.bl_rna):
        for prop in owner.properties:
            yield prop.identifier, prop.description


def test_tooltips_are_one_clean_line(addon_module):
    texts = list(_texts())
    assert len(texts) > 50
    for where, text in texts:
        assert "\n" not in text and "  " not in text, (where, text)
        assert ".py" not in text and "core/" not in text, (where, text)
    described = dict(texts)
    assert described["prepare_cloth"].startswith("Simulate the garments as cloth")


def test_result_panel_shows_the_newest_preview(addon_module, tmp_path, monkeypatch):
    import importlib
    import os

    import numpy as np

    previews = importlib.import_module(addon_module + ".panels.previews")
    now = [0.0]
    monkeypatch.setattr(previews, "_clock", lambda: now[0])
    assert previews.result_preview(str(tmp_path)) is None
    (tmp_path / "previews").mkdir()

    def overlay(name, age):
        image = bpy.data.images.new(name, 8, 8)
        image.pixels.foreach_set(np.ones(8 * 8 * 4, np.float32))
        path = tmp_path / "previews" / f"{name}.png"
        image.filepath_raw, image.file_format = str(path), 'PNG'
        image.save()
        os.utime(path, (age, age))

    now[0] += previews.RELIST_S  # the empty listing above is kept for a second
    overlay("overlay_000003", 1000)
    first = previews.result_preview(str(tmp_path))
    assert first is not None and previews.result_preview(str(tmp_path)) == first  # loaded once
    collection = previews._previews["collection"]
    (first_key,) = collection
    assert first_key.startswith(str(tmp_path / "previews" / "overlay_000003.png:"))
    overlay("overlay_000001", 2000)  # a later stage's preview, of an earlier frame
    now[0] += previews.RELIST_S / 2
    assert previews.result_preview(str(tmp_path)) == first  # not listed again yet
    assert list(collection) == [first_key]
    now[0] += previews.RELIST_S / 2
    newer = previews.result_preview(str(tmp_path))
    (newer_key,) = collection  # the old one released
    assert newer_key.startswith(str(tmp_path / "previews" / "overlay_000001.png:"))
    assert collection[newer_key] == newer


def test_register_unregister_three_times_leaves_nothing(addon_module):
    registered = d3human_types()
    assert len(registered) >= len(PANELS) + 1
    for _ in range(3):
        bpy.ops.preferences.addon_disable(module=addon_module)
        assert d3human_types() == []
        assert not hasattr(bpy.types.Scene, "d3human")
        assert not any(operator_exists(name) for name in OPERATORS)
        bpy.ops.preferences.addon_enable(module=addon_module)
        assert d3human_types() == registered


def test_check_environment_reports_torch(addon_module):
    assert bpy.ops.d3human.check_environment() == {'FINISHED'}
    report = bpy.context.scene.d3human.environment_report
    assert "Python 3." in report
    assert "torch" in report and "CUDA" in report and "nvdiffrast" in report


def test_install_dependencies_needs_online_access(addon_module):
    if bpy.app.online_access:
        pytest.skip("online access is allowed in this Blender")
    assert not bpy.ops.d3human.install_dependencies.poll()


def test_scene_settings_are_saved_with_the_blend(addon_module, tmp_path):
    bpy.context.scene.d3human.sequence_dir = "/data/seq"
    path = str(tmp_path / "settings.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.context.scene.d3human.sequence_dir = ""
    bpy.ops.wm.open_mainfile(filepath=path)
    assert bpy.context.scene.d3human.sequence_dir == "/data/seq"
