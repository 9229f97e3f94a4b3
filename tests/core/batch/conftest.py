"""Sequences for the batch tests: two good copies of one tiny synthetic sequence, one broken."""

import json
import os
import shutil
import signal
import tempfile
import time

import numpy as np
import pytest

from d3human_addon.cli import main as cli_main

# CI-sized stage 1 (coarse grid, small images) with very few steps: the batch machinery is
# under test here, not the reconstruction's accuracy.
SETTINGS = ["resolution=80", "frames_per_step=2", "grid.cell=0.03", "grid.margin=0.09",
            "steps=20"]


@pytest.fixture(scope="session")
def sequences(tmp_path_factory):
    """{"anna": good, "bob": good, "carl": masks/ removed, "dora": camera misses the person}."""
    pytest.importorskip("bpy")
    root = tmp_path_factory.mktemp("batch_sequences")
    code = cli_main(["synth", str(root / "anna"), "--garment", "tshirt-shorts", "--frames", "6",
                     "--resolution", "80", "--samples", "4", "--motion", "turn"])
    assert code == 0
    for name in ("bob", "carl", "dora"):
        shutil.copytree(root / "anna", root / name)
    shutil.rmtree(root / "carl" / "masks")
    camera = json.loads((root / "dora" / "camera.json").read_text())
    world_to_camera = np.asarray(camera["world_to_camera"], float)
    world_to_camera[0, 3] += 1.0  # a camera from another shot: the person lands beside the masks
    camera["world_to_camera"] = world_to_camera.tolist()
    (root / "dora" / "camera.json").write_text(json.dumps(camera))
    return {name: root / name for name in ("anna", "bob", "carl", "dora")}


# Seconds Ray's processes get to exit after a shutdown or a kill. Workers that imported torch
# and the body model took over 20 s to go on a loaded 2-core machine, and once over 60 s.
EXIT_GRACE_S = 120.0


def stop_leftovers(marker: str) -> list[int]:
    """Wait for the processes using `marker` to exit; SIGKILL those that do not, so a
    failing test leaks nothing. Returns the pids that had to be killed."""
    leftovers = wait_for_no_processes_using(marker, timeout=EXIT_GRACE_S)
    for pid in leftovers:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return leftovers


@pytest.fixture
def ray_temp_dir():
    """A short folder for Ray's sockets (a Unix socket path is limited to ~107 bytes); any
    process still using it afterwards is stopped by pid and fails the test."""
    folder = tempfile.mkdtemp(prefix="d3b-", dir="/tmp")
    yield folder
    leftovers = stop_leftovers(folder)
    shutil.rmtree(folder, ignore_errors=True)
    assert not leftovers, f"processes left running: {leftovers}"


def processes_using(marker: str) -> list[int]:
    """Pids of processes whose command line or environment mentions `marker`."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as fh:
                text = fh.read()
            with open(f"/proc/{entry}/environ", "rb") as fh:
                text += fh.read()
        except OSError:
            continue
        if marker.encode() in text:
            found.append(int(entry))
    return found


def wait_for_no_processes_using(marker: str, timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    while True:
        left = processes_using(marker)
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.5)
