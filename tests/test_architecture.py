"""The layering rules of docs/architecture.md, checked on the real import graph."""

import pkgutil
from pathlib import Path
import tempfile

from tests.helpers import ROOT, run_python

import d3human_addon.core


def core_modules() -> list[str]:
    return sorted(info.name for info in pkgutil.walk_packages(
        d3human_addon.core.__path__, prefix="d3human_addon.core."))


def test_core_has_modules():
    assert "d3human_addon.core.errors" in core_modules()


def test_core_never_imports_bpy():
    code = f"""
        import importlib, sys
        for name in {core_modules()!r}:
            importlib.import_module(name)
        leaked = [m for m in sys.modules if m == "bpy" or m.startswith("bpy.")]
        assert not leaked, leaked
        print("ok")
    """
    result = run_python(code, blocked=("bpy",))
    assert result.returncode == 0, result.stderr
    assert "ok" in result.stdout


def test_blender_side_registers_without_torch():
    """With torch unimportable the add-on still registers and offers to install it."""
    code = """
        import importlib, pkgutil, sys
        import bpy
        import d3human_addon
        for sub in ("operators", "panels", "scene"):
            package = importlib.import_module("d3human_addon." + sub)
            for info in pkgutil.walk_packages(package.__path__, prefix=package.__name__ + "."):
                importlib.import_module(info.name)
        d3human_addon.register()
        from d3human_addon import dependencies, panels
        assert "torch" in dependencies.missing_modules()
        assert hasattr(bpy.types, "D3HUMAN_PT_main")

        class Layout:
            lines = []
            def box(self): return self
            def row(self): return self
            def column(self, **kw): return self
            def label(self, text="", icon=""): self.lines.append(text)
            def operator(self, idname, **kw): self.lines.append(idname)
        layout = Layout()
        assert panels.draw_dependency_notice(layout)
        assert "d3human.install_dependencies" in layout.lines
        d3human_addon.unregister()
        assert "torch" not in sys.modules
        print("ok")
    """
    result = run_python(code, blocked=("torch",),
                        env={"BLENDER_USER_RESOURCES": tempfile.mkdtemp()})
    assert result.returncode == 0, result.stderr
    assert "ok" in result.stdout


def test_the_add_on_installs_the_same_pins_as_the_setup():
    """The add-on's "Install dependencies" and `make` install the same --no-deps packages."""
    from d3human_addon import dependencies

    lines = Path(ROOT, "requirements-nodeps.txt").read_text().splitlines()
    pins = [line.strip() for line in lines if line.strip() and not line.startswith("#")]
    assert pins == dependencies.NO_DEPS_REQUIREMENTS
    commands = dependencies.install_commands("/site")
    assert commands[1][-len(pins) - 1:] == ["--no-deps", *pins]
