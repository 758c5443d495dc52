"""`flightrl validate DATASET_DIR`: prove a dataset is sound."""

from flightrl.cli import not_built

HELP = "check a flightrl dataset (exit 0 sound, 1 problems found, 2 not a dataset)"


def add_arguments(p):
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args) -> int:
    return not_built("validate", "issue 2")
