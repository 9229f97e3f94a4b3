"""The layering rules of docs/architecture.md, checked on the real import graph."""

import pkgutil
from pathlib import Path
import tempfile

from tests.helpers import ROOT, run_python
from tests.import_graph import (describe, import_edges, module_names, package_of,
                                strongly_connected)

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


def _graph(node_of):
    edges = import_edges(Path(ROOT), "d3human_addon")
    nodes = {node_of(m) for m in module_names(Path(ROOT), "d3human_addon")}
    pairs = {(node_of(e.source), node_of(e.target)) for e in edges}
    return strongly_connected(nodes, {(a, b) for a, b in pairs if a != b}), edges


def test_no_import_cycle_between_packages():
    """Packages (core.io, core.body, core.recon.template, ...) import each other one way,
    counting imports inside functions too. The modules directly in d3human_addon/ (the
    add-on's register/CLI/preferences shell) are each a node of their own."""
    modules = module_names(Path(ROOT), "d3human_addon")

    def node_of(module):
        return package_of(module, modules, shell="d3human_addon")

    cycles, edges = _graph(node_of)
    assert not cycles, "import cycles between packages:\n" + describe(cycles, edges, node_of)


def test_no_import_cycle_between_modules():
    """No two modules import each other, directly or round a loop, at module level or
    inside functions (a function-level import hides a loop; it does not remove it)."""
    cycles, edges = _graph(lambda module: module)
    assert not cycles, "import cycles between modules:\n" + describe(cycles, edges,
                                                                     lambda module: module)


def test_the_import_graph_sees_relative_and_function_level_imports(tmp_path):
    """The graph reader on a toy tree: a function-level relative import closing a loop,
    a package __init__, and an import of a name (not a module) from a package."""
    files = {
        "toy/__init__.py": "",
        "toy/a/__init__.py": "from .x import f\n",
        "toy/a/x.py": "def f():\n    from ..b import y\n",
        "toy/b/__init__.py": "",
        "toy/b/y.py": "from toy.a import f\nimport toy.b\n",
        "toy/shell.py": "from .a.x import f\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    edges = import_edges(tmp_path, "toy")
    found = {(e.source, e.target, e.module_level) for e in edges}
    assert found == {("toy.a", "toy.a.x", True), ("toy.a.x", "toy.b.y", False),
                     ("toy.b.y", "toy.a", True), ("toy.b.y", "toy.b", True),
                     ("toy.shell", "toy.a.x", True)}
    modules = module_names(tmp_path, "toy")
    node = {m: package_of(m, modules, shell="toy") for m in modules}
    assert node["toy.shell"] == "toy.shell" and node["toy.a.x"] == "toy.a"
    pairs = {(node[e.source], node[e.target]) for e in edges} - {(n, n) for n in node.values()}
    assert strongly_connected(set(node.values()), pairs) == [["toy.a", "toy.b"]]
    assert strongly_connected(set(modules), {(e.source, e.target) for e in edges}) == [
        ["toy.a", "toy.a.x", "toy.b.y"]]

