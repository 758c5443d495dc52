"""`flightrl validate DATASET_DIR`: prove a dataset is sound."""

HELP = "check a flightrl dataset (exit 0 sound, 1 problems found, 2 not a dataset)"
DESCRIPTION = (
    "Check a flightrl dataset: info.json totals and features against the data files, contiguous "
    "indices and timestamps, every video present, decodable, of the right size and long enough, no "
    "NaN/Inf, boxes inside the image, pitch within the gimbal's limits, stats.json and the flight "
    "metadata consistent with the data, and that LeRobotDataset opens it. Prints one line per "
    "problem; exit status 0 sound, 1 problems found, 2 not a dataset at all."
)


def add_arguments(p):
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quick", action="store_true",
                   help="count video packets instead of decoding every frame (faster, proves less)")


def run(args) -> int:
    import json

    from flightrl.dataset.validate import validate_dataset

    report = validate_dataset(args.dataset, decode_video=not args.quick)
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.to_text())
    return 0 if report.ok else 1
