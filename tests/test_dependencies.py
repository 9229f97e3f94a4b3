"""Install Dependencies against a local wheel folder (never the network): only what Blender
lacks lands in the private folder, Blender's numpy is never replaced nor shadowed."""

import base64
import hashlib
import os
import subprocess
import sys
import sysconfig
import zipfile

import numpy
import pytest

from d3human_addon import dependencies
from d3human_addon.core.tasks import Cancelled
from d3human_addon.dependencies import (DependencyInstall, InstallError, InstallOptions,
                                        InstallState, distributions_on)


def make_wheel(folder, name, version, requires=()):
    """A pure-Python wheel of one module `name` (dashes as underscores) with __version__."""
    module = name.replace("-", "_")
    info = f"{module}-{version}.dist-info"
    files = {
        f"{module}/__init__.py": f"__version__ = {version!r}\n",
        f"{info}/METADATA": f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n"
                            + "".join(f"Requires-Dist: {r}\n" for r in requires),
        f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: tests\nRoot-Is-Purelib: true\n"
                         "Tag: py3-none-any\n",
    }
    record = []
    for path, text in files.items():
        digest = hashlib.sha256(text.encode()).digest()
        encoded = base64.urlsafe_b64encode(digest).rstrip(b"=").decode()
        record.append(f"{path},sha256={encoded},{len(text.encode())}")
    files[f"{info}/RECORD"] = "\n".join(record + [f"{info}/RECORD,,"]) + "\n"
    with zipfile.ZipFile(folder / f"{module}-{version}-py3-none-any.whl", "w") as archive:
        for path, text in files.items():
            archive.writestr(path, text)


@pytest.fixture(scope="module")
def wheels(tmp_path_factory):
    """A wheel folder that offers a numpy 2, so only the constraints keep pip off it."""
    folder = tmp_path_factory.mktemp("wheels")
    make_wheel(folder, "numpy", "2.0.0")
    make_wheel(folder, "d3h-plain", "1.0")
    make_wheel(folder, "d3h-uses-numpy", "1.0", ["numpy>=1.20", "d3h-plain"])
    make_wheel(folder, "d3h-needs-numpy2", "1.0", ["numpy>=2"])
    make_wheel(folder, "d3h-loose", "1.0", ["d3h-not-offered"])  # installed --no-deps
    return folder


@pytest.fixture(scope="module")
def blender_python(tmp_path_factory):
    """Stands in for Blender's Python: a venv that sees this one's packages (numpy, pip) as
    its own bundled ones. Whatever a pip run here might install outside --target would land
    in this throwaway venv, never in the project's."""
    root = tmp_path_factory.mktemp("blender")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True)
    python = root / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    with open(os.path.join(purelib, "host.pth"), "w") as fh:
        fh.write(sysconfig.get_paths()["purelib"] + "\n")
    return str(python)


def options_for(tmp_path, wheels, python, requirements, no_deps=()):
    return InstallOptions(site_dir=str(tmp_path / "site"),
                          log_path=str(tmp_path / "logs" / "install.log"),
                          requirements=tuple(requirements), no_deps=tuple(no_deps),
                          index_options=("--no-index", "--find-links", str(wheels)),
                          python=python)


def numpy_seen_with(site_dir, python=sys.executable, first=False):
    """(version, file) of the numpy a fresh interpreter imports with `site_dir` on its path
    (appended as the add-on does, or first)."""
    where = "sys.path.insert(0, site)" if first else "sys.path.append(site)"
    code = f"import sys; site = {str(site_dir)!r}; {where}; import numpy; " \
           "print(numpy.__version__); print(numpy.__file__)"
    out = subprocess.run([python, "-c", code], capture_output=True, text=True, check=True)
    return tuple(out.stdout.split())


def test_only_what_blender_lacks_is_installed(tmp_path, wheels, blender_python):
    options = options_for(tmp_path, wheels, blender_python, ["d3h-uses-numpy"],
                          no_deps=["d3h-loose==1.0"])
    task = DependencyInstall(options)
    assert task.bundled["numpy"] == numpy.__version__  # read from the numpy in use
    task.run()
    site = tmp_path / "site"
    assert distributions_on([str(site)]) == {"d3h-uses-numpy": "1.0", "d3h-plain": "1.0",
                                             "d3h-loose": "1.0"}
    assert not any(p.name.startswith("numpy") for p in site.iterdir())
    constraints = (tmp_path / "logs" / "install.log.constraints.txt").read_text().split()
    assert f"numpy=={numpy.__version__}" in constraints
    assert numpy_seen_with(site) == (numpy.__version__, numpy.__file__)
    events = task.drain()
    assert events[-1].kind == "done" and "installed 3 package(s)" in events[-1].message
    assert any(e.kind == "progress" and e.message.startswith("resolving") for e in events)
    assert "--dry-run" in (tmp_path / "logs" / "install.log").read_text()

    again = DependencyInstall(options)  # what the folder holds already is not fetched again
    again.run()
    assert again.installed == [] and again.drain()[-1].message == "nothing to install"


def test_a_package_that_needs_numpy_2_is_refused(tmp_path, wheels, blender_python):
    options = options_for(tmp_path, wheels, blender_python, ["d3h-plain", "d3h-needs-numpy2"])
    task = DependencyInstall(options)
    with pytest.raises(InstallError) as info:
        task.run()
    message = str(info.value)
    assert "pip refused" in message and "numpy>=2" in message
    assert f"numpy=={numpy.__version__}" in message and options.log_path in message
    site = tmp_path / "site"
    assert list(site.iterdir()) == []  # nothing installed, d3h-plain neither
    assert "ResolutionImpossible" in open(options.log_path).read()
    state = InstallState()
    state.reset(task)
    for event in task.drain():
        state.apply(event)
    assert state.error.startswith("InstallError: pip refused")
    assert any("numpy" in line for line in state.log_tail)


def test_a_second_numpy_left_by_an_earlier_install_is_removed(tmp_path, wheels,
                                                                blender_python):
    site = tmp_path / "site"
    subprocess.run([blender_python, "-m", "pip", "install", "--no-index", "--find-links",
                    str(wheels), "--target", str(site), "--no-deps", "--quiet",
                    "--disable-pip-version-check", "numpy==2.0.0"], check=True)
    assert numpy_seen_with(site, first=True)[0] == "2.0.0"  # it would shadow Blender's
    DependencyInstall(options_for(tmp_path, wheels, blender_python, ["d3h-plain"])).run()
    assert distributions_on([str(site)]) == {"d3h-plain": "1.0"}
    assert sorted(p.name for p in site.iterdir()) == ["d3h_plain", "d3h_plain-1.0.dist-info"]
    assert numpy_seen_with(site, first=True) == (numpy.__version__, numpy.__file__)
    assert "removed copies of bundled packages" in (tmp_path / "logs" / "install.log") \
        .read_text()


def test_cancel_stops_pip_and_installs_nothing(tmp_path, wheels, blender_python):
    task = DependencyInstall(options_for(tmp_path, wheels, blender_python, ["d3h-plain"]))
    task.cancel()
    with pytest.raises(Cancelled, match="cancelled while resolving"):
        task.run()
    assert task.drain()[-1].kind == "cancelled"
    assert list((tmp_path / "site").iterdir()) == []


def test_the_private_folder_goes_after_blenders_paths(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "path", list(sys.path))
    dependencies.add_to_path(str(tmp_path))
    dependencies.add_to_path(str(tmp_path))
    assert sys.path[-1] == str(tmp_path) and sys.path.count(str(tmp_path)) == 1


def test_plan_skips_bundled_and_already_installed_packages():
    report = {"install": [{"metadata": {"name": "Numpy", "version": "2.0.0"}},
                          {"metadata": {"name": "torch", "version": "2.8.0"}},
                          {"metadata": {"name": "Typing_Extensions", "version": "4.16.0"}}]}
    resolved, no_deps = dependencies.plan_install(
        report, ["mediapipe==0.10.14", "attrs==24.2.0", "requests==2.0"],
        bundled={"numpy": "1.26.4", "requests": "2.31.0"},
        in_target={"torch": "2.8.0", "mediapipe": "0.10.13"})
    assert resolved == ["typing-extensions==4.16.0"]
    assert no_deps == ["mediapipe==0.10.14", "attrs==24.2.0"]


def test_constraints_pin_bundled_versions_over_tested_ones():
    lines = dependencies.constraint_lines({"numpy": "1.26.0", "requests": "2.31.0"})
    assert "numpy==1.26.0" in lines and "requests==2.31.0" in lines
    assert "torch==2.8.0" in lines
    assert not any(line.startswith("numpy==1.26.4") for line in lines)
