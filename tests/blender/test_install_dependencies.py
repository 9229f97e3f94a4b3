"""Install Dependencies in the installed extension: pip runs as a background task that the
timer poller follows, the panel shows progress and Cancel, and on failure pip's reason and
the log, which lives in the user's own folder. Only a local wheel folder is used."""

import os
import stat
import sys
import time

import bpy
import pytest
from tests.test_dependencies import blender_python, wheels  # noqa: F401 - fixtures


def modules(addon_module):
    """The extension's own dependencies, environment operators and panels: its state is
    the one its panels draw."""
    return (sys.modules[addon_module + ".dependencies"],
            sys.modules[addon_module + ".operators.environment"],
            sys.modules[addon_module + ".panels"])


class Recorder:
    """Records what a draw function puts on a layout."""

    def __init__(self):
        self.calls = []

    def operator(self, idname, **_):
        getattr(bpy.ops.d3human, idname.split(".", 1)[1]).get_rna_type()  # exists
        self.calls.append(("operator", idname))

    def __getattr__(self, name):  # label, progress, column, ...
        if name in ("row", "column", "box"):
            return lambda *a, **k: self
        return lambda *a, **k: self.calls.append((name, k.get("text", "")))


@pytest.fixture
def install_state(addon_module, tmp_path):
    """A fresh installation state; sys.path as it was afterwards."""
    dependencies = modules(addon_module)[0]
    saved_path = list(sys.path)
    dependencies.INSTALL = dependencies.InstallState()
    yield dependencies
    dependencies.INSTALL = dependencies.InstallState()
    sys.path[:] = saved_path


def options(dependencies, tmp_path, wheels, python, requirements):
    return dependencies.InstallOptions(
        site_dir=str(tmp_path / "site"), log_path=str(tmp_path / "logs" / "install.log"),
        requirements=tuple(requirements), no_deps=(),
        index_options=("--no-index", "--find-links", str(wheels)), python=python)


def test_install_runs_in_the_background_and_the_panel_follows_it(
        addon_module, install_state, tmp_path, wheels, blender_python):
    dependencies, environment, panels = modules(addon_module)
    numpy_file = sys.modules["numpy"].__file__
    task = dependencies.DependencyInstall(
        options(dependencies, tmp_path, wheels, blender_python, ["d3h-plain"]))
    environment.start_install(task, synchronous=False)
    assert dependencies.INSTALL.running
    drawn = Recorder()
    panels.draw_install_state(drawn)
    assert ("operator", "d3human.cancel_install_dependencies") in drawn.calls
    assert any(kind == "progress" for kind, _ in drawn.calls)
    deadline = time.monotonic() + 120
    while environment.poll_install() is not None:
        assert time.monotonic() < deadline, dependencies.INSTALL.message
        time.sleep(0.1)
    state = dependencies.INSTALL
    assert not state.running and not state.error, state.error
    assert state.message == "installed 1 package(s)" and state.step == state.total
    site = str(tmp_path / "site")
    assert sys.path[-1] == site  # after Blender's own paths
    assert sys.modules["numpy"].__file__ == numpy_file
    import numpy

    assert numpy.__file__ == numpy_file


def test_a_refused_install_shows_pips_reason_and_the_log(
        addon_module, install_state, tmp_path, wheels, blender_python):
    dependencies, environment, panels = modules(addon_module)
    task = dependencies.DependencyInstall(
        options(dependencies, tmp_path, wheels, blender_python, ["d3h-needs-numpy2"]))
    with pytest.raises(dependencies.InstallError, match="numpy>=2"):
        environment.start_install(task, synchronous=True)
    state = dependencies.INSTALL
    assert not state.running and "pip refused" in state.error
    drawn = Recorder()
    panels.draw_install_state(drawn)
    texts = [text for kind, text in drawn.calls if kind == "label"]
    assert texts[0] == state.error and len(texts) > 2
    assert any("numpy" in text for text in texts[1:-1])  # pip's own lines
    assert texts[-1] == "Full log: " + str(tmp_path / "logs" / "install.log")
    assert str(tmp_path / "site") not in sys.path
    # The add-on's preferences show the same, under their Install button.
    preferences = sys.modules[addon_module + ".preferences"].D3HUMAN_AP_preferences
    in_preferences = Recorder()
    preferences.draw(type("Preferences", (), {"layout": in_preferences})(), bpy.context)
    assert ("operator", "d3human.install_dependencies") in in_preferences.calls
    assert ("label", "Full log: " + str(tmp_path / "logs" / "install.log")) in \
        in_preferences.calls


def test_operator_errors_are_logged_in_the_users_own_folder(addon_module):
    base = sys.modules[addon_module + ".operators.base"]
    try:
        raise ValueError("a failure to log")
    except ValueError:
        where = base._log_traceback()
    assert where == base.log_path()
    user = os.path.realpath(bpy.utils.resource_path('USER'))
    assert os.path.commonpath([os.path.realpath(where), user]) == user
    assert stat.S_IMODE(os.stat(os.path.dirname(where)).st_mode) == 0o700
    assert stat.S_IMODE(os.stat(where).st_mode) == 0o600
    assert "ValueError: a failure to log" in open(where, encoding="utf-8").read()
