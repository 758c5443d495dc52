"""A seeded mutation fuzzer for every input flightrl reads: recordings, telemetry, datasets, checkpoints.

Each *family* builds one small, valid base input once (``Bases``) and mutates a copy of it per case,
the mutation drawn from ``random.Random(f"{family}:{seed}:{index}")``: a case is reproduced from its
family, seed and index alone (``python tools/fuzz.py --family csv --seed 0 --only 17``). Families:

| family | base | mutations | run as |
|---|---|---|---|
| ros1, ros2_sqlite3, ros2_mcap, mcap | a 6-frame flight (``tests.bagfactory``) | bytes (headers, records, index), SQL rows, metadata.yaml | ``flightrl ingest`` |
| values | the same flight in a random one of those formats | extreme angles, boxes, commands, stamps | ``flightrl ingest`` |
| csv, srt | a 20-frame video + its telemetry | numbers, lines, times | ``flightrl ingest --telemetry`` |
| profile | a ROS1 bag + a ``--profile`` YAML | keys, values, YAML tags | ``flightrl ingest --profile`` |
| dataset | a 2-episode dataset (``tests.factory``) | JSON, parquet bytes and values (stats rewritten to match), video | ``flightrl validate`` |
| checkpoint | a tiny trained run | buffers, tensors, state.json, the latest pointer | ``load_checkpoint``, ``load_policy`` |

What a case must show (`Outcome.failures`): no traceback (an exception other than exit status 2
with one ``error:`` line), no hang (``timeout_s``), nothing at ``--out`` and no hidden litter beside
it after a failure, and a dataset written only if ``validate_dataset`` finds it sound; a dataset
given physically impossible values must be rejected by the validator. ``run_case`` runs one case in
this process; ``tools/fuzz.py`` runs many in a worker process it can kill on a hang.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import random
import re
import shutil
import signal
import sqlite3
import struct
import sys
import tempfile
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SOURCE_FAMILIES = ("ros1", "ros2_sqlite3", "ros2_mcap", "mcap", "values", "csv", "srt", "profile")
FAMILIES = (*SOURCE_FAMILIES, "dataset", "checkpoint")
INTERESTING_NUMBERS = ("1e308", "-1e308", "nan", "inf", "-inf", "0", "-0", "1e-320", "99999999999999999999999",
                       "-1", "1e39", "3.4e38", "abc", "", "0x10", "720", "-720", "60000", "1e9", "-5")
INTERESTING_INTS = (0, 1, -1, 2**31 - 1, -(2**31), 2**32 - 1, 255, 65535, 2**16, 7)
INTERESTING_FLOATS = (float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 0.0, -0.0, 1e-320, 720.0, 6e4)


@dataclass
class Outcome:
    family: str
    seed: int
    index: int
    mutation: str
    rc: int | None = None
    stderr: str = ""
    failures: list[str] = field(default_factory=list)
    """what went wrong: "traceback: ...", "hang", "output left: ...", "invalid dataset: ...", ..."""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict:
        return {"family": self.family, "seed": self.seed, "index": self.index, "mutation": self.mutation,
                "rc": self.rc, "stderr": self.stderr[-2000:], "failures": self.failures,
                "seconds": round(self.seconds, 3)}


class Hang(Exception):
    """A case ran past its time limit (raised by the alarm in `run_case`)."""


# ---- mutations -----------------------------------------------------------------------------------------


def _position(rng: random.Random, size: int) -> int:
    """A byte offset, half the time near the start or end (headers, index, summary), else anywhere."""
    if size <= 1:
        return 0
    if rng.random() < 0.5:
        edge = min(size, 2048)
        return rng.randrange(edge) if rng.random() < 0.5 else size - 1 - rng.randrange(edge)
    return rng.randrange(size)


def mutate_bytes(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """1-4 byte-level changes: bit flips, interesting values, truncation, deletion, duplication, insertion."""
    buf = bytearray(data)
    done = []
    for _ in range(rng.randint(1, 4)):
        if not buf:
            break
        op = rng.choice(("flip", "byte", "int32", "float64", "truncate", "delete", "duplicate", "insert"))
        at = _position(rng, len(buf))
        if op == "flip":
            buf[at] ^= 1 << rng.randrange(8)
        elif op == "byte":
            buf[at] = rng.choice((0, 0xFF, 0x7F, 0x80, 0x01))
        elif op == "int32":
            buf[at:at + 4] = struct.pack("<I", rng.choice(INTERESTING_INTS) & 0xFFFFFFFF)
        elif op == "float64":
            buf[at:at + 8] = struct.pack("<d", rng.choice(INTERESTING_FLOATS))
        elif op == "truncate":
            del buf[at:]
        elif op == "delete":
            del buf[at:at + rng.randint(1, 256)]
        elif op == "duplicate":
            buf[at:at] = buf[at:at + rng.randint(1, 256)]
        else:
            buf[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 32)))
        done.append(f"{op}@{at}")
    return bytes(buf), "bytes " + ",".join(done)


_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def mutate_text(text: str, rng: random.Random, extra: tuple[Callable[[str, random.Random], str], ...] = ()
                ) -> tuple[str, str]:
    """1-3 text changes: numbers replaced by interesting ones, lines deleted/duplicated/swapped/shifted, junk."""
    done = []
    for _ in range(rng.randint(1, 3)):
        lines = text.split("\n")
        ops = ["number", "number", "delete", "duplicate", "swap", "truncate", "junk", "char", "header_only",
               "shift_times", *(f"extra{i}" for i in range(len(extra)))]
        op = rng.choice(ops)
        if op == "number":
            numbers = list(_NUMBER.finditer(text))
            if numbers:
                m = rng.choice(numbers)
                text = text[:m.start()] + rng.choice(INTERESTING_NUMBERS) + text[m.end():]
        elif op == "delete" and len(lines) > 1:
            del lines[rng.randrange(len(lines))]
            text = "\n".join(lines)
        elif op == "duplicate":
            i = rng.randrange(len(lines))
            lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif op == "swap" and len(lines) > 2:
            i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
            text = "\n".join(lines)
        elif op == "truncate":
            text = text[:rng.randrange(len(text) + 1)]
        elif op == "junk":
            lines.insert(rng.randrange(len(lines) + 1), rng.choice((",,,", "\x00\x01", "ÿþ", "   ", "a,b,c", "-->",
                                                                     "1,2", "\t", "#"*300)))
            text = "\n".join(lines)
        elif op == "char" and text:
            i = rng.randrange(len(text))
            text = text[:i] + rng.choice(("\x00", "\r", ",", ":", "-", "é", "\ufeff", "\n\n")) + text[i + 1:]
        elif op == "header_only":
            text = lines[0] + "\n"
        elif op == "shift_times":
            offset = rng.choice((100.0, -5.0, 0.5, 1e6))
            text = _NUMBER.sub(lambda m, o=offset: f"{float(m[0]) + o:g}" if rng.random() < 0.3 else m[0], text)
        elif op.startswith("extra"):
            text = extra[int(op[5:])](text, rng)
        done.append(op)
    return text, "text " + ",".join(done)


def _srt_times(text: str, rng: random.Random) -> str:
    """SRT-specific: a negative, huge or reversed time, or a broken arrow."""
    choice = rng.choice(("-00:00:01,000", "99999:00:00,000", "00:00:00,000", "00:61:99,9999"))
    times = list(re.finditer(r"\d+:\d\d:\d\d[,.]\d{1,3}", text))
    if not times:
        return text
    m = rng.choice(times)
    return text[:m.start()] + choice + text[m.end():]


def _yaml_tag(text: str, rng: random.Random) -> str:
    return text + rng.choice(("\nx: !!python/object/apply:os.system ['true']\n", "\n- list\n", "\n: :\n",
                              "\nimage: [1, 2]\n", "\nangle_units: furlongs\n", "\ngimbal: /nope\n", "\n\t\n"))


# ---- capturing what the process prints, at the file-descriptor level (libjpeg writes to fd 2) ----------


_FD_STREAMS = (io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True),
               io.TextIOWrapper(io.FileIO(2, "w", closefd=False), write_through=True))
"""Text streams on fds 1 and 2 themselves, never closed: a logging handler made during a case keeps one."""


@contextlib.contextmanager
def captured() -> Iterator[dict[str, str]]:
    """stdout and stderr of the block (Python's and C libraries' alike) into ``box["stdout"/"stderr"]``."""
    box: dict[str, str] = {}
    sys.stdout.flush()
    sys.stderr.flush()
    files = [tempfile.TemporaryFile(), tempfile.TemporaryFile()]  # noqa: SIM115 - closed below
    saved_fds = [os.dup(1), os.dup(2)]
    saved_streams = sys.stdout, sys.stderr
    os.dup2(files[0].fileno(), 1)
    os.dup2(files[1].fileno(), 2)
    sys.stdout, sys.stderr = _FD_STREAMS  # under pytest, sys.stderr is its own capture, not fd 2
    try:
        yield box
    finally:
        for stream in _FD_STREAMS:
            stream.flush()
        sys.stdout, sys.stderr = saved_streams
        for fd, saved in zip((1, 2), saved_fds, strict=True):
            os.dup2(saved, fd)
            os.close(saved)
        for name, f in zip(("stdout", "stderr"), files, strict=True):
            f.seek(0)
            box[name] = f.read().decode(errors="replace")
            f.close()


@contextlib.contextmanager
def time_limit(seconds: float):
    """Raise `Hang` in this (main) thread after ``seconds``; the long tier's parent also kills a stuck worker."""
    def on_alarm(signum, frame):
        raise Hang(f"over {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ---- the bases ---------------------------------------------------------------------------------------


class Bases:
    """Every family's valid base input, built once into ``root`` (reused if already there)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def _once(self, name: str, build: Callable[[Path], None]) -> Path:
        path = self.root / name
        if not (path / ".done").exists():
            shutil.rmtree(path, ignore_errors=True)
            path.mkdir(parents=True)
            build(path)
            (path / ".done").write_text("")
        return path

    def recording(self, fmt: str) -> Path:
        from tests import bagfactory

        def build(folder: Path) -> None:
            flight = bagfactory.make_flight(6)
            kw = {"image_encoding": "jpeg"} if fmt in ("mcap", "ros2_mcap") else {}
            target = folder / ("f.bag" if fmt == "ros1" else "f.mcap" if fmt == "mcap" else "bag")
            bagfactory.WRITERS[fmt](target, flight, **kw)

        folder = self._once(f"rec_{fmt}", build)
        return next(p for p in folder.iterdir() if p.name != ".done")

    def video(self) -> Path:
        def build(folder: Path) -> None:
            import av

            with av.open(str(folder / "clip.mp4"), "w") as out:
                stream = out.add_stream("libx264", rate=10)
                stream.width, stream.height, stream.pix_fmt = 32, 32, "yuv420p"
                for i in range(20):
                    frame = av.VideoFrame.from_ndarray(np.full((32, 32, 3), 10 * i, np.uint8), format="rgb24")
                    out.mux(stream.encode(frame))
                out.mux(stream.encode())
            rows = "".join(f"{i / 10:.3f},{5 + i * 0.5:.3f},{-30 - i * 0.2:.3f}\n" for i in range(21))
            (folder / "clip.csv").write_text("time_s,gimbal_yaw_deg,gimbal_pitch_deg\n" + rows)
            entries = "".join(f"{i + 1}\n00:00:{i // 10:02d},{(i % 10) * 100:03d} --> 00:00:{(i + 1) // 10:02d},"
                              f"{((i + 1) % 10) * 100:03d}\n[gb_yaw : {5 + i * 0.5:.1f} gb_pitch : {-30 - i * 0.2:.1f} "
                              f"gb_roll : 0.0]\n\n" for i in range(21))
            (folder / "clip.srt").write_text(entries)

        return self._once("video", build)

    def dataset(self) -> Path:
        from tests.factory import make_dataset

        return self._once("dataset", lambda folder: make_dataset(folder / "ds", episodes=(8, 5), width=32,
                                                                  height=24, fps=10)) / "ds"

    def run(self) -> Path:
        def build(folder: Path) -> None:
            from flightrl.agents.config import AgentConfig
            from flightrl.env.config import EnvConfig
            from flightrl.train.config import TrainConfig
            from flightrl.train.train import train
            from tests.factory import make_dataset

            ds = make_dataset(folder / "ds", episodes=(30,), width=48, height=32, fps=10)
            env = EnvConfig(reward_mode="4", wind="continuous", path="random", episode_steps=20)
            cfg = TrainConfig(dataset=str(ds), out=str(folder / "run"), steps=40, num_envs=2, eval_every=40,
                              eval_episodes=1, checkpoint_every=40, batch_size=8, learning_starts=10, env=env,
                              agent=AgentConfig(hidden=(8, 8)))
            with captured():
                train(cfg, progress=False)

        return self._once("run", build) / "run"


# ---- one case ------------------------------------------------------------------------------------------


def _mutate_file(path: Path, rng: random.Random, text: bool = False, extra=()) -> str:
    if text:
        new, what = mutate_text(path.read_text(errors="replace"), rng, extra)
        path.write_text(new, errors="surrogateescape")
    else:
        new, what = mutate_bytes(path.read_bytes(), rng)
        path.write_bytes(new)
    return f"{path.name}: {what}"


def _mutate_sqlite(db: Path, rng: random.Random) -> str:
    """Row-level damage a byte flip rarely reaches: a cut message, a stamp moved, a type renamed."""
    con = sqlite3.connect(db)
    try:
        ids = [r[0] for r in con.execute("SELECT id FROM messages")]
        row = rng.choice(ids)
        op = rng.choice(("cut", "stamp", "type", "empty"))
        if op == "cut":
            con.execute("UPDATE messages SET data = substr(data, 1, ?) WHERE id = ?", (rng.randrange(64), row))
        elif op == "stamp":
            con.execute("UPDATE messages SET timestamp = ? WHERE id = ?", (rng.choice((0, -1, 2**62, 1)), row))
        elif op == "type":
            con.execute("UPDATE topics SET type = ? WHERE id = ?", (rng.choice(("x/msg/Y", "", "sensor_msgs/msg/Image")),
                                                                    rng.choice([r[0] for r in con.execute("SELECT id FROM topics")])))
        else:
            con.execute("DELETE FROM messages WHERE topic_id = (SELECT topic_id FROM messages WHERE id = ?)", (row,))
        con.commit()
    finally:
        con.close()
    return f"{db.name}: sql {op} row {row}"


def prepare_recording(family: str, bases: Bases, work: Path, rng: random.Random) -> tuple[list[str], str]:
    """A mutated copy of the family's base in ``work``: (ingest arguments before --out, what was done)."""
    if family in ("csv", "srt"):
        base = bases.video()
        shutil.copy(base / "clip.mp4", work / "clip.mp4")
        telemetry = work / f"clip.{family}"
        shutil.copy(base / f"clip.{family}", telemetry)
        what = _mutate_file(telemetry, rng, text=True, extra=(_srt_times,) if family == "srt" else ())
        if rng.random() < 0.1:
            what += "; " + _mutate_file(work / "clip.mp4", rng)
        return [str(work / "clip.mp4"), "--telemetry", str(telemetry)], what
    if family == "profile":
        source = bases.recording("ros1")
        shutil.copy(source, work / source.name)
        profile = work / "p.yaml"
        profile.write_text("image: /camera/image_raw\ngimbal: /gimbal/angles\nangle_units: rad\n")
        what = _mutate_file(profile, rng, text=True, extra=(_yaml_tag,))
        return [str(work / source.name), "--profile", str(profile)], what
    if family == "values":
        return _values_recording(work, rng)
    source = bases.recording(family)
    target = work / source.name
    if source.is_dir():
        shutil.copytree(source, target)
        files = sorted(p for p in target.iterdir() if p.is_file())
        pick = rng.choice(files)
        if pick.suffix == ".db3" and rng.random() < 0.4:
            return [str(target)], _mutate_sqlite(pick, rng)
        return [str(target)], _mutate_file(pick, rng, text=pick.suffix == ".yaml")
    shutil.copy(source, target)
    return [str(target)], _mutate_file(target, rng)


def _values_recording(work: Path, rng: random.Random) -> tuple[list[str], str]:
    """A well-formed recording holding values no gimbal or detector gives: extremes, NaN, jumps, bad stamps."""
    from flightrl.ingest.records import Box
    from tests import bagfactory

    flight = bagfactory.make_flight(6, seed=rng.randrange(1000))
    done = []
    for _ in range(rng.randint(1, 3)):
        what = rng.choice(("angle", "box", "command", "image_time", "gimbal_time"))
        value = rng.choice(INTERESTING_FLOATS + (1e30, -200.0, 361.0, 45.0))
        if what == "angle" and flight.angles_deg:
            i, k = rng.randrange(len(flight.angles_deg)), rng.randrange(3)
            angles = list(flight.angles_deg[i])
            angles[k] = value
            flight.angles_deg[i] = tuple(angles)
        elif what == "box" and flight.boxes:
            i = rng.randrange(len(flight.boxes))
            attr = rng.choice(("cx", "cy", "w", "h", "confidence"))
            flight.boxes[i] = [Box(**{**vars(b), attr: value}) for b in flight.boxes[i]] or flight.boxes[i]
        elif what == "command" and flight.rates_dps:
            i = rng.randrange(len(flight.rates_dps))
            flight.rates_dps[i] = (value, flight.rates_dps[i][1]) if rng.random() < 0.5 else (flight.rates_dps[i][0], value)
        elif what == "image_time":
            i = rng.randrange(len(flight.image_times))
            flight.image_times[i] = flight.image_times[i] + rng.choice((1e-9, -0.05, 3.0, 1e4, -1e4))
        elif flight.gimbal_times:
            i = rng.randrange(len(flight.gimbal_times))
            flight.gimbal_times[i] = flight.gimbal_times[i] + rng.choice((1e-9, -0.5, 10.0, -10.0))
        done.append(f"{what}={value:g}")
    fmt = rng.choice(tuple(bagfactory.WRITERS))
    target = work / ("f.bag" if fmt == "ros1" else "f.mcap" if fmt == "mcap" else "bag")
    try:
        bagfactory.WRITERS[fmt](target, flight)
    except (ValueError, OverflowError, struct.error) as err:  # the writer itself cannot hold the value
        return [], f"{fmt}: unwritable ({err})"
    return [str(target)], f"{fmt}: " + ", ".join(done)


def record_crash(outcome: Outcome, err: BaseException) -> None:
    """An exception that escaped: the failure the fuzzer looks for, with the end of its traceback."""
    outcome.failures.append(f"traceback: {type(err).__name__}: {str(err)[:300]}\n"
                            + "".join(traceback.format_exc(limit=-6)))


def _litter(folder: Path, expected: set[str]) -> list[str]:
    return sorted(n for n in os.listdir(folder) if n not in expected)


def check_ingest(outcome: Outcome, args: list[str], out: Path) -> None:
    """The oracle for one ingest: exit 0 with a sound dataset, or exit 2, one line, nothing left behind."""
    from flightrl.cli import main
    from flightrl.dataset.validate import validate_dataset

    before = set(os.listdir(out.parent))
    with captured() as box:
        try:
            outcome.rc = main(["ingest", *args, "--out", str(out), "--no-progress"])
        except Hang:
            raise
        except BaseException as err:  # noqa: BLE001 - what the fuzzer looks for
            record_crash(outcome, err)
    outcome.stderr = box["stderr"]
    lines = [line for line in box["stderr"].splitlines() if line.strip()]
    left = _litter(out.parent, before | {out.name})
    if left:
        outcome.failures.append(f"litter beside --out: {left}")
    if outcome.rc == 0:
        if not out.is_dir():
            outcome.failures.append("exit 0 but no dataset at --out")
            return
        report = validate_dataset(out)
        if not report.ok:
            outcome.failures.append("invalid dataset written: " + "; ".join(
                f"{p.check} {p.where}: {p.message}" for p in report.problems[:3]))
    elif outcome.rc is not None:
        if out.exists():
            outcome.failures.append(f"exit {outcome.rc} but output left at --out")
        if outcome.rc != 2:
            outcome.failures.append(f"exit status {outcome.rc}")
        if len(lines) != 1 or not lines[0].startswith("error: "):
            outcome.failures.append(f"error is {len(lines)} lines, not one")


# ---- datasets (the validator's inputs) ----------------------------------------------------------------


IMPOSSIBLE = {"yaw_jump": (0, 720.0), "action": (2, 60000.0), "nan_state": (0, float("nan")),
              "pitch": (1, -170.0), "yaw_huge": (0, 1e7)}
"""Values no gimbal gives, written into one row of the data with stats.json recomputed to match:
(column: 0 yaw, 1 pitch, 2 yaw rate), value. The validator must reject every one."""


def _json_mutation(data, rng: random.Random):
    """Delete a key, or set a leaf to an interesting value, somewhere in a JSON tree."""
    paths = []

    def walk(node, path):
        if isinstance(node, dict):
            for k, v in node.items():
                paths.append((*path, k))
                walk(v, (*path, k))
        elif isinstance(node, list):
            for i, v in enumerate(node[:20]):
                paths.append((*path, i))
                walk(v, (*path, i))

    walk(data, ())
    if not paths:
        return rng.choice((None, [], 0)), "root replaced"
    path = rng.choice(paths)
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    if rng.random() < 0.3 and isinstance(parent, dict):
        del parent[path[-1]]
        return data, f"deleted {'/'.join(map(str, path))}"
    value = rng.choice((None, -1, 0, 1e308, "x", [], {}, 2**63, True, -1e-9, [1, 2, 3]))
    parent[path[-1]] = value
    return data, f"{'/'.join(map(str, path))} = {value!r}"


def _rewrite_data(ds: Path, rng: random.Random, impossible: str | None) -> str:
    """Change a value in the data parquet and recompute stats.json to match, as a careful forger would."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from flightrl.dataset import schema

    path = next((ds / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    n = table.num_rows
    row = rng.randrange(1, n - 1)
    kind = impossible or rng.choice(tuple(IMPOSSIBLE))
    col, value = IMPOSSIBLE[kind]
    key = schema.ACTION if col == 2 else schema.STATE
    values = np.array(table.column(key).to_pylist(), dtype=np.float32)
    values[row, col % 2 if col != 2 else 0] = value
    arr = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), pa.float32()), values.shape[1])
    table = table.set_column(table.schema.get_field_index(key), table.schema.field(key), arr)
    pq.write_table(table, path)
    stats_path = ds / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text())
    with np.errstate(all="ignore"):
        v = values.astype(np.float64)
        stats[key].update(min=np.nanmin(v, 0).tolist(), max=np.nanmax(v, 0).tolist(),
                          mean=np.nanmean(v, 0).tolist(), std=np.nanstd(v, 0).tolist())
    stats_path.write_text(json.dumps(stats, allow_nan=True))
    return f"{kind}: {key}[{row}] = {value:g}, stats.json rewritten"


def run_dataset_case(outcome: Outcome, bases: Bases, work: Path, rng: random.Random) -> None:
    from flightrl.cli import main

    ds = work / "ds"
    shutil.copytree(bases.dataset(), ds)
    files = sorted(p for p in ds.rglob("*") if p.is_file())
    op = rng.choice(("json", "json", "bytes", "bytes", "values", "delete"))
    impossible = None
    if op == "values":
        impossible = rng.choice(tuple(IMPOSSIBLE))
        outcome.mutation = _rewrite_data(ds, rng, impossible)
    elif op == "json":
        pick = rng.choice([p for p in files if p.suffix == ".json"])
        data, what = _json_mutation(json.loads(pick.read_text()), rng)
        pick.write_text(json.dumps(data))
        outcome.mutation = f"{pick.relative_to(ds)}: {what}"
    elif op == "bytes":
        pick = rng.choice(files)
        outcome.mutation = f"{pick.relative_to(ds)}: " + _mutate_file(pick, rng).split(": ", 1)[1]
    else:
        pick = rng.choice(files)
        pick.unlink()
        outcome.mutation = f"deleted {pick.relative_to(ds)}"
    with captured() as box:
        try:
            outcome.rc = main(["validate", str(ds)])
        except Hang:
            raise
        except BaseException as err:  # noqa: BLE001
            record_crash(outcome, err)
    outcome.stderr = box["stderr"]
    if outcome.rc not in (0, 1, 2, None):
        outcome.failures.append(f"exit status {outcome.rc}")
    if impossible and outcome.rc == 0:
        outcome.failures.append(f"validator missed {impossible}")


# ---- checkpoints ---------------------------------------------------------------------------------------


def run_checkpoint_case(outcome: Outcome, bases: Bases, work: Path, rng: random.Random) -> None:
    from flightrl.errors import FlightrlError
    from flightrl.train.checkpoint import load_checkpoint, load_policy

    run = work / "run"
    shutil.copytree(bases.run(), run)
    files = sorted(p for p in run.rglob("*") if p.is_file() and (p.parent.name.startswith(("step-", "best"))
                                                                   or p.name == "latest"))
    pick = rng.choice(files)
    if pick.suffix == ".json" and rng.random() < 0.6:
        data, what = _json_mutation(json.loads(pick.read_text()), rng)
        pick.write_text(json.dumps(data))
        outcome.mutation = f"{pick.relative_to(run)}: {what}"
    elif pick.name == "latest":
        pick.write_text(rng.choice(("", "step-999", "../../etc", "step-40\nx", "\x00")))
        outcome.mutation = f"latest = {pick.read_text()!r}"
    else:
        outcome.mutation = f"{pick.relative_to(run)}: " + _mutate_file(pick, rng).split(": ", 1)[1]
    with captured() as box:
        for load in (lambda: load_checkpoint(run, restore_torch_rng=False), lambda: load_policy(run)):
            try:
                load()
            except FlightrlError as err:
                if "\n" in err.one_line():
                    outcome.failures.append("error longer than one line: " + err.one_line()[:300])
            except Hang:
                raise
            except BaseException as err:  # noqa: BLE001
                record_crash(outcome, err)
    outcome.stderr = box["stderr"]
    outcome.rc = 0 if outcome.ok else 1


# ---- the driver -------------------------------------------------------------------------------------


def case_rng(family: str, seed: int, index: int) -> random.Random:
    return random.Random(f"{family}:{seed}:{index}")


def run_case(family: str, seed: int, index: int, bases: Bases, *, timeout_s: float = 120.0) -> Outcome:
    """One case, in this process (the main thread: the time limit is an alarm)."""
    import time

    rng = case_rng(family, seed, index)
    outcome = Outcome(family, seed, index, mutation="")
    work = Path(tempfile.mkdtemp(prefix=f"fuzz-{family}-"))
    started = time.perf_counter()
    try:
        with time_limit(timeout_s):
            if family == "dataset":
                run_dataset_case(outcome, bases, work, rng)
            elif family == "checkpoint":
                run_checkpoint_case(outcome, bases, work, rng)
            else:
                args, outcome.mutation = prepare_recording(family, bases, work, rng)
                if args:
                    (work / "outputs").mkdir()
                    check_ingest(outcome, args, work / "outputs" / "ds")
    except Hang as err:
        outcome.failures.append(f"hang: {err}")
    finally:
        outcome.seconds = time.perf_counter() - started
        shutil.rmtree(work, ignore_errors=True)
    return outcome


def plan(total: int, families: tuple[str, ...] = FAMILIES, start: int = 0) -> list[tuple[str, int]]:
    """(family, index) for ``total`` cases spread round-robin over ``families``."""
    return [(families[i % len(families)], start + i // len(families)) for i in range(total)]
