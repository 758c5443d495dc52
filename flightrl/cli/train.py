"""`flightrl train`: train a DDPG policy (or tune a PID) in the replay environment."""

from flightrl.cli import not_built

HELP = "train DDPG (or tune PID gains) in the replay environment built from a dataset"


def add_arguments(p):
    p.add_argument("--dataset", required=True)
    p.add_argument("--out", required=True)


def run(args) -> int:
    return not_built("train", "issue 5")
