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
        text = f"{text} ({self.fix})" if self.fix else text
        return " ".join(text.splitlines())  # one line, whatever a library put in the message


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


def reason(err: BaseException, limit: int = 160) -> str:
    """A library's exception as a phrase for a one-line error: its first line, whitespace collapsed, cut
    to ``limit`` characters; its type name where it says nothing (``IndexError()``), so no message ends
    in an empty ``: (...)``. A YAML error says what and where (line, column), not the quoted text, and
    rosbags' "Could not parse" says so without the message definition it quotes."""
    problem, mark = getattr(err, "problem", None), getattr(err, "problem_mark", None)
    if problem and mark is not None:  # yaml.MarkedYAMLError: its str() quotes the offending lines
        return f"{problem} (line {mark.line + 1}, column {mark.column + 1})"
    lines = [line for line in str(err).splitlines() if line.strip()]
    text = " ".join(lines[0].split()) if lines else ""
    if text.startswith("Could not parse"):  # rosbags quotes the whole message definition, then where it broke
        near = " ".join(lines[-1].split())[:40] if len(lines) > 2 else ""
        text = "a message definition in it cannot be parsed" + (f" (near {near!r})" if near else "")
    if not text or text in ("None", "''", '""'):
        kind = "a consistency check of the reader failed: " if isinstance(err, AssertionError) else ""
        text = f"{kind}{type(err).__name__} (no description)"
    elif not isinstance(err, OSError) and len(text) < 40:  # "'header'", "unpack requires 8 bytes": name the kind
        text = f"{type(err).__name__}: {text}"
    return text if len(text) <= limit else text[:limit - 1] + "…"
