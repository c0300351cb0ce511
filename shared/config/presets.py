"""The presets: configuration files shipped in shared/presets/ (one TOML file each, the layout of any ``--config``
file), and the same as ``section.field=value`` overrides for code that adds its own (``PAPER_SETTINGS``,
``STORM_LIKE``, ``PLANAR_DEFAULTS``: each the file it names, read once at import).

    paper.toml       the paper's own method (lambda = 1, purely random samples, dt2 up to 0.25 s, w_ori = 10)
    storm_like.toml  STORM's defaults as the paper compares with them (Algorithm 1, N = 500, K = 30 of 0.02 s, eq. 43)
    planar.toml      the 2-DoF planar arm of Table II (shared/arms/planar.py)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

from shared.config.loader import load_config, read_toml
from shared.config.whole import Config
from shared.errors import ConfigError

PRESETS_DIR = Path(__file__).resolve().parent.parent / "presets"  # shipped as package data (pyproject.toml)


def preset_names() -> tuple[str, ...]:
    """The shipped presets, by file name without ``.toml``."""
    return tuple(sorted(p.stem for p in PRESETS_DIR.glob("*.toml")))


def preset_path(name: str) -> Path:
    """The file of preset ``name``; ConfigError naming the shipped ones otherwise."""
    path = PRESETS_DIR / f"{name}.toml"
    if not isinstance(name, str) or not name or "/" in name or not path.is_file():
        raise ConfigError("preset", name, f"one of {preset_names()} (shared/presets/*.toml)")
    return path


def toml_value(value: Any) -> str:
    """``value`` (a TOML file's: bool, int, float, str, array) as TOML text, as parse_override reads it back."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise ConfigError("preset", value, "TOML values: booleans, numbers, strings and arrays of them")


def table_overrides(data: dict[str, Any], prefix: str = "") -> tuple[str, ...]:
    """A TOML table as ``section.field=value`` overrides, in the file's order (load_config of them gives the
    configuration load_config of the file gives)."""
    out: list[str] = []
    for key, value in data.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            out.extend(table_overrides(value, dotted))
        else:
            out.append(f"{dotted}={toml_value(value)}")
    return tuple(out)


def preset(name: str) -> tuple[str, ...]:
    """Preset ``name`` (shared/presets/NAME.toml) as ``section.field=value`` overrides."""
    path = preset_path(name)
    return table_overrides(read_toml(path, f"preset {name}"))


PAPER_SETTINGS: tuple[str, ...] = preset("paper")
STORM_LIKE: tuple[str, ...] = preset("storm_like")
PLANAR_DEFAULTS: tuple[str, ...] = preset("planar")


def planar_config(overrides: Iterable[str] = ()) -> Config:
    """The planar arm's configuration (Table II): PLANAR_DEFAULTS, then ``overrides`` (``section.field=value``)."""
    return load_config(overrides=[*PLANAR_DEFAULTS, *overrides])
