"""The one input of a reconstruction run, and the Job built from it.

    request = ReconstructRequest(sequence="SEQ", out="RESULT", profile="quick")
    job = make_job(request)    # validates everything first
    job.run()                  # or job.start(); poll job.drain(); job.cancel()

Every front end (the CLI, the add-on's operator, a batch task) builds a `ReconstructRequest`
and nothing else reaches `make_job`. Each setting has one source, resolved by the front end
before the request is made (docs/reconstruction.md, "Where each setting comes from"):
stage settings from the profile with `overrides` on top; the device, the body-model file,
the MobileNetV2 weights and the grid cache from the request only.
"""

from __future__ import annotations

import copy
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..errors import ConfigError, InputError
from ..io.atomic import SEQUENCE_RECORDS, written_by_d3human
from ..io.result import BONES_NPZ, read_info
from ..io.sequence import fingerprint, load_sequence
from .detail.settings import load_detail_settings
from .job import CHECKPOINT_NAME, DONE_NAME, Job
from .records import RunIdentity
from .shared.pose import add_missing_bones
from .shared.targets import SequenceInput
from .template.settings import load_settings

STAGES = ("template", "detail")


@dataclass(frozen=True)
class ReconstructRequest:
    """What to reconstruct, where, and how.

    Attributes:
        sequence: the sequence folder.  out: the result folder (created; resumed when it
            holds a checkpoint or finished stages).
        profile: "quick" | "standard" | "high" (both stages' profile files).
        stages: stage names to run, in pipeline order.
        overrides: nested dict over the profile: stage-1 keys at the top, stage-2 keys under
            "detail" (`merge_overrides(["steps=300", "detail.steps=200"])`).
        device: "auto" (CUDA when available) | "cpu" | "cuda" | "cuda:N".
        body_model_path: SMPL/SMPL-X model file or folder (sequences of those models).
        perceptual_weights: MobileNetV2 weights file or folder for stage 2, tried after the
            torch hub cache and the weights package.
        cache_dir: d3human's cache folder (tet grids go in its tetgrids/); None:
            `~/.cache/d3human`.
        checkpoint_every: optimizer steps between checkpoints (0: only on cancel).
        overwrite: start over: an existing `out` that d3human wrote is removed first (its
            finished stages and checkpoints with it); needs the template stage.
    """

    sequence: Path
    out: Path
    profile: str = "quick"
    stages: tuple[str, ...] = STAGES
    overrides: dict = field(default_factory=dict)
    device: str = "auto"
    body_model_path: Path | None = None
    perceptual_weights: Path | None = None
    cache_dir: Path | None = None
    checkpoint_every: int = 100
    overwrite: bool = False

    def __post_init__(self):
        def path_or_none(value):
            return None if value in (None, "") else Path(os.path.expanduser(str(value)))

        object.__setattr__(self, "sequence", path_or_none(self.sequence))
        object.__setattr__(self, "out", path_or_none(self.out))
        if self.sequence is None or self.out is None:
            raise ConfigError("a reconstruction needs a sequence folder and a result folder")
        object.__setattr__(self, "stages", parse_stages(self.stages))
        # A private copy: the caller's dict changing later cannot change a made request.
        object.__setattr__(self, "overrides", copy.deepcopy(dict(self.overrides or {})))
        for name in ("body_model_path", "perceptual_weights", "cache_dir"):
            object.__setattr__(self, name, path_or_none(getattr(self, name)))
        if self.checkpoint_every < 0:
            raise ConfigError(f"checkpoint_every must be >= 0, got {self.checkpoint_every}")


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


def parse_stages(text: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """'template' or 'template,detail' -> known stage names, in pipeline order."""
    names = [s.strip() for s in (text.split(",") if isinstance(text, str) else text) if s.strip()]
    for name in names:
        if name not in STAGES:
            raise ConfigError(f"unknown stage '{name}'; available: {', '.join(STAGES)}")
    if not names:
        raise ConfigError("no stage selected; use --stages template,detail")
    return tuple(s for s in STAGES if s in names)


def make_job(request: ReconstructRequest) -> Job:
    """Validate everything `request` names and return the Job that writes `request.out`.

    The sequence is validated and opened once here and handed to both stages, which share
    its decoded frames. Running over a result folder whose stage 1 is done (stages
    ("detail",), or a resumed run) reuses that stage's outputs, but only when they were made
    from this sequence (and, for a stage this run asks for, with these settings): see
    `records.RunIdentity`.

    Raises:
        InputError: the sequence folder has errors, its body model needs a model file that
            is missing, stage 2 alone is asked for without a stage-1 result, or `out`
            holds finished stages of another run (or, with `overwrite`, is not d3human's)
            (before any optimization).
        ConfigError: unknown profile, setting, stage or device.
    """
    seq = load_sequence(request.sequence)
    if request.overwrite and "template" not in request.stages:
        raise ConfigError("--overwrite starts the result over from stage 1: add template to "
                          "--stages")
    if "template" not in request.stages:
        read_info(request.out)  # stage 2 alone needs stage 1's result folder
    overrides = dict(request.overrides)
    detail_overrides = overrides.pop("detail", None) or {}
    if "weights_path" in (detail_overrides.get("perceptual") or {}):
        raise ConfigError("detail.perceptual.weights_path is no longer a setting: give the "
                          "MobileNetV2 weights with --perceptual-weights (or the add-on's "
                          "MobileNetV2 Weights preference)")
    settings = load_settings(request.profile, overrides)
    detail_settings = load_detail_settings(request.profile, detail_overrides)
    device = resolve_device(request.device)
    identity = RunIdentity(seq.path, fingerprint(seq.path),
                           {"template": settings.to_dict(), "detail": detail_settings.to_dict()})
    if request.overwrite:
        _check_removable(request.out, seq.path)
    else:
        _check_finished_stages(request, identity)
    data = SequenceInput(seq, device, request.body_model_path)
    if seq.body_model != "anny":
        data.body()  # a missing or malformed SMPL file fails now, not in the worker
    if request.overwrite:
        _remove(request.out)  # only now: nothing above can fail any more
    elif (request.out / DONE_NAME.format(stage="template")).is_file() \
            and not (request.out / BONES_NPZ).is_file():
        add_missing_bones(request.out, data.body())  # a stage 1 from before bones.npz
    factories = []
    for name in request.stages:
        if name == "template":
            from .template.stage import TemplateStage

            factories.append((name, lambda: TemplateStage(data, settings, request.cache_dir)))
        elif name == "detail":
            from .detail.stage import DetailStage

            factories.append((name, lambda: DetailStage(request.out, data, detail_settings,
                                                        request.perceptual_weights)))
    return Job(request.out, factories, checkpoint_every=request.checkpoint_every,
               device=device, identity=identity)


def _check_finished_stages(request: ReconstructRequest, identity: RunIdentity) -> None:
    """Refuse finished stages in `request.out` that another run made: a stage the request
    asks for must match its sequence and settings; stage 1 under stage 2 alone, the sequence
    (its settings need not be repeated)."""
    for name in STAGES:
        marker = request.out / DONE_NAME.format(stage=name)
        if not marker.exists():
            continue
        if name in request.stages:
            identity.check_finished(request.out, name, marker)
        elif name == "template" and "detail" in request.stages:
            identity.check_finished(request.out, name, marker, compare_settings=False)


def _check_removable(out: Path, sequence: Path) -> None:
    """Refuse `--overwrite` of anything but a result folder: `out` must be missing, empty, or
    hold a result.json of ours or a run's stage markers or checkpoints, and be neither a
    sequence nor a folder holding the run's own sequence."""
    if not os.path.lexists(out) or out.is_symlink():
        return
    if not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder; not replacing it")
    here, seq = out.resolve(), Path(sequence).resolve()
    if here == seq or here in seq.parents or written_by_d3human(out, SEQUENCE_RECORDS):
        raise InputError(f"{out}: not replaced, because it is (or holds) a sequence folder; "
                         f"choose another --out for the result")
    names = [n.format(stage=s) for n in (DONE_NAME, CHECKPOINT_NAME) for s in STAGES]
    if any(out.iterdir()) and not written_by_d3human(out, ("result.json",)) \
            and not any((out / n).is_file() for n in names):
        raise InputError(f"{out}: not replaced, because d3human did not write this folder (no "
                         f"result.json, stage markers or checkpoints of d3human's); choose a "
                         f"new or empty --out")


def _remove(out: Path) -> None:
    if out.is_symlink():
        out.unlink()  # the link, not what it points to
    elif out.is_dir():
        shutil.rmtree(out)
