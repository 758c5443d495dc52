"""`flightrl reproduce`: the paper's experiment matrix, tables and plots."""

from flightrl.cli import not_built

HELP = "run the paper's experiment matrix (RLc 1-12 against tuned PID) and regenerate its tables"


def add_arguments(p):
    p.add_argument("--dataset", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--budget", choices=["smoke", "small", "paper"], default="smoke")


def run(args) -> int:
    return not_built("reproduce", "issue 6")
