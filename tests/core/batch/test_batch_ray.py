"""`d3human batch` on a local Ray instance (2 CPUs): failures reported without stopping the
others, retries, skipping finished sequences, resuming after the driver is killed or
interrupted."""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest
from tests.helpers import ROOT

from d3human_addon.cli import main as cli_main
from d3human_addon.core.batch.records import RECORD_NAME, is_finished
from d3human_addon.core.batch.summary import read_summary

from .conftest import EXIT_GRACE_S, SETTINGS, stop_leftovers, wait_for_no_processes_using

ray = pytest.importorskip("ray")

STAGES = ("template",)


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the in-process runs (the command reuses it)."""
    folder = tempfile.mkdtemp(prefix="d3b-", dir="/tmp")
    ray.init(num_cpus=2, include_dashboard=False, _temp_dir=folder, log_to_driver=False,
             configure_logging=False)
    yield
    ray.shutdown()
    left = stop_leftovers(folder)
    shutil.rmtree(folder, ignore_errors=True)
    assert not left, f"Ray processes left running: {left}"


def manifest_of(tmp_path, *lines):
    path = tmp_path / "manifest.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def batch_args(manifest, out, *extra):
    settings = [arg for item in SETTINGS for arg in ("--set", item)]
    return ["batch", str(manifest), "--out", str(out), "--stages", ",".join(STAGES),
            "--eval-samples", "2000", *settings, *extra]


def statuses(out):
    return {row["sequence"]: row for row in read_summary(out / "summary.csv")}


def run_batch_process(manifest, out, ray_dir, *extra):
    """The command in its own process group (Ctrl-C in a terminal reaches the whole group),
    with its own local Ray instance."""
    env = {**os.environ, "RAY_TMPDIR": ray_dir}
    return subprocess.Popen(
        [sys.executable, "-m", "d3human_addon.cli", *batch_args(manifest, out, *extra)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for(predicate, process, timeout=240.0):
    """Poll `predicate` while `process` runs; the process's output if it ended first."""
    deadline = time.monotonic() + timeout
    while process.poll() is None and time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    output = process.stdout.read() if process.poll() is not None else "(still running)"
    pytest.fail(f"condition not reached within {timeout} s: {output}")


def stop(process, sig) -> str:
    """Send `sig` to the process group (unless it has ended) and return its output."""
    if process.poll() is None:
        os.killpg(process.pid, sig)
    output, _ = process.communicate(timeout=120)
    return output


def test_killed_run_resumes_and_skips_what_finished(sequences, tmp_path, ray_temp_dir):
    manifest = manifest_of(tmp_path, str(sequences["anna"]),
                           str(sequences["carl"]), str(sequences["bob"]))
    out = tmp_path / "results"
    # One job at a time (2 CPUs each), so one sequence finishes while another is running.
    extra = ("--num-cpus", "2", "--cpus-per-job", "2", "--checkpoint-every", "5")
    process = run_batch_process(manifest, out, ray_temp_dir, *extra)
    try:
        wait_for(lambda: any(is_finished(out / n, STAGES) for n in ("anna", "bob")), process)
    finally:
        stop(process, signal.SIGKILL)  # the driver, and the Ray instance it started
    assert not wait_for_no_processes_using(ray_temp_dir, timeout=EXIT_GRACE_S)
    [done] = [n for n in ("anna", "bob") if is_finished(out / n, STAGES)]
    [other] = {"anna", "bob"} - {done}
    assert not (out / "summary.csv").exists()
    record = (out / done / RECORD_NAME).read_text()

    rerun = run_batch_process(manifest, out, ray_temp_dir, *extra)
    log = rerun.communicate(timeout=300)[0]
    assert rerun.returncode == 0, log
    rows = statuses(out)
    assert (rows[done]["status"], rows[other]["status"], rows["carl"]["status"]) == \
        ("skipped", "done", "failed"), log
    assert (out / done / RECORD_NAME).read_text() == record
    assert is_finished(out / other, STAGES)


def test_ctrl_c_keeps_a_checkpoint_and_the_rerun_finishes(sequences, tmp_path, ray_temp_dir):
    manifest = manifest_of(tmp_path, str(sequences["anna"]))
    out = tmp_path / "results"
    extra = ("--num-cpus", "2", "--cpus-per-job", "2", "--checkpoint-every", "5",
             "--set", "steps=60")
    checkpoint = out / "anna" / "checkpoint_template.pt"
    process = run_batch_process(manifest, out, ray_temp_dir, *extra)
    try:
        wait_for(checkpoint.exists, process)  # in the step loop, past its first checkpoint
    finally:
        log = stop(process, signal.SIGINT)
    assert process.returncode == 130, log
    assert "interrupted" in log
    row = statuses(out)["anna"]
    assert row["status"] == "failed" and row["error"].startswith("interrupted"), row
    assert checkpoint.exists() and not is_finished(out / "anna", STAGES)
    assert not wait_for_no_processes_using(ray_temp_dir, timeout=EXIT_GRACE_S)

    rerun = run_batch_process(manifest, out, ray_temp_dir, *extra)
    log = rerun.communicate(timeout=300)[0]
    assert rerun.returncode == 0, log
    assert statuses(out)["anna"]["status"] == "done"
    assert not checkpoint.exists() and is_finished(out / "anna", STAGES)


def test_failed_sequence_is_reported_and_finished_ones_are_skipped(
        local_ray, sequences, tmp_path, capsys):
    # One plain line, one JSON line with its own settings, one folder that cannot validate.
    manifest = manifest_of(
        tmp_path, str(sequences["anna"]), str(sequences["carl"]),
        json.dumps({"path": str(sequences["bob"]), "profile": "quick", "set": {"steps": 15}}))
    out = tmp_path / "results"
    assert cli_main(batch_args(manifest, out, "--cpus-per-job", "1")) == 0
    rows = statuses(out)
    assert list(rows) == ["anna", "carl", "bob"]  # manifest order
    for name in ("anna", "bob"):
        row = rows[name]
        assert (row["status"], row["device"], row["error"]) == ("done", "cpu", ""), row
        # A wall time in seconds, not a speed bound (a busy machine takes minutes).
        assert 0 < float(row["wall_s"]) < 3600
        assert 0 < float(row["cd_all_mm"]) < 100  # ground truth exists: scored
        assert is_finished(out / name, STAGES)
        assert (out / name / "frames" / "cloth_000005.ply").is_file()
    steps = json.loads((out / "bob" / "result.json").read_text())["timings"]["template"]
    assert steps["steps"] == 15  # the line's own setting won over --set steps=20
    carl = rows["carl"]
    assert carl["status"] == "failed" and "not a valid sequence folder" in carl["error"]
    assert "masks" in carl["error"] and "attempts" not in carl["error"]  # never retried
    printed = capsys.readouterr()
    assert "sequence  status" in printed.out and "2 done, 1 failed, 0 skipped" in printed.out
    assert "[failed]  carl" in printed.err and "[done]    anna" in printed.err

    # Again, strict: nothing runs for the finished ones, and the failure sets the exit code.
    before = {name: os.stat(out / name / "result.json").st_mtime_ns for name in ("anna", "bob")}
    started = time.perf_counter()
    assert cli_main(batch_args(manifest, out, "--strict")) == 1
    assert time.perf_counter() - started < 30
    rows2 = statuses(out)
    assert [rows2[n]["status"] for n in ("anna", "carl", "bob")] == ["skipped", "failed",
                                                                     "skipped"]
    for name in ("anna", "bob"):
        assert os.stat(out / name / "result.json").st_mtime_ns == before[name]
        assert rows2[name]["wall_s"] == "0.0"
        assert (rows2[name]["device"], rows2[name]["cd_all_mm"]) == \
            (rows[name]["device"], rows[name]["cd_all_mm"])


def test_failure_that_may_pass_is_retried_then_reported(local_ray, sequences, tmp_path):
    manifest = manifest_of(tmp_path, str(sequences["dora"]))
    out = tmp_path / "results"
    assert cli_main(batch_args(manifest, out, "--retries", "1")) == 0
    row = statuses(out)["dora"]
    assert row["status"] == "failed" and "(after 2 attempts)" in row["error"], row
    assert "masks" in row["error"] and "camera" in row["error"]
