"""`flightrl demo`: the main job, end to end, on the embedded sample flight."""

from flightrl.cli import not_built

HELP = "run the whole pipeline on the embedded sample flight (ingest, validate, train, eval, view)"


def add_arguments(p):
    p.add_argument("--out", default="demo_out", help="folder for the demo's dataset, runs, plots and recording")


def run(args) -> int:
    return not_built("demo", "being built")
