"""Settings of stage 1 (template), as frozen dataclasses loaded from `profiles.toml`.

    settings = load_settings("quick", {"steps": 200, "grid": {"cell": 0.03}})
    settings.grid.cell, settings.weights.mask

A profile is `[defaults]` with the profile's own keys on top; overrides (from the command
line or a test) go on top of that. Every key must be known and of the right type, so a typo
in a config is a `ConfigError`, never a silently ignored value.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError

PROFILES_PATH = Path(__file__).with_name("profiles.toml")


@dataclass(frozen=True)
class GridSettings:
    """cell, margin: metres. max_offset: per-vertex offset bound in cells."""

    cell: float = 0.02
    margin: float = 0.08
    max_offset: float = 0.2


@dataclass(frozen=True)
class OptimSettings:
    """Learning rates (Adam) and schedule; see profiles.toml for units."""

    lr_sdf: float = 1e-3
    lr_offset: float = 2e-2
    lr_hmsdf: float = 3e-2
    lr_albedo: float = 3e-2
    lr_pose: float = 2e-3
    lr_translation: float = 5e-4
    lr_shape: float = 1e-3
    lr_decay: float = 0.1
    hmsdf_clamp: float = 1.0
    hmsdf_start: float = 0.0


@dataclass(frozen=True)
class LossWeights:
    """Weight of each loss term in the total (0 switches a term off)."""

    mask: float = 100.0
    rgb: float = 1.0
    normal: float = 1.0
    hmsdf: float = 1.0
    eikonal: float = 0.1
    hole_opening: float = 0.01
    hole_regularization: float = 0.01
    hole_epsilon: float = 0.05
    hole_opening_margin: float = 0.05
    pose_prior: float = 0.01


@dataclass(frozen=True)
class RefineSettings:
    """Which motion parameters are refined per frame, and which bones."""

    pose: bool = True
    translation: bool = True
    shape: bool = False
    anny_bones: tuple[str, ...] = ()
    smpl_bones: tuple[str, ...] = ()

    def bones_for(self, body_model: str) -> tuple[str, ...]:
        """Bone names refined for `body_model` ("smplx" shares SMPL's body joints)."""
        return self.anny_bones if body_model == "anny" else self.smpl_bones


@dataclass(frozen=True)
class ExtractSettings:
    """Mesh extraction: region aggregation, body completion, previews (metres)."""

    cloth_components: int = 0
    body_components: int = 0
    min_fraction: float = 0.02
    clearance: float = 0.004
    visible_depth: float = 0.04
    seam_width: float = 0.02
    previews: int = 3


@dataclass(frozen=True)
class TemplateSettings:
    """Everything stage 1 needs. `profile` names where it came from."""

    profile: str = "quick"
    seed: int = 0
    resolution: int = 256
    frames_per_step: int = 3
    steps: int = 800
    grid: GridSettings = field(default_factory=GridSettings)
    optim: OptimSettings = field(default_factory=OptimSettings)
    weights: LossWeights = field(default_factory=LossWeights)
    refine: RefineSettings = field(default_factory=RefineSettings)
    extract: ExtractSettings = field(default_factory=ExtractSettings)

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (tuples become lists)."""
        return dataclasses.asdict(self)


def merge_nested(base: dict, top: dict) -> dict:
    """`top` over `base`, table by table (neither is modified)."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_nested(out[key], value)
        else:
            out[key] = value
    return out


def _coerce(value, default, where: str):
    """`value` converted to the type of `default`, or ConfigError."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, tuple):
        if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
            return tuple(value)
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    raise ConfigError(f"setting {where} must be a {type(default).__name__}, got {value!r}")


def build_settings(cls, values: dict, where: str):
    """The frozen dataclass `cls` from a nested dict; unknown keys and wrong types are
    ConfigErrors naming the key (`where` prefixes it, e.g. "detail.")."""
    if not isinstance(values, dict):
        raise ConfigError(f"setting {where or 'root'} must be a table, got {values!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"unknown setting(s) {', '.join(where + k for k in unknown)}; "
                          f"known: {', '.join(sorted(fields))}")
    defaults = cls()
    kwargs = {}
    for name, value in values.items():
        default = getattr(defaults, name)
        if dataclasses.is_dataclass(default):
            kwargs[name] = build_settings(type(default), value, f"{where}{name}.")
        else:
            kwargs[name] = _coerce(value, default, where + name)
    return cls(**kwargs)


def _validate(s: TemplateSettings) -> None:
    checks = [
        (s.resolution >= 16, "resolution must be at least 16 pixels"),
        (s.frames_per_step >= 1, "frames_per_step must be at least 1"),
        (s.steps >= 1, "steps must be at least 1"),
        (s.grid.cell > 0, "grid.cell must be positive"),
        (s.grid.margin >= 2 * s.grid.cell, "grid.margin must be at least two cells"),
        (0 <= s.grid.max_offset < 1, "grid.max_offset must be in [0, 1) cells"),
        (0 < s.optim.lr_decay <= 1, "optim.lr_decay must be in (0, 1]"),
        (s.optim.hmsdf_clamp > 0, "optim.hmsdf_clamp must be positive"),
        (0 <= s.optim.hmsdf_start < 1, "optim.hmsdf_start must be in [0, 1)"),
        (all(getattr(s.weights, f.name) >= 0 for f in dataclasses.fields(s.weights)),
         "loss weights must be non-negative"),
        (s.extract.clearance > 0, "extract.clearance must be positive"),
        (s.extract.cloth_components >= 0 and s.extract.body_components >= 0,
         "component counts must be >= 0 (0 derives them)"),
    ]
    raise_first_failure(checks, f"profile '{s.profile}'")


def raise_first_failure(checks: list[tuple[bool, str]], where: str) -> None:
    """ConfigError "where: message" for the first (ok, message) check that is not ok."""
    for ok, message in checks:
        if not ok:
            raise ConfigError(f"{where}: {message}")


def available_profiles(path: str | Path = PROFILES_PATH) -> list[str]:
    """Names of the profiles in the settings file."""
    return sorted(read_profiles(path).get("profiles", {}))


def read_profiles(path) -> dict:
    """The parsed profiles TOML file at `path` (ConfigError when it does not parse)."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read settings file {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"settings file {path} is not valid TOML: {exc}") from None


def load_profile(cls, path, profile: str, overrides: dict | None, where: str,
                 what: str = ""):
    """`cls` from the profiles file at `path`: its [defaults], then [profiles.<profile>],
    then `overrides` (a nested dict); keys are reported with the `where` prefix and an
    unknown profile as "unknown profile 'x'<what>". Values are not validated here."""
    data = read_profiles(path)
    profiles = data.get("profiles", {})
    if profile not in profiles:
        raise ConfigError(f"unknown profile '{profile}'{what}; choose one of "
                          f"{', '.join(sorted(profiles))}")
    merged = merge_nested(merge_nested(data.get("defaults", {}), profiles[profile] or {}),
                          overrides or {})
    merged["profile"] = profile
    return build_settings(cls, merged, where)


def load_settings(profile: str = "quick", overrides: dict | None = None,
                  path: str | Path = PROFILES_PATH) -> TemplateSettings:
    """Stage-1 settings of `profile`, with `overrides` (a nested dict) on top.

    Raises:
        ConfigError: unknown profile, unknown key, wrong type or an invalid value.
    """
    settings = load_profile(TemplateSettings, path, profile, overrides, "")
    _validate(settings)
    return settings


def parse_override(text: str) -> dict:
    """'optim.lr_sdf=0.002' -> {"optim": {"lr_sdf": 0.002}} (value parsed as TOML)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {text!r} must look like section.key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word is a string
    out: dict = {}
    node = out
    parts = [p.strip() for p in key.split(".")]
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def merge_overrides(items: list[str]) -> dict:
    """Several `parse_override` strings merged into one nested dict."""
    out: dict = {}
    for item in items:
        out = merge_nested(out, parse_override(item))
    return out
