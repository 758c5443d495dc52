"""`flightrl eval`: compare controllers on identical seeds, paths and disturbances."""

from flightrl.cli import not_built

HELP = "evaluate a trained policy or the tuned PID on identical seeds (SPEC §10 metrics)"


def add_arguments(p):
    p.add_argument("--policy")
    p.add_argument("--dataset", required=True)


def run(args) -> int:
    return not_built("eval", "issue 6")
