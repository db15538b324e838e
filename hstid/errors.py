"""Exceptions of hstid, each with the exit code the CLI maps it to.

A user's mistake (bad input file, bad config, bad option) is an :class:`HstidError`
with ``exit_code == 2`` and a message that fits on one line and names *where* the
problem is (file, column, row, config key). Anything else that escapes is an internal
fault and the CLI exits with 1.
"""

from __future__ import annotations

__all__ = [
    "HstidError",
    "InputError",
    "ConfigError",
    "SchemaError",
    "LineageError",
]


class HstidError(Exception):
    """Base class of every error hstid raises on purpose."""

    exit_code = 2


class InputError(HstidError, ValueError):
    """A data file that cannot be used: unreadable, malformed or physically impossible."""


class ConfigError(HstidError, ValueError):
    """A config file with an unknown, missing, mistyped or out-of-range key."""


class SchemaError(HstidError, ValueError):
    """An artifact of the wrong kind, of an unknown schema, or from a newer hstid."""


class LineageError(HstidError, RuntimeError):
    """An artifact whose parents are missing or no longer match the recorded hashes."""


def where(file: object, *, column: str | None = None, row: int | None = None) -> str:
    """Format a location as ``file, column 'p', row 12`` for one-line error messages."""
    parts = [str(file)]
    if column is not None:
        parts.append(f"column '{column}'")
    if row is not None:
        parts.append(f"row {row}")
    return ", ".join(parts)
