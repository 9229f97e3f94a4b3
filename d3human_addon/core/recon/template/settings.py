"""Settings of stage 1 (template), as frozen dataclasses loaded from `profiles.toml`.

    settings = load_settings("quick", {"steps": 200, "grid": {"cell": 0.03}})
    settings.grid.cell, settings.weights.mask

A profile is `[defaults]` with the profile's own keys on top; overrides (from the command
line or a test) go on top of that. Every key must be known and of the right type, so a typo
in a config is a `ConfigError`, never a silently ignored value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ...config import load_profile, raise_first_failure, read_profiles
from ...errors import ConfigError, InputError

PROFILES_PATH = Path(__file__).with_name("profiles.toml")
# refine.bone_set: the profile's lists of major bones, or every bone of the body found from
# the skeleton (shared/pose.refined_bones).
BONE_SETS = ("major", "body")


@dataclass(frozen=True)
class GridSettings:
    """cell, margin: metres. max_offset: per-vertex offset bound in cells. hull_*: the room
    the person masks add beyond the margin (hull.py): reach in metres (0: none), vote a share
    of frames, dilate in pixels at the working resolution, frames at most this many;
    hull_init: the SDF starts with the hull filled where the camera went round the person by
    at least hull_init_coverage degrees and the hull beyond the band holds at least
    hull_init_room of the body model's volume (loose clothing), beyond hull_init_clearance
    metres of the body."""

    cell: float
    margin: float
    max_offset: float
    hull_reach: float
    hull_vote: float
    hull_dilate: int
    hull_frames: int
    hull_init: bool
    hull_init_coverage: float
    hull_init_room: float
    hull_init_clearance: float


@dataclass(frozen=True)
class OptimSettings:
    """Learning rates (Adam) and schedule; see profiles.toml for units."""

    lr_sdf: float
    lr_offset: float
    lr_hmsdf: float
    lr_albedo: float
    lr_pose: float
    lr_translation: float
    lr_shape: float
    lr_decay: float
    hmsdf_clamp: float
    hmsdf_start: float


@dataclass(frozen=True)
class LossWeights:
    """Weight of each loss term in the total (0 switches a term off)."""

    mask: float
    rgb: float
    normal: float
    hmsdf: float
    hmsdf_band: int
    flow: float
    eikonal: float
    hole_opening: float
    hole_regularization: float
    hole_epsilon: float
    hole_opening_margin: float
    pose_prior: float
    skin: float
    skin_reach: float


@dataclass(frozen=True)
class RefineSettings:
    """Which motion parameters are refined per frame, and which bones."""

    pose: bool
    translation: bool
    shape: bool
    knots_per_second: float
    frame_prior: float
    bone_set: str
    anny_bones: tuple[str, ...]
    smpl_bones: tuple[str, ...]



@dataclass(frozen=True)
class ExtractSettings:
    """Mesh extraction: region aggregation, body completion, previews (metres)."""

    cloth_components: int
    body_components: int
    min_fraction: float
    clearance: float
    visible_depth: float
    seam_width: float
    tight_gap: float
    seen_frames: int
    seen_rings: int
    fill_holes: float
    previews: int


@dataclass(frozen=True)
class TemplateSettings:
    """Everything stage 1 needs. `profile` names where it came from; `description` is its
    one line for the panel."""

    profile: str
    seed: int
    resolution: int
    frames_per_step: int
    steps: int
    template_frames: int
    motion_steps: int
    grid: GridSettings
    optim: OptimSettings
    weights: LossWeights
    refine: RefineSettings
    extract: ExtractSettings
    description: str = ""

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (tuples become lists)."""
        return dataclasses.asdict(self)


def _validate(s: TemplateSettings) -> None:
    checks = [
        (s.resolution >= 16, "resolution must be at least 16 pixels"),
        (s.frames_per_step >= 1, "frames_per_step must be at least 1"),
        (s.steps >= 1, "steps must be at least 1"),
        (s.template_frames >= 0 and s.motion_steps >= 0,
         "template_frames and motion_steps must be >= 0"),
        (s.grid.cell > 0, "grid.cell must be positive"),
        (s.grid.margin >= 2 * s.grid.cell, "grid.margin must be at least two cells"),
        (0 <= s.grid.max_offset < 1, "grid.max_offset must be in [0, 1) cells"),
        (s.grid.hull_reach >= 0, "grid.hull_reach must be >= 0 metres"),
        (0 < s.grid.hull_vote <= 1, "grid.hull_vote must be in (0, 1]"),
        (s.grid.hull_init_room >= 0, "grid.hull_init_room must be >= 0 (a share of the body's "
                                     "volume)"),
        (s.grid.hull_dilate >= 0 and s.grid.hull_frames >= 1,
         "grid.hull_dilate must be >= 0 pixels and grid.hull_frames at least 1"),
        (s.refine.bone_set in BONE_SETS,
         f"refine.bone_set must be one of {', '.join(BONE_SETS)}"),
        (s.refine.knots_per_second >= 0,
         "refine.knots_per_second must be >= 0 (0: per-frame residuals only)"),
        (0 <= s.refine.frame_prior <= 1, "refine.frame_prior must be in [0, 1]"),
        (0 < s.optim.lr_decay <= 1, "optim.lr_decay must be in (0, 1]"),
        (s.optim.hmsdf_clamp > 0, "optim.hmsdf_clamp must be positive"),
        (0 <= s.optim.hmsdf_start < 1, "optim.hmsdf_start must be in [0, 1)"),
        (all(getattr(s.weights, f.name) >= 0 for f in dataclasses.fields(s.weights)),
         "loss weights must be non-negative"),
        (s.weights.skin_reach > 0, "weights.skin_reach must be positive (metres)"),
        (float(s.weights.hmsdf_band).is_integer(),
         "weights.hmsdf_band must be a whole number of pixels"),
        (s.extract.clearance > 0, "extract.clearance must be positive"),
        (s.extract.tight_gap >= 0, "extract.tight_gap must be >= 0 metres (0: off)"),
        (s.extract.seen_frames >= 0 and s.extract.seen_rings >= 0,
         "extract.seen_frames and extract.seen_rings must be >= 0"),
        (s.extract.fill_holes >= 0, "extract.fill_holes must be >= 0 metres (0: none)"),
        (s.extract.cloth_components >= 0 and s.extract.body_components >= 0,
         "component counts must be >= 0 (0 derives them)"),
    ]
    raise_first_failure(checks, f"profile '{s.profile}'")


def profile_descriptions(path: str | Path = PROFILES_PATH) -> dict[str, str]:
    """{profile name: its one-line description}, in the file's order (fastest first): the
    panel's profile menu."""
    return {name: str((table or {}).get("description", ""))
            for name, table in read_profiles(path).get("profiles", {}).items()}


def load_settings(profile: str = "quick", overrides: dict | None = None,
                  path: str | Path = PROFILES_PATH) -> TemplateSettings:
    """Stage-1 settings of `profile`, with `overrides` (a nested dict) on top.

    Raises:
        ConfigError: unknown profile, unknown key, wrong type or an invalid value.
    """
    settings = load_profile(TemplateSettings, path, profile, overrides, "")
    _validate(settings)
    return settings


def template_settings_of(result) -> TemplateSettings:
    """The resolved stage-1 settings a result folder (`io.result.ResultFolder`) was made
    with (over its profile, so a setting added since still has its value); InputError
    naming its result.json when they do not load."""
    stored = dict(result.template_settings)
    try:
        return load_settings(str(stored.pop("profile", "quick")), stored)
    except ConfigError as exc:
        raise InputError(f"{result.path / 'result.json'}: config.template does not hold "
                         f"stage-1 settings of this version ({exc})") from None
