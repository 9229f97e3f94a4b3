"""The parts of `d3human batch` that need no Ray: manifest, completion, summary, messages."""

import json

import pytest
from tests.helpers import run_python

from d3human_addon.core.batch.driver import (Attempt, BatchSettings, judge, resolve_resources,
                                             skipped_row)
from d3human_addon.core.batch.manifest import Entry, read_manifest
from d3human_addon.core.batch.records import is_complete, is_finished, write_record
from d3human_addon.core.batch.summary import (HEADER, Row, format_table, read_summary,
                                              write_summary)
from d3human_addon.core.errors import ConfigError, InputError


def write_manifest(folder, *lines):
    path = folder / "manifest.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_manifest_plain_and_json_lines(tmp_path):
    path = write_manifest(
        tmp_path, "# three captures", "", "seqs/anna",
        '{"path": "/data/bob", "profile": "standard",'
        ' "set": {"steps": 40, "grid": {"cell": 0.03}}}',
        '{"path": "carl", "set": ["grid.margin=0.09"], "stages": ["template"]}')
    entries = read_manifest(path, profile="quick", stages="template,detail",
                            overrides={"steps": 10, "grid": {"margin": 0.1}})
    assert [e.name for e in entries] == ["anna", "bob", "carl"]
    anna, bob, carl = entries
    assert anna.path == (tmp_path / "seqs" / "anna").resolve()  # relative to the manifest
    assert str(bob.path) == "/data/bob" and bob.line == 4
    assert (anna.profile, bob.profile) == ("quick", "standard")
    assert anna.stages == ("template", "detail") and carl.stages == ("template",)
    # The line's own settings go on top of the command's, table by table.
    assert anna.overrides == {"steps": 10, "grid": {"margin": 0.1}}
    assert bob.overrides == {"steps": 40, "grid": {"margin": 0.1, "cell": 0.03}}
    assert carl.overrides == {"steps": 10, "grid": {"margin": 0.09}}


@pytest.mark.parametrize("line, message", [
    ('{"path": "a", "steps": 3}', "unknown key"),
    ('{"profile": "quick"}', "'path'"),
    ('{"path": "a", "set": 5}', "'set'"),
    ('{"path": "a", "stages": ""}', "'stages'"),
    ('{"path": "a",', "not a valid JSON"),
    ('["a"]', None),
])
def test_manifest_line_errors_name_the_line(tmp_path, line, message):
    path = write_manifest(tmp_path, "ok", line)
    if message is None:  # a line that is not JSON at all is a folder name
        assert [e.name for e in read_manifest(path)] == ["ok", '["a"]']
        return
    with pytest.raises(InputError, match="line 2") as info:
        read_manifest(path)
    assert message in str(info.value)


def test_manifest_refuses_two_folders_with_one_name(tmp_path):
    path = write_manifest(tmp_path, "x/seq", "y/seq")
    with pytest.raises(InputError, match="'seq' is already used on line 1"):
        read_manifest(path)


def test_empty_or_missing_manifest(tmp_path):
    with pytest.raises(InputError, match="lists no sequence"):
        read_manifest(write_manifest(tmp_path, "# nothing"))
    with pytest.raises(InputError, match="cannot read manifest"):
        read_manifest(tmp_path / "absent.txt")


def finished_stage(folder, name):
    info_path = folder / "result.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError):
        info = {"format": "d3human-result", "timings": {}}
    info["timings"][name] = {"total_s": 1.0}
    info_path.write_text(json.dumps(info))
    (folder / f"stage_{name}.done").write_text("done\n")


def test_completion_needs_every_requested_stage(tmp_path):
    folder = tmp_path / "r"
    folder.mkdir()
    assert not is_complete(folder, ("template",))
    (folder / "result.json").write_text("{not json")
    assert not is_complete(folder, ("template",))
    finished_stage(folder, "template")
    assert is_complete(folder, ("template",))
    assert not is_complete(folder, ("template", "detail"))
    (folder / "stage_detail.done").write_text("done\n")  # marker without its result entry
    assert not is_complete(folder, ("template", "detail"))
    finished_stage(folder, "detail")
    assert is_complete(folder, ("template", "detail"))
    # Finished for a batch also needs the batch record written after the evaluation.
    assert not is_finished(folder, ("template",))
    write_record(folder, {"status": "done", "device": "cpu"})
    assert is_finished(folder, ("template",))


def test_summary_csv_round_trip(tmp_path):
    rows = [Row("anna", "done", 12.345, "cpu", "", 7.126),
            Row("bob", "failed", 0.2, "cpu", "bad folder (2 error(s)):\n  masks: missing\n"
                "  camera.json: \"K\" is not 3x3"),
            Row("carl", "skipped", 0.0, "cuda:0 (NVIDIA H100)", "", None)]
    path = tmp_path / "out" / "summary.csv"
    write_summary(path, rows)
    assert path.read_text().splitlines()[0] == "sequence,status,wall_s,device,error,cd_all_mm"
    back = read_summary(path)
    assert tuple(back[0]) == HEADER
    assert back[0] == {"sequence": "anna", "status": "done", "wall_s": "12.3",
                       "device": "cpu", "error": "", "cd_all_mm": "7.13"}
    assert back[1]["error"] == ('bad folder (2 error(s)): masks: missing; '
                                'camera.json: "K" is not 3x3')
    assert back[2]["cd_all_mm"] == "" and back[2]["device"] == "cuda:0 (NVIDIA H100)"
    assert [p.name for p in path.parent.iterdir()] == ["summary.csv"]  # no temporary left


def test_table_is_aligned_and_cuts_long_errors():
    rows = [Row("a", "done", 1.0, "cpu", "", 3.0), Row("bbbb", "failed", error="x" * 200)]
    lines = format_table(rows, error_width=20).splitlines()
    assert lines[0].split() == list(HEADER)
    assert "x" * 17 + "..." in lines[2] and "x" * 18 not in lines[2]
    assert lines[1].index("done") == lines[2].index("failed")


def test_batch_without_ray_names_the_install_command(tmp_path):
    manifest = write_manifest(tmp_path, "seq")
    code = f"""
        import sys
        from d3human_addon.cli import main
        import d3human_addon.core.batch  # importable without Ray
        sys.exit(main(["batch", {str(manifest)!r}, "--out", {str(tmp_path / "out")!r}]))
    """
    result = run_python(code, blocked=("ray",), timeout=120)
    assert result.returncode == 1, result.stderr
    assert "pip install 'd3human[batch]'" in result.stderr
    assert "Traceback" not in result.stderr


class FakeRay:
    """Stands in for the ray module where only `nodes()` is asked."""

    def __init__(self, *resources):
        self.resources = resources

    def nodes(self):
        return [{"Alive": True, "Resources": r} for r in self.resources] + \
            [{"Alive": False, "Resources": {"CPU": 64.0, "GPU": 8.0}}]


def test_resources_default_to_a_gpu_when_the_cluster_has_one():
    cpu_only, with_gpu = FakeRay({"CPU": 2.0}), FakeRay({"CPU": 2.0}, {"CPU": 8.0, "GPU": 1.0})
    assert resolve_resources(cpu_only, BatchSettings()) == (1.0, 0.0)
    assert resolve_resources(with_gpu, BatchSettings(cpus_per_job=4)) == (4.0, 1.0)
    assert resolve_resources(with_gpu, BatchSettings(gpus_per_job=0)) == (1.0, 0)
    assert resolve_resources(with_gpu, BatchSettings(gpus_per_job=0.5)) == (1.0, 0.5)


@pytest.mark.parametrize("settings", [BatchSettings(cpus_per_job=3),
                                      BatchSettings(gpus_per_job=2),
                                      BatchSettings(cpus_per_job=4, gpus_per_job=1)])
def test_resources_no_live_node_can_offer_are_refused(settings):
    # (a dead node with plenty does not count; Ray would wait for ever)
    with pytest.raises(ConfigError, match="no node of the Ray cluster"):
        resolve_resources(FakeRay({"CPU": 2.0}, {"CPU": 2.0, "GPU": 1.0}), settings)


def test_finished_folder_gives_a_skipped_row_with_the_earlier_device_and_cd(tmp_path):
    entry = Entry(tmp_path / "seqs" / "anna", "anna", "quick", ("template",))
    folder = tmp_path / "results" / "anna"
    folder.mkdir(parents=True)
    assert skipped_row(entry, tmp_path / "results") is None
    finished_stage(folder, "template")
    assert skipped_row(entry, tmp_path / "results") is None  # no batch record yet
    write_record(folder, {"status": "done", "device": "cuda:0 (NVIDIA H100)",
                          "cd_all_mm": 6.5})
    assert skipped_row(entry, tmp_path / "results") == \
        Row("anna", "skipped", 0.0, "cuda:0 (NVIDIA H100)", "", 6.5)


def test_only_retryable_failures_are_tried_again_up_to_the_limit(tmp_path):
    entry = Entry(tmp_path / "anna", "anna", "quick", ("template",))
    failed = {"status": "failed", "wall_s": 2.0, "device": "cpu", "cd_all_mm": None,
              "error": "OptimizationError: the surface vanished", "retryable": True}
    attempt = Attempt(entry, 1, 0.0)
    first = judge(attempt, failed, retries=1)
    assert first.row is None and "attempt 1 failed" in first.message
    attempt.number += 1
    second = judge(attempt, failed, retries=1)
    assert second.row == Row("anna", "failed", 4.0, "cpu",
                             "OptimizationError: the surface vanished (after 2 attempts)")
    invalid = dict(failed, retryable=False, error="not a valid sequence folder")
    assert judge(Attempt(entry, 1, 0.0), invalid, retries=3).row.error == \
        "not a valid sequence folder"
    done = dict(failed, status="done", error="", cd_all_mm=7.5, device="cuda:0 (X)")
    assert judge(Attempt(entry, 1, 0.0), done, retries=0).row == \
        Row("anna", "done", 2.0, "cuda:0 (X)", "", 7.5)
