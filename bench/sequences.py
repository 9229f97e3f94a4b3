"""Synthetic benchmark sequences, shared by the bench scripts (run from this folder's scripts)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GARMENTS = ("tshirt-shorts", "longsleeve-pants", "dress")


def synth_turn(folder: Path, garment: str, frames: int, resolution: int) -> None:
    """`d3human synth` (motion turn, default noise) into `folder` unless it is there, in a
    child process so that Cycles' log stays out of the printed tables."""
    if (folder / "sequence.json").is_file():
        return
    cmd = [sys.executable, "-m", "d3human_addon.cli", "synth", str(folder), "--garment", garment,
           "--frames", str(frames), "--resolution", str(resolution), "--motion", "turn",
           "--overwrite"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"synth failed for {garment}:\n{done.stderr[-2000:]}")
