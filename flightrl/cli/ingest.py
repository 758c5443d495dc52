"""`flightrl ingest SOURCE --out DATASET_DIR`: a flight recording into a LeRobot v3.0 dataset."""

from flightrl.cli import not_built

HELP = "convert a flight recording into a LeRobot v3.0 dataset"


def add_arguments(p):
    p.add_argument("source", help="a ROS1 .bag, a ROS2 bag folder or .mcap, or a video file")
    p.add_argument("--out", required=True, help="dataset folder to create")


def run(args) -> int:
    return not_built("ingest", "issue 2")
