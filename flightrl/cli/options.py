"""Command-line flags derived from a config dataclass: one flag per field, its help the field's docstring.

``add_config_flags(parser, TrainConfig, sections)`` adds ``--steps``, ``--gamma``, ``--hidden``…;
``config_from_args(args, TrainConfig())`` gives back the config with exactly the flags the user
typed replaced. A flag left out keeps the dataclass default, so the defaults live in one place.

How a field becomes a flag: ``snake_case`` → ``--kebab-case``; ``bool`` → ``--x/--no-x``;
``X | None`` accepts ``none``; ``bool | None`` takes ``true|false|auto``; a tuple takes several
values; a field's ``metadata`` may give ``required``, ``metavar`` and ``choices``. Nested config
fields (``env``, ``agent``) are expanded as their own argument groups, with a prefix where given.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from typing import Any

from flightrl.configs import field_docs, optional_base, type_hints, with_overrides

DEST_PREFIX = "config:"


@dataclasses.dataclass(frozen=True)
class Section:
    """One nested config shown as an argument group: ``path`` is its field (``"env"``), ``prefix`` its flags'."""

    path: str
    title: str
    prefix: str = ""
    skip: tuple[str, ...] = ()


def add_config_flags(parser: argparse.ArgumentParser, cfg: Any, sections: tuple[Section, ...] = (),
                     skip: tuple[str, ...] = ()) -> None:
    """A flag for every scalar field of ``cfg`` (an instance: its values are the shown defaults), then one
    argument group per section."""
    nested = {s.path for s in sections}
    _add_fields(parser, cfg, "", "", skip=(*skip, *nested))
    for section in sections:
        group = parser.add_argument_group(section.title)
        _add_fields(group, getattr(cfg, section.path), f"{section.path}.", section.prefix, skip=section.skip)


def _add_fields(parser, cfg: Any, path: str, prefix: str, skip: tuple[str, ...]) -> None:
    cls = type(cfg)
    docs, hints = field_docs(cls), type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init:
            continue
        kind = _flag_kind(hints[f.name])
        if kind is None:  # a dict or a nested config: not a flag
            continue
        flag = "--" + (prefix + f.name).replace("_", "-")
        default = getattr(cfg, f.name)
        meta = dict(f.metadata)
        help_text = docs.get(f.name, "")
        if not meta.get("required"):
            help_text += f" (default: {_show(default)}"
            help_text += f"; range {meta['range']})" if "range" in meta else ")"
        options: dict[str, Any] = {"dest": DEST_PREFIX + path + f.name, "default": argparse.SUPPRESS,
                                   "help": help_text.replace("%", "%%"), **kind}
        if "action" not in options:
            options.setdefault("metavar", f.name.upper())
        for key in ("required", "metavar", "choices"):
            if key in meta:
                options[key] = meta[key]
        parser.add_argument(flag, **options)


def _flag_kind(hint: Any) -> dict[str, Any] | None:
    """argparse options for a field's type, or None when the field is no flag."""
    base, optional = optional_base(hint), optional_base(hint) is not hint
    if base is bool:
        if optional:
            return {"type": _optional_bool, "metavar": "{true,false,auto}"}
        return {"action": argparse.BooleanOptionalAction}
    if base in (int, float, str):
        return {"type": _or_none(base) if optional else base}
    if typing.get_origin(base) is tuple:
        args = typing.get_args(base)
        item = args[0]
        return {"type": item, "nargs": "+" if args[-1] is Ellipsis else len(args)}
    return None


def _or_none(kind: type):
    def parse(text: str):
        return None if text.lower() == "none" else kind(text)

    parse.__name__ = kind.__name__  # argparse names the type in its error message
    return parse


def _optional_bool(text: str) -> bool | None:
    value = {"true": True, "false": False, "auto": None, "none": None}.get(text.lower(), "?")
    if value == "?":
        raise argparse.ArgumentTypeError(f"expected true, false or auto, got {text!r}")
    return value


def parse_value(cfg: Any, name: str, text: str) -> Any:
    """``text`` as field ``name`` of ``cfg``'s dataclass, by its flag's rules (the bench tools' ``FIELD=VALUE``):
    a bool from true/false, ``bool | None`` from true/false/auto, ``X | None`` from none, a tuple from values
    apart by spaces. ValueError for text its type does not take."""
    kind = _flag_kind(type_hints(type(cfg))[name])
    if kind is None:
        raise ValueError(f"{name} is not a setting of one value")
    if "action" in kind:  # a plain bool: the flag is --x/--no-x, the value true or false
        if text.lower() not in ("true", "false"):
            raise ValueError(f"{name} is true or false, not {text!r}")
        return text.lower() == "true"
    try:
        if "nargs" in kind:
            return tuple(kind["type"](item) for item in text.split())
        return kind["type"](text)
    except argparse.ArgumentTypeError as err:
        raise ValueError(str(err)) from err


def field_changes(items: list[str], defaults: Any, parser: argparse.ArgumentParser, flag: str) -> dict[str, Any]:
    """``FIELD=VALUE`` items (the bench tools' ``--env-set``, ``--follow``...) as changes of ``defaults``' dataclass,
    each read by `parse_value`; an item naming no field of it, or a value its type does not take, is ``parser``'s
    error naming ``flag``."""
    changes = {}
    for item in items:
        name, _, value = item.partition("=")
        if not hasattr(defaults, name) or not value:
            parser.error(f"{flag} {item!r}: expected FIELD=VALUE with a {type(defaults).__name__} field")
        try:
            changes[name] = parse_value(defaults, name, value)
        except ValueError as err:
            parser.error(f"{flag} {item!r}: {err}")
    return changes


def _show(value: Any) -> str:
    if value is None:
        return "none (from the dataset or the other settings)"
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value)
    return str(value)


def config_from_args(args: argparse.Namespace, cfg: Any) -> Any:
    """``cfg`` with the fields the user gave on the command line replaced (tuples from lists)."""
    overrides = {}
    for dest, value in vars(args).items():
        if dest.startswith(DEST_PREFIX):
            overrides[dest[len(DEST_PREFIX):]] = tuple(value) if isinstance(value, list) else value
    return with_overrides(cfg, overrides)


def add_flight_flags(parser: argparse.ArgumentParser, what: str, default: str) -> None:
    """``--flights``, ``--flight-weights`` and ``--exclude-flights``: which of a dataset's flights ``what``
    (SPEC §12), by file name, stem, path or flight id, shell patterns allowed."""
    group = parser.add_argument_group("flights (a dataset of many flights)")
    group.add_argument("--flights", metavar="A,B", default=None,
                       help=f"only these flights {what} (comma-separated names or patterns such as 'day2_*'; "
                            f"default: {default})")
    from flightrl.env.config import EnvConfig

    doc = field_docs(EnvConfig)["flight_weights"].split(" None →")[0]  # the field's own words, as for every flag
    group.add_argument("--flight-weights", metavar="A=2,B=1", default=None,
                       help=f"{doc} Relative, as NAME=WEIGHT,…; --flights names more at weight 1".replace("%", "%%"))
    group.add_argument("--exclude-flights", metavar="C,D", default=None,
                       help="leave these flights out (held out for testing: `flightrl eval --held-out`)")


def flight_weights_from(args: argparse.Namespace) -> dict[str, float] | None:
    """The EnvConfig ``flight_weights`` the flight flags give (None: none given)."""
    from flightrl.env.flights import parse_flight_weights

    return parse_flight_weights(args.flights, args.flight_weights, args.exclude_flights)
