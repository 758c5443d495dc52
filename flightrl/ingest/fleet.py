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

A dataset holds one image size and one clock: a flight whose fps, camera size, gimbal limits or
aircraft-attitude feature differ from the dataset's (the existing dataset's, else the first flight's to
land) fails with a reason naming the flag that would make them agree. Altitude and field of view may
differ: they are kept per flight, and the replay env flies each episode at its own flight's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import itertools
import os
import shutil
import sys
import time
from collections.abc import Callable, Container, Sequence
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
            "gimbal": (meta.gimbal.pitch_min_deg, meta.gimbal.pitch_max_deg, meta.gimbal.max_rate_dps),
            "aircraft": schema.AIRCRAFT in features, "flight_id": schema.FLIGHT_ID in features}


def mismatch(flight: dict, dataset: dict) -> str | None:
    """Why a flight cannot join a dataset (one image size, one clock, one gimbal, one feature set), naming the
    fix; or None."""
    if flight["fps"] != dataset["fps"]:
        return (f"{flight['fps']:g} fps, the dataset's flights {dataset['fps']:g} fps: pass --fps "
                f"{dataset['fps']:g} to resample every flight to one rate")
    if flight["size"] != dataset["size"]:
        return (f"camera {flight['size'][0]}×{flight['size'][1]}, the dataset's {dataset['size'][0]}×"
                f"{dataset['size'][1]}: a dataset holds one camera size; ingest it into a dataset of its own")
    if flight["gimbal"] != dataset["gimbal"]:
        return (f"gimbal {flight['gimbal']}, the dataset's {dataset['gimbal']}: give every flight the same gimbal "
                "limits and maximum rate (--profile)")
    if flight["aircraft"] != dataset["aircraft"]:
        has = "has" if flight["aircraft"] else "has no"
        return (f"it {has} aircraft attitude ({schema.AIRCRAFT}), the dataset's flights the opposite: "
                "ingest it into a dataset of its own")
    return None


# --- the run ---------------------------------------------------------------------------------------


def ingest_many(sources: Sequence[str | Path], out: str | Path, options=None, *, append: bool = False,
                jobs: int | None = None, address: str | None = None,
                say: Callable[[str], None] | None = None) -> FleetResult:
    """Ingest every recording of ``sources`` (files, bag folders, folders to search) into one dataset at ``out``.

    ``options``: the `IngestOptions` every flight is ingested with (``overwrite`` replaces an existing
    dataset; ``repo_id`` names the combined one). ``append``: add to the dataset at ``out`` (made if
    missing), skipping flights whose source sha256 it already holds. ``jobs``: flights ingested at once,
    as Ray tasks (None: the cores of local Ray, or of the cluster at ``address``; 1, or one flight: one
    after another in this process, no Ray). ``say``: where the per-flight lines go (stderr). Raises FlightrlError for bad usage (nothing found, ``out`` exists without ``append`` or
    ``overwrite``, a dataset made before flight ids); a flight's failure is in the result instead.
    """
    from flightrl.ingest.pipeline import IngestOptions

    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    options = options or IngestOptions()
    if append and options.overwrite:
        raise ConfigError("--append adds to the dataset, --overwrite replaces it", where="--append",
                          fix="pass one of them")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs {jobs}: at least one flight must run at a time", where="--jobs",
                          fix="pass --jobs 1 or more, or leave it out for one flight per core")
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
            parts = _ingest_each(recordings, work, options, existing, result, say, jobs=jobs, address=address)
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


NOTE_LINES = 20
"""At most this many lines of what one flight's ingest printed (notes, warnings) are passed on."""


@dataclass
class FlightDone:
    """What one flight's task hands back to the driver: a few numbers and words, never frames, so the
    driver's memory does not grow with the fleet (the frames stay in the flight's part folder)."""

    status: str
    """landed | known (its sha256 is in the dataset already) | failed."""
    sha256: str = ""
    reason: str = ""
    frames: int = 0
    episodes: int = 0
    seconds: float = 0.0
    camera: dict | None = None
    """``_camera_of`` its part folder, for the driver's one-camera check."""
    notes: list[str] = field(default_factory=list)
    """What its ingest printed (a damaged JPEG, a source's warning): a Ray worker's output reaches no terminal."""


def ingest_flight(rec: Recording, part: str, options, known: Container[str], cwd: str | None = None) -> FlightDone:
    """One flight through the one-flight pipeline into ``part``: the body of each Ray task, and of the
    in-process run (``--jobs 1``), so both give the same dataset.

    ``known``: the sha256s the dataset holds already (the flight is then not ingested). ``cwd``: the
    driver's folder, so a relative recording path reads, and is recorded, as the user wrote it.
    Every failure comes back as a ``failed`` FlightDone with its reason: one flight never costs the others.
    """
    from flightrl.ingest.pipeline import ingest, sha256_of

    if cwd and os.path.isdir(cwd) and os.getcwd() != cwd:
        os.chdir(cwd)  # a Ray worker of a cluster may start elsewhere
    started, done, printed = time.perf_counter(), FlightDone("failed"), io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            done.sha256 = sha256_of(rec.path)
            if done.sha256 in known:
                done.status = "known"
            else:
                topics = dataclasses.replace(options.topics, video=str(rec.video) if rec.video else None)
                result = ingest(rec.path, part, dataclasses.replace(options, topics=topics, overwrite=False,
                                                                    repo_id=None, progress=False))
                done.camera = _camera_of(Path(part))
                done.status, done.frames, done.episodes = "landed", result.frames, result.episodes
    except FlightrlError as err:
        done.reason = err.one_line()
        if err.where == str(rec.path):  # the summary names the recording already
            done.reason = f"{err.message} ({err.fix})" if err.fix else err.message
    except Exception as err:  # noqa: BLE001 - one flight's crash must not cost the others
        done.reason = f"{type(err).__name__}: {reason(err)}"
    done.notes = [line for line in printed.getvalue().splitlines() if line.strip()][-NOTE_LINES:]
    done.seconds = time.perf_counter() - started
    return done


def _ingest_each(recordings: list[Recording], work: Path, options, existing, result: FleetResult, say, *,
                 jobs: int | None = None, address: str | None = None) -> list[Path]:
    """Each recording through the one-flight pipeline into ``work`` (as Ray tasks, or here with one job);
    the datasets that landed, in the order of ``recordings``.

    The tasks finish in any order; their outcomes are settled in the flights' order, so the skip of a
    flight named twice, the one-camera reference (the first flight to land) and the dataset are the
    same whatever ``jobs`` is.
    """
    known = {r.source.sha256: r.source.path for r in existing.records()} if existing is not None else {}
    reference = _camera_of(result.out) if existing is not None else None
    tasks = [(i, rec, str(work / f"flight-{i:04d}")) for i, rec in enumerate(recordings)]
    # One encoder thread a flight, whatever --jobs: the flights fill the cores, and the videos (whose bytes
    # depend on the encoder's thread count) are then the same with --jobs 1 and --jobs N.
    options = dataclasses.replace(options, encoder_threads=1)
    parts: list[Path] = []
    finished = contextlib.closing(_run_flights(tasks, options, known, jobs, address))
    with _fleet_bar(len(recordings), options.progress) as bar, finished as each:
        report = _writer_beside(bar, say)
        for i, done in _in_order(each):
            rec, part = recordings[i], Path(tasks[i][2])
            outcome = _settle(done, rec, part, known, reference, result.out.name)
            result.outcomes.append(outcome)
            if outcome.status == "landed":
                reference, known[done.sha256] = reference or done.camera, str(rec.path)
                parts.append(part)
            for note in done.notes:
                report(note)
            report(_flight_line(f"[{i + 1}/{len(recordings)}] {rec.path}", outcome))
            bar.update(1)
            bar.set_postfix_str(f"{sum(o.frames for o in result.outcomes)} frames", refresh=True)
    return parts


def _settle(done: FlightDone, rec: Recording, part: Path, known: dict, reference: dict | None,
            name: str) -> FlightOutcome:
    """One finished flight's outcome against the flights settled before it: skipped when its sha256 is
    in the dataset or landed earlier in this run, failed when its camera differs from the dataset's
    (its part folder then removed), else landed."""
    outcome = FlightOutcome(rec, "failed", done.reason, seconds=done.seconds)
    if done.status == "failed":
        return outcome
    if done.sha256 in known:  # in the dataset already (then the task did not ingest it), or named twice
        if done.status == "landed":
            shutil.rmtree(part, ignore_errors=True)
        outcome.status = "skipped"
        outcome.reason = f"already in {name} (sha256 {done.sha256[:12]}…, from {known[done.sha256]})"
        return outcome
    why = mismatch(done.camera, reference) if reference is not None else None
    if why is not None:
        shutil.rmtree(part, ignore_errors=True)
        outcome.reason = why
        return outcome
    outcome.status, outcome.frames, outcome.episodes = "landed", done.frames, done.episodes
    return outcome


def _flight_line(tag: str, outcome: FlightOutcome) -> str:
    """The one line a flight gets on stderr when it is settled."""
    if outcome.status == "landed":
        return f"{tag}: {outcome.frames} frames, {outcome.episodes} episode(s), {outcome.seconds:.1f} s"
    if outcome.status == "skipped":
        return f"{tag}: skipped, {outcome.reason}"
    return f"{tag}: FAILED: {outcome.reason}"


def _fleet_bar(flights: int, enabled: bool):
    """One bar for the whole run (flights settled, frames landed so far) on stderr, rather than one per
    flight: flights ingested side by side would draw over each other's bars."""
    from tqdm import tqdm

    return tqdm(total=flights, unit="flight", desc="ingest", disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, leave=False)


def _writer_beside(bar, say) -> Callable[[str], None]:
    """``say``, with the bar cleared while the line is written and drawn again below it."""
    if bar.disable:
        return say

    def write(line: str) -> None:
        with bar.external_write_mode(file=sys.stderr):
            say(line)

    return write


def _in_order(finished):
    """``(index, value)`` pairs arriving in any order, given back in index order (holding the few that
    came early: small outcomes, never frames)."""
    early, due = {}, 0
    for index, value in finished:
        early[index] = value
        while due in early:
            yield due, early.pop(due)
            due += 1


def _run_flights(tasks: list, options, known: dict, jobs: int | None, address: str | None):
    """``(index, FlightDone)`` of every task as it finishes: here one after another with one job (or
    one flight: Ray's start-up would cost more than it saves), else as Ray tasks.

    Here each flight is ingested only once the one before it is settled, so it sees ``known`` as it is
    then (a flight named twice is not ingested twice); Ray's tasks get the sha256s the dataset held.
    """
    jobs = min(jobs, len(tasks)) if jobs is not None else None
    if jobs == 1 or len(tasks) == 1:
        return ((i, ingest_flight(rec, part, options, known)) for i, rec, part in tasks)
    return _on_ray(tasks, options, frozenset(known), jobs, address)


def _on_ray(tasks: list, options, known: frozenset[str], jobs: int | None, address: str | None):
    """The flights as Ray tasks, ``jobs`` at a time (default: local Ray's cores, or the cluster's), in
    the flights' order, so the first results to be settled come first.

    A task is not retried: a flight that killed its worker would most likely kill the next one too
    (a rerun with ``--append`` picks it up). A worker that dies is that flight's failure, with its reason.
    """
    import ray

    from flightrl.raytasks import start_ray, task_failure

    started = start_ray(address, None if address else min(jobs or os.cpu_count() or 1, len(tasks)),
                        fix="pass --jobs 1 to ingest the flights one after another without Ray")
    try:
        cores = int(ray.cluster_resources().get("CPU", 1))
        jobs = max(1, min(jobs or cores, len(tasks)))
        remote = ray.remote(num_cpus=1, max_retries=0)(ingest_flight)
        shared, cwd, queue, pending = (ray.put(options), ray.put(known)), os.getcwd(), iter(tasks), {}
        while True:
            for i, rec, part in itertools.islice(queue, jobs - len(pending)):
                pending[remote.remote(rec, part, *shared, cwd)] = i
            if not pending:
                break
            [ready], _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(ready)
            try:
                done = ray.get(ready)
            except Exception as err:  # noqa: BLE001 - its worker died, or Ray lost it: that flight failed
                done = FlightDone("failed", reason=task_failure(err))
            yield i, done
    finally:
        if started:
            ray.shutdown()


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
    """lerobot's ``aggregate_datasets`` of the datasets at ``roots`` into a new one at ``dest`` (offline).

    Each flight's video stays a file of its own (``concatenate_videos=False``, where the installed lerobot
    has it): appending flight after flight to one file re-muxes the whole file each time, which for 20
    one-minute 960×480 flights cost more than a flight's ingest. A dataset with a video file per flight is
    an ordinary LeRobot v3.0 dataset (its episodes table says which file holds each episode).
    """
    import contextlib
    import inspect
    import io

    from lerobot.datasets.aggregate import aggregate_datasets

    from flightrl.dataset.validate import _hub_offline
    from flightrl.dataset.writer import quiet_lerobot

    quiet_lerobot()
    # its tqdm bars ("Copy data and videos") would print between flightrl's progress lines
    with _hub_offline(), contextlib.redirect_stderr(io.StringIO()):
        separate = {"concatenate_videos": False} if "concatenate_videos" in \
            inspect.signature(aggregate_datasets).parameters else {}
        aggregate_datasets(repo_ids=[f"local/{r.name}" for r in roots], aggr_repo_id=repo_id, roots=list(roots),
                           aggr_root=dest, **separate)
