"""Synthetic benchmark sequences, shared by the bench scripts (run from this folder's scripts)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GARMENTS = ("tshirt-shorts", "longsleeve-pants", "dress")


def synth_sequence(work: Path, garment: str, frames: int, resolution: int, seed: int = 0,
               dynamics: str = "skinned", motion_noise: str = "iid", inputs: str = "exact",
               fps: int = 30, motion: str = "turn", appearance: str = "plain") -> Path:
    """The sequence folder made by `d3human synth` (motion turn) unless it is there, in a
    child process so that Cycles' log stays out of the printed tables.

    With the defaults (seed 0, skinned, iid noise, exact inputs, 30 fps, motion turn, plain
    appearance) the folder is `work/seq_<garment>_<frames>_<resolution>`, as before these
    options; every setting that differs from its default adds a suffix (`_s2`, `_sim`,
    `_drift`, `_masks`, `_8fps`, `_squat`, `_varied`), so that one work folder holds every
    tier and seed.
    """
    name = f"seq_{garment}_{frames}_{resolution}"
    for value, default, tag in ((seed, 0, f"s{seed}"), (dynamics, "skinned", dynamics),
                                (motion_noise, "iid", motion_noise), (inputs, "exact", inputs),
                                (fps, 30, f"{fps}fps"), (motion, "turn", motion),
                                (appearance, "plain", appearance)):
        if value != default:
            name += f"_{tag}"
    folder = work / name
    if (folder / "sequence.json").is_file():
        return folder
    cmd = [sys.executable, "-m", "d3human_addon.cli", "synth", str(folder), "--garment", garment,
           "--frames", str(frames), "--resolution", str(resolution), "--motion", motion,
           "--appearance", appearance,
           "--seed", str(seed), "--dynamics", dynamics, "--motion-noise", motion_noise,
           "--inputs", inputs, "--fps", str(fps), "--overwrite"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"synth failed for {garment} (seed {seed}, {dynamics}, "
                         f"{motion_noise}, {inputs}):\n{done.stderr[-2000:]}")
    return folder


def synth_seconds(folder: Path) -> float:
    """Seconds that `d3human synth` spent on `folder` by its synth.json: preparing the
    body and garment, the cloth simulation, rendering and prepare (the last two only
    where they ran); the child process's start-up is not counted."""
    info = json.loads((folder / "synth.json").read_text())
    stats = info.get("stats", {})
    total = float(stats.get("prepare_seconds", 0.0))
    total += float(stats.get("dynamics", {}).get("simulate_seconds", 0.0) or 0.0)
    total += float(info.get("render", {}).get("total_seconds", 0.0))
    total += float((info.get("inputs") or {}).get("prepare", {}).get("seconds", 0.0))
    return total
