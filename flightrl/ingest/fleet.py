"""``ingest_many()``: many flight recordings into one flightrl dataset (issue 15, SPEC §12).

    SRC … | DIR ──find_recordings──▶ each flight: ingest() into its own dataset inside the work folder
           ──aggregate_datasets (lerobot's own merge)──▶ one dataset + meta/flightrl.json ──▶ --out

Each flight goes through the one-flight pipeline (`flightrl.ingest.pipeline.ingest`) into a dataset of
its own inside one hidden work folder beside ``out`` (``.NAME.partial-*``, so what a killed run leaves
is cleared by the next writer, `flightrl.fileio.remove_stale`). A flight that fails is reported with its
reason and the others go on. The flights that landed (with the existing dataset first, for ``append``)
are combined by lerobot's ``aggregate_datasets``, which keeps the per-frame ``flight_id``; flightrl's
metadata gets one record per flight and the episodes of each; the result is moved into place in one
step (`move_folder_into_place`, an atomic exchange over an existing dataset), all under ``out``'s
`OutLock`. Until that step the old dataset at ``out`` is untouched and valid.

A dataset holds one camera: a flight whose fps, camera size, field of view, altitude, gimbal limits or
aircraft-attitude feature differ from the dataset's (the existing dataset's, else the first flight's to
land) fails with a reason naming the flag that would make them agree.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from flightrl.dataset import schema
from flightrl.errors import ConfigError, DatasetError, FlightrlError, reason
from flightrl.fileio import OutLock, check_out_path, move_folder_into_place, partial_path, remove_stale
from flightrl.ingest.sources import LOG_SUFFIXES, VIDEO_SUFFIXES

KINDS = {".bag": "ROS1 bag", ".mcap": "MCAP file", **{s: "flight log" for s in LOG_SUFFIXES}}


@dataclass
class Recording:
    """One flight to ingest: the recording, its kind in words, and a flight log's video."""

    path: Path
    kind: str
    video: Path | None = None


@dataclass
class FlightOutcome:
    recording: Recording
    status: str
    """landed | skipped (already in the dataset) | failed."""
    reason: str = ""
    frames: int = 0
    episodes: int = 0
    seconds: float = 0.0


@dataclass
class FleetResult:
    out: Path
    outcomes: list[FlightOutcome] = field(default_factory=list)
    metadata: object | None = None
    """The dataset's FlightMetadata after the run (None when nothing was written)."""
    found: list[str] = field(default_factory=list)
    """What the search found and skipped, in words."""

    def with_status(self, status: str) -> list[FlightOutcome]:
        return [o for o in self.outcomes if o.status == status]


# --- finding the recordings --------------------------------------------------------------------------


def find_recordings(paths: Sequence[str | Path]) -> tuple[list[Recording], list[str]]:
    """The recordings among ``paths`` and under each folder in them that is not itself a ROS2 bag.

    By type: ``.bag`` files, ROS2 bag folders (``metadata.yaml``), ``.mcap`` files, flight logs (.ulg,
    .bin, .tlog) paired with a video of the same stem beside them (else skipped: the pairing would be a
    guess), and videos not paired with a log (their telemetry found beside them, or their own GPMF).
    Hidden entries and LeRobot datasets (``meta/info.json``) are never searched. Returns the recordings
    and what was found and skipped, in words.
    """
    found: list[Recording] = []
    notes: list[str] = []
    for given in map(Path, paths):
        if not given.exists():
            raise ConfigError("recording not found", where=given, fix="check the path")
        if given.is_file() or (given / "metadata.yaml").is_file():
            found.extend(_recordings_in(given.parent, [given], notes, explicit=True))
            continue
        for folder, dirs, files in os.walk(given):
            folder = Path(folder)
            dirs[:] = sorted(d for d in dirs if not d.startswith(".") and not (folder / d / "meta/info.json").exists())
            bags = [d for d in dirs if (folder / d / "metadata.yaml").is_file()]
            dirs[:] = [d for d in dirs if d not in bags]
            entries = sorted([folder / d for d in bags] + [folder / f for f in files if not f.startswith(".")])
            found.extend(_recordings_in(folder, entries, notes, explicit=False))
    paired = {rec.video.resolve() for rec in found if rec.video is not None}
    unique: dict[Path, Recording] = {}
    for rec in found:
        if rec.path.resolve() not in paired:  # a log's video, named too: ingested with its log
            unique.setdefault(rec.path.resolve(), rec)
    return list(unique.values()), notes


def _recordings_in(folder: Path, entries: list[Path], notes: list[str], *, explicit: bool) -> list[Recording]:
    """The recordings among one folder's ``entries`` (videos paired with the logs of the same stem)."""
    siblings = {p.stem: p for p in folder.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES} if folder.is_dir() else {}
    logs = {p.stem for p in entries if p.suffix.lower() in LOG_SUFFIXES}
    out, skipped = [], []
    for path in entries:
        suffix = path.suffix.lower()
        if path.is_dir():
            out.append(Recording(path, "ROS2 bag"))
        elif suffix in LOG_SUFFIXES:
            video = siblings.get(path.stem)
            if video is None:
                notes.append(f"skipped {path}: a flight log needs its video beside it with the same name "
                             f"({path.stem}.mp4); ingest it alone with --video")
            else:
                out.append(Recording(path, "flight log", video))
        elif suffix in VIDEO_SUFFIXES:
            if path.stem not in logs:  # else it is that log's camera
                out.append(Recording(path, "video"))
        elif suffix in KINDS:
            out.append(Recording(path, KINDS[suffix]))
        elif explicit:
            out.append(Recording(path, "file"))  # named on the command line: its reader says what it is
        elif suffix not in (".csv", ".srt"):  # telemetry beside a video is read with it
            skipped.append(path.name)
    if skipped:
        notes.append(f"skipped {len(skipped)} other file(s) in {folder}: {', '.join(skipped[:5])}"
                     f"{' …' if len(skipped) > 5 else ''}")
    return out


def describe_found(recordings: list[Recording]) -> str:
    """'4 recordings: 2 ROS1 bag, 1 MCAP file, 1 video'."""
    counts: dict[str, int] = {}
    for rec in recordings:
        counts[rec.kind] = counts.get(rec.kind, 0) + 1
    return f"{len(recordings)} recording(s): " + ", ".join(f"{n} {kind}" for kind, n in counts.items())


# --- one dataset's camera --------------------------------------------------------------------------


def _camera_of(root: Path) -> dict:
    """What every flight of one dataset must share, read from a dataset (its view and its features)."""
    from flightrl.dataset.load import read_info
    from flightrl.dataset.metadata import FlightMetadata

    meta = FlightMetadata.load(root)
    features = read_info(root).get("features", {})
    return {"fps": float(meta.sync.fps), "size": (meta.camera.width, meta.camera.height),
            "hfov": float(meta.camera.hfov_deg), "altitude": float(meta.altitude_m),
            "gimbal": (meta.gimbal.pitch_min_deg, meta.gimbal.pitch_max_deg, meta.gimbal.max_rate_dps),
            "aircraft": schema.AIRCRAFT in features, "flight_id": schema.FLIGHT_ID in features}


def mismatch(flight: dict, dataset: dict) -> str | None:
    """Why a flight cannot join a dataset (one camera, one clock, one feature set), naming the fix; or None."""
    if flight["fps"] != dataset["fps"]:
        return (f"{flight['fps']:g} fps, the dataset's flights {dataset['fps']:g} fps: pass --fps "
                f"{dataset['fps']:g} to resample every flight to one rate")
    if flight["size"] != dataset["size"]:
        return (f"camera {flight['size'][0]}×{flight['size'][1]}, the dataset's {dataset['size'][0]}×"
                f"{dataset['size'][1]}: a dataset holds one camera size; ingest it into a dataset of its own")
    for key, what in (("hfov", "field of view --hfov"), ("altitude", "--altitude"),
                      ("gimbal", "gimbal limits and maximum rate (--profile)")):
        if flight[key] != dataset[key]:
            return f"{key} {flight[key]}, the dataset's {dataset[key]}: give every flight the same {what}"
    if flight["aircraft"] != dataset["aircraft"]:
        has = "has" if flight["aircraft"] else "has no"
        return (f"it {has} aircraft attitude ({schema.AIRCRAFT}), the dataset's flights the opposite: "
                "ingest it into a dataset of its own")
    return None


# --- the run ---------------------------------------------------------------------------------------


def ingest_many(sources: Sequence[str | Path], out: str | Path, options=None, *, append: bool = False,
                say: Callable[[str], None] | None = None) -> FleetResult:
    """Ingest every recording of ``sources`` (files, bag folders, folders to search) into one dataset at ``out``.

    ``options``: the `IngestOptions` every flight is ingested with (``overwrite`` replaces an existing
    dataset; ``repo_id`` names the combined one). ``append``: add to the dataset at ``out`` (made if
    missing), skipping flights whose source sha256 it already holds. ``say``: where the progress lines
    go (stderr). Raises FlightrlError for bad usage (nothing found, ``out`` exists without ``append`` or
    ``overwrite``, a dataset made before flight ids); a flight's failure is in the result instead.
    """
    from flightrl.ingest.pipeline import IngestOptions

    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    options = options or IngestOptions()
    if append and options.overwrite:
        raise ConfigError("--append adds to the dataset, --overwrite replaces it", where="--append",
                          fix="pass one of them")
    if options.topics.video or options.topics.telemetry:
        raise ConfigError("--video and --telemetry name one flight's files; with many flights they would be a guess",
                          where="--video/--telemetry",
                          fix="put each video beside its log, and each telemetry file beside its video, with the same name")
    recordings, notes = find_recordings(sources)
    if not recordings:
        raise ConfigError("no recordings found", where=" ".join(map(str, sources)),
                          fix="pass .bag, .mcap or video files, ROS2 bag folders, or folders holding them")
    out = check_out_path(out)
    result = FleetResult(out=out, found=[describe_found(recordings), *notes])
    for line in result.found:
        say(line)
    with OutLock(out):
        existing = _check_existing(out, append, options.overwrite)
        remove_stale(out)
        work = partial_path(out)
        work.mkdir()
        try:
            parts = _ingest_each(recordings, work, options, existing, result, say)
            if parts:
                result.metadata = _combine(parts, out, work, options, existing)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    return result


def _check_existing(out: Path, append: bool, overwrite: bool):
    """The dataset ``append`` adds to (its FlightMetadata), None to make a new one; refuses what cannot be."""
    from flightrl.dataset.metadata import FlightMetadata

    if not os.path.lexists(out):
        return None
    if not append and not overwrite:
        raise DatasetError("already exists", where=out,
                           fix="pass --append to add these flights to it, --overwrite to replace it, or another --out")
    if not (out / "meta" / "info.json").is_file():
        raise DatasetError("exists and is not a dataset", where=out, fix="choose another --out")
    if not append:
        return None
    meta = FlightMetadata.load(out)
    if not _camera_of(out)["flight_id"]:
        raise DatasetError("was written before flights had ids (no flight_id feature), so lerobot cannot merge "
                           "new flights into it", where=out,
                           fix="ingest its recordings together with the new ones into a new dataset")
    return meta


def _ingest_each(recordings: list[Recording], work: Path, options, existing, result: FleetResult,
                 say) -> list[Path]:
    """Each recording through the one-flight pipeline into ``work``; the datasets that landed, in order."""
    from flightrl.ingest.pipeline import ingest, sha256_of

    known = {r.source.sha256: r.source.path for r in existing.records()} if existing is not None else {}
    reference = _camera_of(result.out) if existing is not None else None
    parts: list[Path] = []
    for i, rec in enumerate(recordings):
        started, tag = time.perf_counter(), f"[{i + 1}/{len(recordings)}] {rec.path}"
        outcome = FlightOutcome(rec, "failed")
        result.outcomes.append(outcome)
        try:
            sha = sha256_of(rec.path)
            if sha in known:
                outcome.status, outcome.reason = "skipped", f"already in {result.out.name} (sha256 {sha[:12]}…, " \
                                                            f"from {known[sha]})"
                say(f"{tag}: skipped, {outcome.reason}")
                continue
            part = work / f"flight-{i:04d}"
            topics = dataclasses.replace(options.topics, video=str(rec.video) if rec.video else None)
            done = ingest(rec.path, part, dataclasses.replace(options, topics=topics, overwrite=False, repo_id=None))
            camera = _camera_of(part)
            why = mismatch(camera, reference) if reference is not None else None
            if why is not None:
                shutil.rmtree(part, ignore_errors=True)
                raise DatasetError(why, where=rec.path)
            reference = reference or camera
            known[sha] = str(rec.path)
            parts.append(part)
            outcome.status, outcome.frames, outcome.episodes = "landed", done.frames, done.episodes
        except FlightrlError as err:
            outcome.reason = err.one_line()
            if err.where == str(rec.path):  # the summary names the recording already
                outcome.reason = f"{err.message} ({err.fix})" if err.fix else err.message
        except Exception as err:  # noqa: BLE001 - one flight's crash must not cost the others
            outcome.reason = f"{type(err).__name__}: {reason(err)}"
        outcome.seconds = time.perf_counter() - started
        say(f"{tag}: {outcome.frames} frames, {outcome.episodes} episode(s), {outcome.seconds:.1f} s"
            if outcome.status == "landed" else f"{tag}: FAILED: {outcome.reason}")
    return parts


def _combine(parts: list[Path], out: Path, work: Path, options, existing):
    """lerobot's ``aggregate_datasets`` over (the existing dataset and) the flights' datasets, flightrl's
    metadata for all of them, and the result moved into place; returns its FlightMetadata."""
    from flightrl.dataset.metadata import EpisodeInfo, FlightMetadata, combine

    roots = ([out] if existing is not None else []) + parts
    merged = work / "dataset"
    aggregate(roots, merged, options.repo_id or f"local/{out.name}")
    records, episodes = [], []
    for root in roots:
        meta = existing if root == out else FlightMetadata.load(root)
        records.extend(meta.records())
        base = len(episodes)
        episodes.extend([EpisodeInfo(index=base + k, frames=e.frames, start_time_s=e.start_time_s,
                                     flight_id=e.flight_id) for k, e in enumerate(meta.episodes)])
    metadata = combine(records, episodes)
    metadata.save(merged)
    try:
        move_folder_into_place(merged, out, replace=os.path.lexists(out))
    except OSError as err:
        raise DatasetError(f"cannot move the finished dataset into place ({err.strerror or err})", where=out,
                           fix="check the folder and the free space, then ingest again") from err
    return metadata


def aggregate(roots: list[Path], dest: Path, repo_id: str) -> None:
    """lerobot's ``aggregate_datasets`` of the datasets at ``roots`` into a new one at ``dest`` (offline)."""
    import contextlib
    import io

    from lerobot.datasets.aggregate import aggregate_datasets

    from flightrl.dataset.validate import _hub_offline
    from flightrl.dataset.writer import quiet_lerobot

    quiet_lerobot()
    # its tqdm bars ("Copy data and videos") would print between flightrl's progress lines
    with _hub_offline(), contextlib.redirect_stderr(io.StringIO()):
        aggregate_datasets(repo_ids=[f"local/{r.name}" for r in roots], aggr_repo_id=repo_id, roots=list(roots),
                           aggr_root=dest)
