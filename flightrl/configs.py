"""What every settings dataclass shares: JSON round trips, dotted overrides, the docstring under each field.

A config is a plain ``@dataclass`` whose fields carry their documentation as a string literal on
the line below (the style of this project and of CleanRL/tyro). From that one declaration come:

- ``to_dict`` / ``from_dict``: JSON-ready dicts (tuples as lists, nested configs as dicts) and
  back, with unknown keys refused by name (``flightrl train``'s ``config.json``);
- ``with_overrides(cfg, {"agent.hidden": (64, 64), "batch_size": 128})``: a copy with dotted
  fields replaced (how ``flightrl reproduce`` budgets scale a run);
- ``field_docs(cls)``: the docstrings, which ``flightrl.cli.options`` turns into ``--help``.

Torch-free and light: ``flightrl --help`` imports it.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import types
import typing
from typing import Any

from flightrl.errors import ConfigError


def to_dict(cfg: Any) -> dict[str, Any]:
    """A dataclass as JSON-ready values: nested dataclasses as dicts, tuples as lists."""
    return {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return value.to_dict() if hasattr(value, "to_dict") else to_dict(value)
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def from_dict(cls: type, data: dict[str, Any], *, where: str, ignore: tuple[str, ...] = ()) -> Any:
    """``cls(**data)`` with nested configs and tuples rebuilt; an unknown key is a ConfigError naming the known ones.

    ``ignore``: keys an older version wrote that this one no longer reads (dropped silently).
    """
    hints = type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known - set(ignore))
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} keys {unknown}", where=where,
                          fix=f"use only: {', '.join(sorted(known))}")
    values = {}
    for name, value in data.items():
        if name in known:
            values[name] = _typed(hints[name], value, where=f"{where}: {name}")
    return cls(**values)


def _typed(hint: Any, value: Any, *, where: str) -> Any:
    """``value`` as ``hint`` wants it: a nested config from its dict, a tuple from a JSON list."""
    base = optional_base(hint)
    if value is None:
        return None
    if dataclasses.is_dataclass(base) and isinstance(value, dict):
        from_own = getattr(base, "from_dict", None)
        return from_own(value) if from_own is not None else from_dict(base, value, where=where)
    if typing.get_origin(base) is tuple and isinstance(value, list | tuple):
        args = typing.get_args(base)
        item = args[0] if args else Any
        return tuple(item(v) if isinstance(item, type) else v for v in value)
    return value


def optional_base(hint: Any) -> Any:
    """``X`` for ``X | None`` (and ``Optional[X]``), else ``hint`` unchanged."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return hint


@functools.cache
def type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def with_overrides(cfg: Any, overrides: dict[str, Any]) -> Any:
    """A copy of ``cfg`` with dotted fields replaced: ``{"env.wind": "mixed", "agent.hidden": (16, 16)}``."""
    nested: dict[str, dict[str, Any]] = {}
    flat: dict[str, Any] = {}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        if not any(f.name == head for f in dataclasses.fields(cfg)):
            raise ConfigError(f"{type(cfg).__name__} has no setting {head!r}", where=key,
                              fix=f"use one of: {', '.join(f.name for f in dataclasses.fields(cfg))}")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            flat[head] = value
    for head, inner in nested.items():
        flat[head] = with_overrides(flat.get(head, getattr(cfg, head)), inner)
    return dataclasses.replace(cfg, **flat)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of ``cls`` (and of its dataclass bases), whitespace folded."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body
        for node, following in zip(body, body[1:], strict=False):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                    and isinstance(following.value.value, str)):
                docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def check_ranges(cfg: Any, prefix: str = "") -> None:
    """Refuse a field outside the ``range`` its metadata states (``"(0, 1]"``, ``"[1, inf)"``), naming its flag.

    Nested configs are checked too; their flags carry no prefix except where the CLI gives one
    (``tuning-``), which ``prefixes`` in `flightrl.cli.options` mirrors.
    """
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_ranges(value, prefix=f.metadata.get("flag_prefix", ""))
            continue
        bounds = f.metadata.get("range")
        if bounds is None or value is None:
            continue
        values = value if isinstance(value, tuple) else (value,)
        if not all(_inside(v, bounds) for v in values):
            raise ConfigError(f"{f.name} {value!r} is outside {bounds}", where=f"--{prefix}{f.name.replace('_', '-')}",
                              fix=f"give a value in {bounds}")


def _inside(value: float, bounds: str) -> bool:
    """Is ``value`` in the interval written as ``"(lo, hi]"`` (``inf`` allowed; NaN never is)?"""
    lo_text, hi_text = bounds[1:-1].split(",")
    lo, hi = float(lo_text), float(hi_text)
    above = value > lo if bounds[0] == "(" else value >= lo
    below = value < hi if bounds[-1] == ")" else value <= hi
    return bool(above and below)
