"""``rebuild_metadata()``: meta/flightrl.json again, for a dataset lerobot's own tools made.

lerobot's ``merge`` (``aggregate_datasets``), ``split`` and ``delete_episodes`` carry every frame's
``flight_id`` (a per-frame feature) but not ``meta/flightrl.json``. This reads the flight records of
the flightrl datasets the result came from (``sources``), keeps those whose ids appear in the
dataset's frames, recomputes each kept flight's detection statistics from the frames it still has,
names each episode's flight from its frames, and writes the file (atomically, holding the dataset's
`OutLock`). ``flightrl validate`` names the command that runs it: ``flightrl metadata rebuild``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flightrl.dataset import schema
from flightrl.errors import DatasetError


def rebuild_metadata(root: str | Path, sources: Sequence[str | Path]):
    """Write ``root``'s meta/flightrl.json from the flight records of ``sources``; returns its FlightMetadata."""
    from flightrl.dataset.load import _read_files, check_info, read_info
    from flightrl.dataset.metadata import EpisodeInfo, combine
    from flightrl.fileio import OutLock

    root = Path(root)
    info = read_info(root)
    check_info(info, root)
    optional = [k for k in (schema.FLIGHT_ID,) if k in info["features"]]
    columns, rows = _read_files(root, info, optional)
    bounds = [(int(e["dataset_from_index"]), int(e["dataset_to_index"])) for e in rows]
    records, source_episodes = _source_records(sources)
    episode_ids = _episode_flights(root, columns.get(schema.FLIGHT_ID), bounds, records)
    kept = list(dict.fromkeys(episode_ids))
    target = columns[schema.TARGET]
    rebuilt = [_with_stats(records[fid], target, [b for b, f in zip(bounds, episode_ids, strict=True) if f == fid])
               for fid in kept]
    episodes = []
    for index, ((start, stop), fid) in enumerate(zip(bounds, episode_ids, strict=True)):
        match = next((e for e in source_episodes.get(fid, []) if e.frames == stop - start), None)
        if match is not None:
            source_episodes[fid].remove(match)
        episodes.append(EpisodeInfo(index=index, frames=stop - start, flight_id=fid,
                                    start_time_s=match.start_time_s if match is not None else 0.0))
    metadata = combine(rebuilt, episodes)
    with OutLock(root):
        metadata.save(root)
    return metadata


def _source_records(sources: Sequence[str | Path]) -> tuple[dict, dict]:
    """Every flight record of the source datasets by id, and their episodes by flight, in order."""
    from flightrl.dataset.metadata import FlightMetadata

    if not sources:
        raise DatasetError("no source datasets", where="--from",
                           fix="pass the flightrl datasets it was merged, split or cut from")
    records, episodes = {}, {}
    for source in sources:
        meta = FlightMetadata.load(Path(source))
        for record in meta.records():
            records.setdefault(record.flight_id, record)
        for episode in meta.episodes:
            episodes.setdefault(episode.flight_id, []).append(episode)
    return records, episodes


def _episode_flights(root: Path, ids: np.ndarray | None, bounds: list[tuple[int, int]], records: dict) -> list[int]:
    """Each episode's flight id, from its frames (one flight an episode); every one must have a record."""
    if ids is None:  # written before flight ids: one flight, if the sources say which
        if len(records) != 1:
            raise DatasetError(f"its frames carry no {schema.FLIGHT_ID} (written before flight ids) and the "
                               f"--from datasets hold {len(records)} flights, so which frames are whose cannot "
                               "be told", where=root, fix="pass the one dataset it came from, or re-ingest")
        return [next(iter(records))] * len(bounds)
    found = []
    for ep, (start, stop) in enumerate(bounds):
        inside = np.unique(ids[start:stop].reshape(-1))
        if len(inside) != 1:
            raise DatasetError(f"episode {ep} holds frames of {len(inside)} flights", where=root,
                               fix="an episode is one flight's; re-ingest the recordings")
        found.append(int(inside[0]))
    missing = sorted(set(found) - set(records))
    if missing:
        raise DatasetError(f"flight ids {missing} of its frames are in none of the --from datasets", where=root,
                           fix="pass every flightrl dataset it was merged, split or cut from")
    return found


def _with_stats(record, target: np.ndarray, bounds: list[tuple[int, int]]):
    """The record with its detection statistics recomputed over the frames the dataset still holds of it."""
    from flightrl.ingest.detect.stats import detection_stats

    rows = np.concatenate([np.arange(start, stop) for start, stop in bounds])
    local, at = [], 0
    for start, stop in bounds:
        local.append((at, at + stop - start))
        at += stop - start
    detector = dataclasses.replace(record.detector, stats=detection_stats(target[rows], local))
    return dataclasses.replace(record, detector=detector)
