"""The one base error of simppi and its direct kinds.

Every error says what was wrong and what would be valid, and carries its evidence.
"""

from __future__ import annotations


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
