"""The add-on installs as an extension, registers cleanly and exposes its UI."""

import bpy
import pytest

PANELS = ["D3HUMAN_PT_main", "D3HUMAN_PT_input", "D3HUMAN_PT_reconstruct",
          "D3HUMAN_PT_result", "D3HUMAN_PT_cloth_swap"]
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
