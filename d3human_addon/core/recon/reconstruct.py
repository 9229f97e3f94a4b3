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
from .detail_settings import load_detail_settings
from .settings import load_settings

STAGES = ("template", "detail")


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
        if name not in STAGES:
            raise ConfigError(f"unknown stage '{name}'; available: {', '.join(STAGES)}")
    if not names:
        raise ConfigError("no stage selected; use --stages template,detail")
    return [s for s in STAGES if s in names]


def make_job(sequence: str | os.PathLike, out: str | os.PathLike, profile: str = "quick",
             device: str = "auto", stages: str | list[str] = "template,detail",
             overrides: dict | None = None, checkpoint_every: int = 100,
             body_model_path: str | os.PathLike | None = None,
             perceptual_weights: str | os.PathLike | None = None) -> Job:
    """Validate `sequence` and return a Job that writes the result folder `out`.

    `overrides` holds stage-1 settings at the top level and stage-2 settings under "detail"
    (`--set steps=300 --set detail.steps=200`); both are checked here, before any work.
    Running over a result folder whose stage 1 is done (`--stages detail`, or a resumed run)
    reuses that stage's outputs.

    Raises:
        InputError: the sequence folder has errors (before any optimization).
        ConfigError: unknown profile, setting, stage or device.
    """
    validate(sequence).raise_for_errors()
    overrides = dict(overrides or {})
    detail_overrides = overrides.pop("detail", None) or {}
    settings = load_settings(profile, overrides)
    detail_settings = load_detail_settings(profile, detail_overrides)
    dev = resolve_device(device)
    factories = []
    for name in parse_stages(stages):
        if name == "template":
            from .template import TemplateStage

            factories.append((name, lambda: TemplateStage(sequence, settings, dev,
                                                          body_model_path)))
        elif name == "detail":
            from .detail import DetailStage

            factories.append((name, lambda: DetailStage(out, detail_settings, sequence, dev,
                                                        body_model_path, perceptual_weights)))
    return Job(Path(out), factories, checkpoint_every=checkpoint_every)
