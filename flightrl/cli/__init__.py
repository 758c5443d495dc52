"""The ``flightrl`` command: one sub-command per module in this folder.

Each module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``,
and imports nothing heavy (numpy, torch, lerobot, rerun) at module level. ``build_parser`` imports
every module for its ``HELP`` but calls ``add_arguments`` only for the sub-command being parsed
(``_LazySubcommands``), so ``flightrl --help`` costs no sub-command's flags and ``flightrl view``
none of train's. ``tools/bench_startup.py`` measures it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from flightrl.errors import FlightrlError

COMMANDS = ("demo", "inspect", "ingest", "validate", "metadata", "fidelity", "train", "eval", "reproduce", "view", "export")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Show a flag's default only when it has one worth showing (not None, not a bare switch)."""

    def _get_help_string(self, action):
        if action.default in (None, False, argparse.SUPPRESS) or "%(default)" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class _LazySubcommands(argparse._SubParsersAction):
    """Sub-parsers whose arguments are added (``module.add_arguments``) when their command is parsed."""

    def __call__(self, parser, namespace, values, option_string=None):
        chosen = self._name_parser_map.get(values[0]) if values else None
        if chosen is not None:
            populate(chosen)
        super().__call__(parser, namespace, values, option_string)


def populate(cmd: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add a sub-command parser's own flags, once: its module's ``add_arguments``."""
    if not getattr(cmd, "_flightrl_populated", False):
        cmd.get_default("_module").add_arguments(cmd)
        cmd._flightrl_populated = True
    return cmd


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flightrl",
        description=(
            "Turn drone flight recordings (ROS1/ROS2 bags, MCAP, video + telemetry) into LeRobot "
            "datasets, replay them as a gimbal-tracking RL environment, train DDPG against a tuned "
            "PID, and look at it all in rerun. Start with `flightrl demo`."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    parser.register("action", "parsers", _LazySubcommands)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f"flightrl.cli.{name}")
        cmd = sub.add_parser(name, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP),
                             formatter_class=_HelpFormatter)
        cmd.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                         help="show full tracebacks on errors")
        cmd.set_defaults(_module=module)  # populate() adds the module's own flags when the command is parsed
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except FlightrlError as err:
        if getattr(args, "debug", False):
            raise
        print(f"error: {err.one_line()}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def not_built(command: str, issue: str) -> int:
    """What a sub-command that does not exist yet says: plainly, with exit status 2."""
    print(f"error: `flightrl {command}` is not built yet ({issue}); see the README for what works today",
          file=sys.stderr)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
