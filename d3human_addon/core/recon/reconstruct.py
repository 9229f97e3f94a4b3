"""Build the reconstruction Job for a sequence folder: validation first, then the stages.

    job = make_job("SEQ", "RESULT", profile="quick", device="auto")
    job.run()            # or job.start(); poll job.drain(); job.cancel()
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..errors import ConfigError
from ..io.sequence import validate
from .job import Job
from .settings import load_settings

STAGES = ("template",)
PLANNED_STAGES = ("detail",)


def resolve_device(device: str) -> torch.device:
    """'auto' -> CUDA when available, else CPU; 'cuda' without CUDA is a ConfigError."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda: CUDA is not available on this machine "
                          "(use --device auto or cpu)")
    try:
        return torch.device(device)
    except RuntimeError:
        raise ConfigError(f"unknown device {device!r}; use auto, cpu or cuda") from None


def parse_stages(text: str | list[str]) -> list[str]:
    """'template' or 'template,detail' -> list of known stage names (in pipeline order)."""
    names = [s.strip() for s in (text.split(",") if isinstance(text, str) else text) if s.strip()]
    for name in names:
        if name in PLANNED_STAGES:
            raise ConfigError(f"stage '{name}' is not built yet in this version; "
                              f"available: {', '.join(STAGES)}")
        if name not in STAGES:
            raise ConfigError(f"unknown stage '{name}'; available: {', '.join(STAGES)}")
    if not names:
        raise ConfigError("no stage selected; use --stages template")
    return [s for s in STAGES if s in names]


def make_job(sequence: str | os.PathLike, out: str | os.PathLike, profile: str = "quick",
             device: str = "auto", stages: str | list[str] = "template",
             overrides: dict | None = None, checkpoint_every: int = 100,
             body_model_path: str | os.PathLike | None = None) -> Job:
    """Validate `sequence` and return a Job that writes the result folder `out`.

    Raises:
        InputError: the sequence folder has errors (before any optimization).
        ConfigError: unknown profile, setting, stage or device.
    """
    validate(sequence).raise_for_errors()
    settings = load_settings(profile, overrides)
    dev = resolve_device(device)
    factories = []
    for name in parse_stages(stages):
        if name == "template":
            from .template import TemplateStage

            factories.append((name, lambda: TemplateStage(sequence, settings, dev,
                                                          body_model_path)))
    return Job(Path(out), factories, checkpoint_every=checkpoint_every)
