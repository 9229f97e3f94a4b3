"""`d3human validate` on each class of hostile sequence folder, in a fresh interpreter: exit
1, the file and the reason named, no traceback, under 10 s (of CPU) and 300 MB, the folder
left exactly as it was (validate writes nothing)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.core.hostile.test_inputs import _jpeg
from tests.core.hostile.test_npz_pickle import add_huge_shape, add_zero_bomb
from tests.core.io.io_testkit import make_sequence
from tests.helpers import ROOT

MAX_SECONDS, MAX_MB = 10.0, 300
# The CLI run by a wrapper that reports its own CPU seconds and peak memory (kB) on the last
# line of stderr: VmHWM where /proc has it (ru_maxrss survives exec, so it would count the
# forking pytest). CPU time, not wall time, so that a busy machine does not fail the bound;
# a hang is caught by the subprocess timeout.
MEASURED = ("import resource, runpy, sys\n"
            "sys.argv = ['d3human', *sys.argv[1:]]\n"
            "code = 0\n"
            "try:\n"
            "    runpy.run_module('d3human_addon.cli', run_name='__main__')\n"
            "except SystemExit as exc:\n"
            "    code = exc.code\n"
            "try:\n"
            "    peak = next(int(line.split()[1]) for line in open('/proc/self/status')\n"
            "                if line.startswith('VmHWM:'))\n"
            "except OSError:\n"
            "    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
            "usage = resource.getrusage(resource.RUSAGE_SELF)\n"
            "print('cpu_s peak_kb', usage.ru_utime + usage.ru_stime, peak, file=sys.stderr)\n"
            "sys.exit(code)\n")


def _bomb(seq: Path) -> str:
    (seq / "motion.npz").unlink()
    add_zero_bomb(seq / "motion.npz")
    return "motion.npz"


def _huge_shape(seq: Path) -> str:
    (seq / "motion.npz").unlink()
    add_huge_shape(seq / "motion.npz")
    return "motion.npz"


def _jpeg_claiming_144_mp(seq: Path) -> str:
    (seq / "images" / "000001.png").write_bytes(_jpeg(12000, 12000))
    return "images/000001.png"


def _fifo_frame(seq: Path) -> str:
    (seq / "masks" / "000002.png").unlink()
    os.mkfifo(seq / "masks" / "000002.png")
    return "masks/000002.png"


def _frames_claimed(seq: Path) -> str:
    meta = json.loads((seq / "sequence.json").read_text())
    (seq / "sequence.json").write_text(json.dumps({**meta, "frames": 10 ** 9}))
    return "sequence.json"


def _camera_garbage(seq: Path) -> str:
    (seq / "camera.json").write_text(json.dumps({"K": [[1e308, 0]], "world_to_camera": "x"}))
    return "camera.json"


CASES = {"npz bomb": _bomb, "npz huge shape": _huge_shape, "jpeg as png": _jpeg_claiming_144_mp,
         "fifo frame": _fifo_frame, "frame count": _frames_claimed,
         "camera": _camera_garbage}


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.lstat().st_size, p.lstat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("case", list(CASES))
def test_validate_refuses_in_bounded_time_and_memory(tmp_path, case):
    if case == "fifo frame" and not hasattr(os, "mkfifo"):
        pytest.skip("needs POSIX FIFOs")
    seq = make_sequence(tmp_path / "seq")
    named = CASES[case](seq)
    before = _snapshot(seq)
    done = subprocess.run([sys.executable, "-c", MEASURED, "validate", str(seq)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    text = done.stdout + done.stderr
    assert done.returncode == 1, text
    assert "Traceback" not in text
    assert named in text, text
    seconds, peak_kb = done.stderr.strip().splitlines()[-1].split()[-2:]
    assert int(peak_kb) / 1024 < MAX_MB, f"validate peaked at {int(peak_kb) / 1024:.0f} MB"
    assert float(seconds) < MAX_SECONDS, f"validate took {float(seconds):.1f} s of CPU"
    assert _snapshot(seq) == before
