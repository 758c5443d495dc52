"""`flightrl metadata rebuild DATASET_DIR --from SOURCE_DATASET ...`: flight metadata after lerobot's tools."""

HELP = "rebuild a dataset's flight metadata after lerobot-edit-dataset (merge, split, delete_episodes)"
DESCRIPTION = (
    "lerobot's own dataset tools (lerobot-edit-dataset merge, split, delete_episodes) keep every frame's "
    "flight_id but not meta/flightrl.json. `flightrl metadata rebuild DS --from SRC [SRC ...]` reads the "
    "flight records of the flightrl datasets DS was made from, keeps the flights whose ids DS's frames "
    "carry (detection statistics recomputed over the frames DS holds), and writes DS's meta/flightrl.json. "
    "`flightrl validate` names this command when the metadata is missing or stale."
)


def add_arguments(p):
    p.add_argument("action", choices=("rebuild",), help="what to do with the flight metadata")
    p.add_argument("dataset", metavar="DATASET_DIR", help="the dataset lerobot's tools wrote")
    p.add_argument("--from", dest="sources", nargs="+", required=True, metavar="SOURCE_DATASET",
                   help="the flightrl datasets it was merged, split or cut from")


def run(args) -> int:
    from flightrl.ingest.rebuild import rebuild_metadata

    meta = rebuild_metadata(args.dataset, args.sources)
    print(f"wrote {args.dataset}/meta/flightrl.json: {len(meta.records())} flight(s), {len(meta.episodes)} "
          f"episode(s), from {len(args.sources)} source dataset(s)")
    return 0
