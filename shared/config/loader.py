"""Loading: defaults, then a TOML file, then ``section.field=value`` overrides, the chosen arm's defaults under
them; the presets (shared/presets/*.toml) as overrides."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, Iterable, get_type_hints

from shared.arms import arms, register_arm_file
from shared.config.mppi import MOVED_KEYS
from shared.config.whole import Config
from shared.errors import ConfigError, known_keys


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    """Instantiate dataclass ``cls`` from a (possibly partial) nested dict, naming unknown keys."""
    if not isinstance(data, dict):
        raise ConfigError(prefix or "config", data, "a table")
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    if prefix == "mppi":  # a key of the flat [mppi] of before its sub-tables: name where it went
        for key, value in data.items():
            if key in MOVED_KEYS and not (key in names and isinstance(value, dict)):
                raise ConfigError(f"mppi.{key}", value, f"mppi.{MOVED_KEYS[key]} (mppi.{key} is now "
                                  f"mppi.{MOVED_KEYS[key]})")
    unknown = sorted(set(data) - names)
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(key, data[unknown[0]], known_keys(unknown[0], names, prefix))
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, value, f"{prefix}.{name}" if prefix else name)
        else:
            kwargs[name] = tuple(value) if isinstance(value, list) else value
    return cls(**kwargs)



def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(dotted, value, "a field, not a table")
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``section.field=value`` (value in TOML syntax; a bare word is taken as a string)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or "." not in key:
        raise ConfigError("--set", text, "section.field=value, e.g. mppi.samples=256")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


def read_toml(path: str | Path, flag: str) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file is a ConfigError naming ``flag``."""
    if Path(path).is_dir():
        raise ConfigError(flag, str(path), "a TOML file, not a directory")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(flag, str(path), "an existing TOML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(flag, str(path), f"a UTF-8 TOML file (byte {exc.start} is not UTF-8)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(flag, str(path), f"valid TOML ({exc})") from None
    except OSError as exc:
        raise ConfigError(flag, str(path), f"a readable TOML file ({exc.strerror or exc})") from None


def _with_arm_defaults(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` over the chosen arm's own defaults (ArmDescription.config_defaults: its per-joint vectors, start
    pose, the cost terms it has no model for), so that ``model.robot`` alone selects a working arm; what the file or
    an override sets wins. The FR3's defaults are the dataclasses'."""
    model = data.get("model")
    robot = model.get("robot") if isinstance(model, dict) else None
    arm_file = model.get("arm") if isinstance(model, dict) else None
    if isinstance(arm_file, str) and arm_file:  # the file's arm: registered, and model.robot its name
        name = register_arm_file(arm_file).name  # an invalid file: ArmFileError naming the file's field
        if robot is not None and robot != name:
            raise ConfigError("model.robot", robot, f"{name!r}, the name of model.arm's file {arm_file} (or leave "
                              "model.robot out)")
        data = _merge(data, {"model": {"robot": name}})
        robot = name
    if not isinstance(robot, str) or robot not in arms:
        return data  # an unknown robot is refused by ModelConfig, naming the field
    desc = arms[robot]
    if not desc.config_defaults and not desc.config_values:
        return data
    merged: dict[str, Any] = {}
    for text in desc.config_defaults:
        key, value = parse_override(text)
        _set_dotted(merged, key, value)
    for key, value in desc.config_values:
        _set_dotted(merged, key, value)
    return _merge(merged, data)


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``base`` with ``top``'s values over it, tables merged key by key."""
    out = dict(base)
    for key, value in top.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def load_config(path: str | Path | None = None, overrides: Iterable[str] = (),
                values: dict[str, Any] | None = None) -> Config:
    """Build the configuration from defaults, then a TOML file, then ``section.field=value`` overrides, then
    ``values`` (dotted keys, as set by specific command-line flags). Raises ConfigError on anything invalid."""
    data: dict[str, Any] = read_toml(path, "--config") if path is not None else {}
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(data, key, value)
    for key, value in (values or {}).items():
        if value is not None:
            _set_dotted(data, key, value)
    data = _with_arm_defaults(data)
    try:
        return _build(Config, data, "")
    except TypeError as exc:  # a wrongly typed table somewhere
        raise ConfigError("config", data, f"tables and values of the documented layout ({exc})") from exc

