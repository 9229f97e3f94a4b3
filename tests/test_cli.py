"""The `d3human` console script and its command contract."""

import os
import shutil
import subprocess
import sys

import pytest

from d3human_addon import cli


def test_console_script_is_installed():
    search = os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "")])
    exe = shutil.which("d3human", path=search)
    assert exe, "pip install -e . should install the d3human console script"
    result = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    for name in cli.COMMANDS:
        assert name in result.stdout


def test_every_command_parses_help_or_says_not_implemented(capsys):
    for name, module_name in cli.COMMANDS.items():
        if cli._load(module_name) is None:
            assert cli.main([name]) == 2
            assert "not implemented yet" in capsys.readouterr().err
        else:
            with pytest.raises(SystemExit) as exit_info:
                cli.main([name, "--help"])
            assert exit_info.value.code == 0


def test_no_command_prints_help(capsys):
    assert cli.main([]) == 2
    assert "usage" in capsys.readouterr().out


def test_export_refuses_an_unknown_format(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["export", str(tmp_path), "--format", "obj", "--out", str(tmp_path / "a.obj")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'obj'" in err and "'glb'" in err


def test_export_names_the_file_it_cannot_use(tmp_path, capsys):
    out = tmp_path / "avatar.glb"
    assert cli.main(["export", str(tmp_path / "nowhere"), "--format", "glb",
                     "--out", str(out)]) == 1
    assert str(tmp_path / "nowhere" / "result.json") in capsys.readouterr().err
    assert cli.main(["export", str(tmp_path), "--format", "fbx", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert str(out) in err and ".fbx" in err
    assert not list(tmp_path.iterdir())


def test_export_takes_an_influence_limit_only_for_an_engine_preset(tmp_path, capsys):
    out = tmp_path / "avatar.glb"
    assert cli.main(["export", str(tmp_path / "nowhere"), "--format", "glb", "--out",
                     str(out), "--max-influences", "4"]) == 1
    err = capsys.readouterr().err
    assert str(out) in err and "engine presets" in err and "unity_fbx" in err
    assert "Traceback" not in err
    assert cli.main(["export", str(tmp_path), "--format", "unreal_fbx", "--out",
                     str(out)]) == 1
    assert ".fbx" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["export", str(tmp_path), "--format", "unity_fbx", "--out",
                  str(tmp_path / "a.fbx"), "--max-influences", "6"])
    assert exit_info.value.code == 2
    assert "invalid choice: 6" in capsys.readouterr().err
    # A preset gets as far as the result folder.
    assert cli.main(["export", str(tmp_path / "nowhere"), "--format", "gltf_yup", "--out",
                     str(out), "--max-influences", "8"]) == 1
    assert str(tmp_path / "nowhere" / "result.json") in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
