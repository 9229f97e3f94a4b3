"""Settings files of every stage and tool: profiles in TOML, nested merges, typed frozen
dataclasses, and `--set KEY=VALUE` overrides.

    settings = load_profile(TemplateSettings, "profiles.toml", "quick", {"steps": 200}, "")
    overrides = merge_overrides(["steps=200", "detail.steps=100"])

A profile is the file's `[defaults]` with `[profiles.<name>]` on top; overrides go on top of
that. Every key must be known and of the right type, so a typo is a `ConfigError`, never a
silently ignored value.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing

from .errors import ConfigError


def merge_nested(base: dict, top: dict) -> dict:
    """`top` over `base`, table by table (neither is modified)."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_nested(out[key], value)
        else:
            out[key] = value
    return out


def _coerce(value, kind, where: str):
    """`value` as the field type `kind` (bool, int, float, str or tuple[str, ...]), or
    ConfigError."""
    if kind is bool and isinstance(value, bool):
        return value
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if kind is str and isinstance(value, str):
        return value
    if typing.get_origin(kind) is tuple and isinstance(value, (list, tuple)) \
            and all(isinstance(v, str) for v in value):
        return tuple(value)
    name = "list of strings" if typing.get_origin(kind) is tuple else kind.__name__
    raise ConfigError(f"setting {where} must be a {name}, got {value!r}")


def build_settings(cls, values: dict, where: str):
    """The frozen dataclass `cls` from a nested dict. The profile file is the one source of
    the values: a field without a dataclass default must be in `values`. Unknown keys,
    missing keys and wrong types are ConfigErrors naming the key (`where` prefixes it, e.g.
    "detail.")."""
    if not isinstance(values, dict):
        raise ConfigError(f"setting {where or 'root'} must be a table, got {values!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"unknown setting(s) {', '.join(where + k for k in unknown)}; "
                          f"known: {', '.join(sorted(fields))}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, field in fields.items():
        if name not in values:
            if field.default is dataclasses.MISSING \
                    and field.default_factory is dataclasses.MISSING:
                raise ConfigError(f"setting {where}{name} is missing from the profile file")
            continue
        if dataclasses.is_dataclass(hints[name]):
            kwargs[name] = build_settings(hints[name], values[name], f"{where}{name}.")
        else:
            kwargs[name] = _coerce(values[name], hints[name], where + name)
    return cls(**kwargs)


def raise_first_failure(checks: list[tuple[bool, str]], where: str) -> None:
    """ConfigError "where: message" for the first (ok, message) check that is not ok."""
    for ok, message in checks:
        if not ok:
            raise ConfigError(f"{where}: {message}")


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
