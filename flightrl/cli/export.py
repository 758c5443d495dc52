"""`flightrl export RUN_DIR --onnx FILE`: the trained actor for onboard use."""

from flightrl.cli import not_built

HELP = "export a trained actor as ONNX (and numpy weights) for onboard computers"


def add_arguments(p):
    p.add_argument("run_dir")
    p.add_argument("--onnx", required=True)


def run(args) -> int:
    return not_built("export", "issue 5")
