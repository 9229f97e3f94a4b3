"""Synthetic benchmark sequences, shared by the bench scripts (run from this folder's scripts)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GARMENTS = ("tshirt-shorts", "longsleeve-pants", "dress")


def synth_turn(work: Path, garment: str, frames: int, resolution: int) -> Path:
    """The sequence folder `work/seq_<garment>_<frames>_<resolution>`, made by `d3human
    synth` (motion turn, default noise) unless it is there, in a child process so that
    Cycles' log stays out of the printed tables."""
    folder = work / f"seq_{garment}_{frames}_{resolution}"
    if (folder / "sequence.json").is_file():
        return folder
    cmd = [sys.executable, "-m", "d3human_addon.cli", "synth", str(folder), "--garment", garment,
           "--frames", str(frames), "--resolution", str(resolution), "--motion", "turn",
           "--overwrite"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"synth failed for {garment}:\n{done.stderr[-2000:]}")
    return folder
