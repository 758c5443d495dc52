"""Errors a user can cause, with the words they need to fix them.

Every error raised at an input edge (a file, a topic, a flag) is a `FlightrlError`: the CLI
prints it as one line, ``error: <where>: <what> (<fix>)``, and exits with status 2. A traceback
is shown only with ``--debug``.
"""

from __future__ import annotations

from pathlib import Path


class FlightrlError(Exception):
    """A problem with the user's input: names where it is, what is wrong and what to do."""

    exit_code = 2

    def __init__(self, message: str, *, where: str | Path | None = None, fix: str | None = None):
        self.message = message
        self.where = str(where) if where is not None else None
        self.fix = fix
        super().__init__(self.one_line())

    def one_line(self) -> str:
        text = f"{self.where}: {self.message}" if self.where else self.message
        return f"{text} ({self.fix})" if self.fix else text


class SourceError(FlightrlError):
    """A flight recording that cannot be read: corrupt, missing topics, unsupported encoding."""


class DatasetError(FlightrlError):
    """A dataset folder that is missing, of another schema or inconsistent."""


class ConfigError(FlightrlError):
    """A flag, profile or config value that is not allowed; the message lists the choices."""


class CheckpointError(FlightrlError):
    """A run folder or checkpoint that is missing, broken or from another config."""


def choice_error(kind: str, value: object, choices: list[str] | tuple[str, ...]) -> ConfigError:
    """The error for an unknown name (reward mode, wind, path...), listing what is allowed."""
    return ConfigError(f"unknown {kind} {value!r}", fix=f"choose one of: {', '.join(map(str, choices))}")
