"""The one base error of simppi and its direct kinds.

Every error says what was wrong and what would be valid, and carries its evidence.
"""

from __future__ import annotations

import difflib
from typing import Iterable


class SimppiError(Exception):
    """Base class of every error simppi raises on purpose."""


class ConfigError(SimppiError, ValueError):
    """A configuration value or command-line flag is invalid.

    Attributes:
        field: dotted name of the offending field (e.g. ``mppi.samples``).
        value: the value that was given.
        valid: a human-readable description of what would be valid.
    """

    def __init__(self, field: str, value: object, valid: str) -> None:
        self.field = field
        self.value = value
        self.valid = valid
        super().__init__(f"invalid {field} = {value!r}: expected {valid}")


class ModelError(SimppiError):
    """The robot model could not be built (missing data file, unknown frame, ...)."""


def known_keys(name: str, names: Iterable[str], prefix: str = "") -> str:
    """What a misspelt key ``name`` should have been: the nearest known names (difflib's ratio >= 0.6, at most
    three, dotted under ``prefix``), or every known name when none is near."""
    names = sorted(names)
    near = difflib.get_close_matches(name, names, n=3, cutoff=0.6)
    where = f" of [{prefix}]" if prefix else ""
    if near:
        return f"a known key{where}: did you mean {' or '.join(f'{prefix}.{n}' if prefix else n for n in near)}?"
    return f"a known key{where}: one of {names}"

