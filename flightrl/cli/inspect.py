"""`flightrl inspect SOURCE`: topics, types, counts, rates, and what ingest would pick."""

from flightrl.cli import not_built

HELP = "list a recording's topics, types, counts and rates, and what ingest would use"


def add_arguments(p):
    p.add_argument("source", help="a ROS1 .bag, a ROS2 bag folder or .mcap, or a video file")


def run(args) -> int:
    return not_built("inspect", "issue 2")
