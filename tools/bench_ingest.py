"""How fast `flightrl ingest` turns a flight into a dataset, against lerobot's defaults and the decode limit.

A synthetic 960×480, 30 fps flight (JPEG CompressedImage frames, Detection2DArray boxes and
Vector3Stamped gimbal angles at 50 Hz) is written as a real ROS2 bag with MCAP storage, then:

  (a) flightrl   ingest() as `flightrl ingest` runs it (two passes, streaming H.264 encoder);
  (b) lerobot    LeRobotDataset.create with lerobot's default writer settings (default encoder,
                 PNG frames then encoding at save_episode) fed the same decoded frames;
  (c) decode     reading the bag and JPEG-decoding every frame, nothing else: the limit.

It prints frames/s for each and the ratios, then the peak RSS of ingesting a short and a 10×
longer flight, each in its own subprocess (ingest must stream: memory must not grow with length).

    .venv/bin/python tools/bench_ingest.py            # 20 s flight; RSS 1 min vs 10 min
    .venv/bin/python tools/bench_ingest.py --quick    # 6 s flight; RSS 10 s vs 100 s
"""

from __future__ import annotations

import argparse
import math
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WIDTH, HEIGHT, FPS = 960, 480, 30
GIMBAL_HZ = 50
DISTINCT_FRAMES = 90
"""JPEGs made once and cycled through (encoding 18 000 frames for the 10-minute flight would take minutes)."""
T0 = 1_700_000_000.0
IMAGE_TOPIC, DETECTION_TOPIC, GIMBAL_TOPIC = "/camera/image/compressed", "/detector/detections", "/gimbal/angles"


# --- the synthetic flight ------------------------------------------------------------------------


def target_box(i: int) -> tuple[float, float, float, float]:
    """Pixel box (cx, cy, w, h) of the target in frame i: a slow circle around the centre."""
    a = 2 * math.pi * i / (FPS * 8)
    return WIDTH / 2 + 200 * math.cos(a), HEIGHT / 2 + 120 * math.sin(a), 80.0, 60.0


def jpeg_frames() -> list[bytes]:
    """DISTINCT_FRAMES JPEGs: drifting ground texture with a bright target, like a camera over a field."""
    import cv2

    rng = np.random.default_rng(0)
    texture = cv2.resize(rng.integers(40, 200, (HEIGHT // 8, (WIDTH + 4 * DISTINCT_FRAMES) // 8, 3), np.uint8),
                         (WIDTH + 4 * DISTINCT_FRAMES, HEIGHT), interpolation=cv2.INTER_CUBIC)
    out = []
    for i in range(DISTINCT_FRAMES):
        img = np.ascontiguousarray(texture[:, 4 * i:4 * i + WIDTH])
        cx, cy, w, h = target_box(i)
        cv2.rectangle(img, (int(cx - w / 2), int(cy - h / 2)), (int(cx + w / 2), int(cy + h / 2)), (250, 250, 250), -1)
        out.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())
    return out


def write_flight(path: Path, seconds: float, jpegs: list[bytes]) -> int:
    """A ROS2 bag (MCAP storage) of ``seconds`` of flight; returns the number of camera frames."""
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer

    from flightrl.ingest.sources.rostypes import make_typestore

    store = make_typestore(ros1=False, legacy_vision=False)
    T = store.types

    def header(t):
        sec = int(t)
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((t - sec) * 1e9)),
                                         frame_id="camera")

    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36))

    def detections(t, i):
        cx, cy, w, h = target_box(i % DISTINCT_FRAMES)
        bbox = T["vision_msgs/msg/BoundingBox2D"](
            center=T["vision_msgs/msg/Pose2D"](position=T["vision_msgs/msg/Point2D"](x=cx, y=cy), theta=0.0),
            size_x=w, size_y=h)
        hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id="pad", score=0.9), pose=pose)
        boxes = [] if i % 10 == 9 else [T["vision_msgs/msg/Detection2D"](header=header(t), results=[hyp], bbox=bbox,
                                                                          id="")]
        return T["vision_msgs/msg/Detection2DArray"](header=header(t), detections=boxes)

    n_frames = int(seconds * FPS)
    n_gimbal = int(seconds * GIMBAL_HZ)
    events = [(T0 + i / FPS, 0, i) for i in range(n_frames)] + [(T0 + 0.004 + k / GIMBAL_HZ, 1, k)
                                                                 for k in range(n_gimbal)]
    events.sort()
    with Ros2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        image = writer.add_connection(IMAGE_TOPIC, "sensor_msgs/msg/CompressedImage", typestore=store)
        det = writer.add_connection(DETECTION_TOPIC, "vision_msgs/msg/Detection2DArray", typestore=store)
        gim = writer.add_connection(GIMBAL_TOPIC, "geometry_msgs/msg/Vector3Stamped", typestore=store)
        for t, kind, i in events:
            ns = int(round(t * 1e9))
            if kind == 0:
                msg = T["sensor_msgs/msg/CompressedImage"](header=header(t), format="jpeg",
                                                           data=np.frombuffer(jpegs[i % DISTINCT_FRAMES], np.uint8))
                writer.write(image, ns, bytes(store.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage")))
                writer.write(det, ns, bytes(store.serialize_cdr(detections(t, i), "vision_msgs/msg/Detection2DArray")))
            else:
                a = i / GIMBAL_HZ  # seconds: a slow pan and a gentle nod
                vec = T["geometry_msgs/msg/Vector3"](x=0.0, y=math.radians(-60 + 5 * math.sin(a)),
                                                     z=math.radians(20 * math.sin(a / 3)))
                msg = T["geometry_msgs/msg/Vector3Stamped"](header=header(t), vector=vec)
                writer.write(gim, ns, bytes(store.serialize_cdr(msg, "geometry_msgs/msg/Vector3Stamped")))
    return n_frames


# --- the three ways through ----------------------------------------------------------------------


def warm_imports() -> None:
    """Import lerobot/torch before timing: every variant pays it once per process, not per frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401

    from flightrl.dataset.writer import quiet_lerobot

    quiet_lerobot()


def timed(run):
    """(frames, wall s, CPU s of this process, all threads) of ``run() -> frames``."""
    cpu, start = time.process_time(), time.perf_counter()
    frames = run()
    return frames, time.perf_counter() - start, time.process_time() - cpu


def run_flightrl(bag: Path, out: Path) -> int:
    from flightrl.ingest.pipeline import IngestOptions, ingest

    shutil.rmtree(out, ignore_errors=True)
    return ingest(bag, out, IngestOptions(progress=False)).frames


def decoded_frames(bag: Path, limit: int | None = None):
    """(t, RGB frame) of the bag's camera, read and decoded the way ingest reads them."""
    from flightrl.ingest.pipeline import decode_frame
    from flightrl.ingest.sources import open_source

    with open_source(bag) as src:
        for i, record in enumerate(src.images()):
            if limit is not None and i >= limit:
                return
            yield record.t, decode_frame(record, "bench")


def run_decode_only(bag: Path) -> int:
    return sum(1 for _ in decoded_frames(bag))


def run_lerobot_defaults(bag: Path, out: Path, frames: int) -> int:
    """lerobot's writer as its docs show it: create (defaults), add_frame per frame, save_episode, finalize."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from flightrl.dataset import schema

    shutil.rmtree(out, ignore_errors=True)
    # Writer settings all lerobot's defaults; video_backend (decoding only) set so that lerobot does
    # not print torchcodec's FFmpeg probing tracebacks.
    ds = LeRobotDataset.create(repo_id="local/bench_lerobot", fps=FPS, features=schema.features(HEIGHT, WIDTH),
                               root=out, use_videos=True, video_backend="pyav")
    zeros2, target = np.zeros(2, np.float32), np.zeros(6, np.float32)
    n = 0
    for _, image in decoded_frames(bag, limit=frames):
        ds.add_frame({schema.IMAGE: image, schema.STATE: zeros2, schema.TARGET: target, schema.ACTION: zeros2,
                      "task": "track the target"})
        n += 1
    ds.save_episode()
    ds.finalize()
    return n


# --- memory: a short and a long flight, each ingested in a fresh process --------------------------


def child_ingest(bag: Path, out: Path) -> None:
    from flightrl.ingest.pipeline import IngestOptions, ingest

    result = ingest(bag, out, IngestOptions(progress=False))
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{result.frames} {result.seconds:.2f} {rss_mb:.1f}")


def peak_rss(bag: Path, out: Path) -> tuple[float, float, int, float]:
    """(peak RSS MiB from RUSAGE_CHILDREN, the child's own figure, frames, seconds) of ingesting ``bag``
    in a subprocess. RUSAGE_CHILDREN holds the largest child so far: run the short flight first."""
    done = subprocess.run([sys.executable, __file__, "--child-ingest", str(bag), str(out)], capture_output=True,
                          text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"child ingest failed:\n{done.stderr[-2000:]}")
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # KiB on Linux
    frames, seconds, own_mb = done.stdout.split()[-3:]
    return children, float(own_mb), int(frames), float(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="short flights (a minute of CPU, not ten)")
    parser.add_argument("--child-ingest", nargs=2, metavar=("BAG", "OUT"), help=argparse.SUPPRESS)
    parser.add_argument("--keep", metavar="DIR", help="work in DIR and keep the bags and datasets")
    parser.add_argument("--repeat", type=int, default=2, help="runs of (a) and (c); the best is reported")
    args = parser.parse_args()
    if args.child_ingest:
        child_ingest(Path(args.child_ingest[0]), Path(args.child_ingest[1]))
        return

    speed_s, lerobot_frames = (6.0, 60) if args.quick else (20.0, 150)
    short_s, long_s = (10.0, 100.0) if args.quick else (60.0, 600.0)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_ingest_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        print(f"synthetic flight: {WIDTH}×{HEIGHT} JPEG at {FPS} fps, detections, gimbal at {GIMBAL_HZ} Hz "
              f"(ROS2 bag, MCAP storage) in {work}")
        jpegs = jpeg_frames()
        bag = work / "flight"
        shutil.rmtree(bag, ignore_errors=True)
        n = write_flight(bag, speed_s, jpegs)
        print(f"  {n} frames, {sum(p.stat().st_size for p in bag.iterdir()) / 1e6:.0f} MB")

        warm_imports()
        # Best of a few runs: on a shared machine the slowest run measures the neighbours.
        a = min((timed(lambda: run_flightrl(bag, work / "ds_flightrl")) for _ in range(args.repeat)),
                key=lambda r: r[1])
        c = min((timed(lambda: run_decode_only(bag)) for _ in range(args.repeat)), key=lambda r: r[1])
        b = timed(lambda: run_lerobot_defaults(bag, work / "ds_lerobot", lerobot_frames))
        fps_a, fps_b, fps_c = (r[0] / r[1] for r in (a, b, c))
        # CPU per frame says more than wall time on a shared machine: 2 cores / CPU per frame
        # bounds what 2 idle cores could do.
        for label, (frames, wall, cpu) in (("(a) flightrl ingest   ", a), ("(b) lerobot defaults  ", b),
                                           ("(c) read + JPEG decode", c)):
            print(f"{label} {frames:6d} frames {wall:7.2f} s {frames / wall:7.1f} frames/s   "
                  f"CPU {cpu / frames * 1e3:6.2f} ms/frame (2-core bound {2 * frames / cpu:6.0f} frames/s)")
        print(f"flightrl / lerobot defaults = {fps_a / fps_b:.1f}×   flightrl / decode limit = {fps_a / fps_c:.2f}   "
              f"target ≥ 90 frames/s: {'met' if fps_a >= 90 else 'NOT met'}")

        print(f"peak RSS, ingest in a subprocess: {short_s:.0f} s vs {long_s:.0f} s of flight")
        rows = []
        for seconds in (short_s, long_s):
            bag_m = work / f"flight_{int(seconds)}s"
            shutil.rmtree(bag_m, ignore_errors=True)
            write_flight(bag_m, seconds, jpegs)
            rss, own, frames, secs = peak_rss(bag_m, work / f"ds_{int(seconds)}s")
            rows.append(own)
            print(f"  {seconds:5.0f} s flight: {frames:6d} frames in {secs:7.1f} s ({frames / secs:5.1f} frames/s), "
                  f"peak RSS {own:7.1f} MiB (RUSAGE_CHILDREN so far {rss:7.1f} MiB)")
            shutil.rmtree(bag_m, ignore_errors=True)
            shutil.rmtree(work / f"ds_{int(seconds)}s", ignore_errors=True)
        ratio = rows[1] / rows[0]
        print(f"RSS ratio long/short = {ratio:.2f} (target ≤ 1.5: {'met' if ratio <= 1.5 else 'NOT met'})")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
