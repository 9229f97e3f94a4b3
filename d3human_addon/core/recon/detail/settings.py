"""Settings of stage 2 (detail), frozen dataclasses loaded from `profiles.toml`.

    settings = load_detail_settings("quick", {"steps": 200, "weights": {"collision": 50}})

Same rules as stage 1 (core/config.py): a profile is
`[defaults]` with the profile's keys on top, overrides on top of that, and an unknown key or
a wrong type is a ConfigError.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ...config import load_profile, raise_first_failure

DETAIL_PROFILES_PATH = Path(__file__).with_name("profiles.toml")


@dataclass(frozen=True)
class NetworkSettings:
    """Deformation MLPs (deform.py): encoding octaves, code size, width, hidden layers, and
    the offset bound in metres; loose clothing (far from the body template) gets up to
    `loose_offset` more, in full from `loose_distance` metres away; `knots_per_second`
    > 0 puts the frame codes on a spline over time (deform.DetailModel)."""

    frequencies: int
    latent_dim: int
    width: int
    layers: int
    max_offset: float
    loose_offset: float
    loose_distance: float
    knots_per_second: float


@dataclass(frozen=True)
class DetailOptimSettings:
    """Adam learning rates; all decay exponentially to lr_decay of their start."""

    lr_network: float
    lr_latent: float
    lr_albedo: float
    lr_pose: float
    lr_translation: float
    lr_decay: float
    warmup_steps: int


@dataclass(frozen=True)
class DetailWeights:
    """Weight of each loss term (0 switches it off); see profiles.toml."""

    perceptual: float
    normal: float
    mask: float
    rgb: float
    flow: float
    collision: float
    normal_consistency: float
    laplacian: float
    stretch: float
    pose_prior: float
    pose_smoothness: float


@dataclass(frozen=True)
class CollisionSettings:
    """epsilon: wanted clearance of the clothing outside the body; resolve: clearance the
    final exact pass enforces (0: off). Metres. push_body: the collision term moves the body
    as well as the clothing (off: the clothing alone makes the room)."""

    epsilon: float
    resolve: float
    push_body: bool


@dataclass(frozen=True)
class PerceptualSettings:
    """crop_margin: pixels kept around the person for the feature network (the weights
    file is the request's: `--perceptual-weights` or the add-on's preferences)."""

    crop_margin: int


@dataclass(frozen=True)
class DetailRefineSettings:
    """Stage-2 motion refinement on top of the stage-1 motion (the template's bones)."""

    pose: bool
    translation: bool
    rotation_sigma: float
    translation_sigma: float


@dataclass(frozen=True)
class DetailSettings:
    """Everything stage 2 needs. resolution 0 means the template stage's; hold_without_normals:
    on a sequence without normal maps, no motion refinement and no collision push on the
    body (stage.DetailStage); shading: the RGB term lights the albedo with learned diffuse
    lighting of the rendered normals."""

    profile: str
    seed: int
    resolution: int
    frames_per_step: int
    steps: int
    previews: int
    hold_without_normals: bool
    shading: bool
    network: NetworkSettings
    optim: DetailOptimSettings
    weights: DetailWeights
    collision: CollisionSettings
    perceptual: PerceptualSettings
    refine: DetailRefineSettings

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _validate(s: DetailSettings) -> None:
    n = s.network
    checks = [
        (s.resolution == 0 or s.resolution >= 16, "resolution must be 0 or at least 16"),
        (s.frames_per_step >= 1, "frames_per_step must be at least 1"),
        (s.steps >= 1, "steps must be at least 1"),
        (s.previews >= 0, "previews must be >= 0"),
        (n.frequencies >= 0 and n.latent_dim >= 1 and n.width >= 1 and n.layers >= 1,
         "network sizes must be positive (frequencies >= 0)"),
        (n.max_offset > 0, "network.max_offset must be positive"),
        (n.loose_offset >= 0 and n.loose_distance > 0,
         "network.loose_offset must be >= 0 and network.loose_distance positive"),
        (n.knots_per_second >= 0,
         "network.knots_per_second must be >= 0 (0: a code per frame)"),
        (0 < s.optim.lr_decay <= 1, "optim.lr_decay must be in (0, 1]"),
        (s.optim.warmup_steps >= 0, "optim.warmup_steps must be >= 0"),
        (all(getattr(s.optim, f.name) >= 0 for f in dataclasses.fields(s.optim)),
         "learning rates must be non-negative"),
        (all(getattr(s.weights, f.name) >= 0 for f in dataclasses.fields(s.weights)),
         "loss weights must be non-negative"),
        (s.collision.epsilon > 0, "collision.epsilon must be positive"),
        (0 <= s.collision.resolve <= s.collision.epsilon,
         "collision.resolve must be in [0, collision.epsilon]"),
        (s.perceptual.crop_margin >= 0, "perceptual.crop_margin must be >= 0"),
        (s.refine.rotation_sigma > 0 and s.refine.translation_sigma > 0,
         "refine.rotation_sigma and refine.translation_sigma must be positive"),
    ]
    raise_first_failure(checks, f"detail profile '{s.profile}'")


def load_detail_settings(profile: str = "quick", overrides: dict | None = None,
                         path: str | Path = DETAIL_PROFILES_PATH) -> DetailSettings:
    """Stage-2 settings of `profile` with `overrides` (a nested dict) on top.

    Raises:
        ConfigError: unknown profile, unknown key, wrong type or an invalid value.
    """
    settings = load_profile(DetailSettings, path, profile, overrides, "detail.",
                            " for the detail stage")
    _validate(settings)
    return settings
