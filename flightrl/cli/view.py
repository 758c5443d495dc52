"""`flightrl view`: a rerun recording of a dataset episode or a run's evaluation episodes."""

from flightrl.cli import not_built

HELP = "show a dataset or a run's evaluation episodes in rerun"


def add_arguments(p):
    p.add_argument("path", help="a dataset folder or a run folder")


def run(args) -> int:
    return not_built("view", "issue 7")
