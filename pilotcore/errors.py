"""Errors that name what is wrong and where, so the CLI can print them as one line."""

from __future__ import annotations


class PilotcoreError(Exception):
    """Base of every error pilotcore raises on purpose (bad input, not a bug)."""


class ConfigError(PilotcoreError, ValueError):
    """A parameter file or mapping is wrong: the message starts with the dotted key."""


class DataError(PilotcoreError, ValueError):
    """An input table is wrong: the message names the file, column and row."""


class TrimError(PilotcoreError):
    """A requested trim point cannot be trimmed (below stall, above the ceiling, ...)."""


class DepartureError(PilotcoreError):
    """A simulated aircraft left the region where its model means anything (NaN, no airspeed, ...)."""


class OutputError(PilotcoreError, OSError):
    """An output could not be written (disk full, file too large, unwritable folder): names the file."""
