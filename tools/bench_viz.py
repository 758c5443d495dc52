"""How long logging a 300-frame 960×480 episode to rerun takes, and how big the recording is.

Budget (issue 7): ≤ 5 s on 2 cores. Two cases:

1. an evaluation episode: 300 real camera frames (GoPro Karma flight, resized to 960×480) with
   env-style infos, logged with ``record_eval_episodes`` (what ``flightrl train --rerun`` does);
2. a dataset episode: ``record_dataset_episode`` on a 300-frame 960×480 flightrl dataset,
   video decoding included (what ``flightrl view DATASET_DIR`` does).

Also times the JPEG encoding alone (``viz.log.jpeg_image`` over the same frames), for scale.

    .venv/bin/python tools/bench_viz.py [--frames 300] [--quality 75] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

KARMA = REPO.parent / "shared" / "data" / "real" / "gopro_karma" / "karma.mp4"
WIDTH, HEIGHT, FPS = 960, 480, 30.0


def real_frames(n: int) -> list[np.ndarray]:
    """n real flight frames at 960×480 (the Karma clip looped if short); a textured fallback without it."""
    import av
    import cv2

    frames = []
    if KARMA.exists():
        with av.open(str(KARMA)) as container:
            for frame in container.decode(video=0):
                frames.append(cv2.resize(frame.to_ndarray(format="rgb24"), (WIDTH, HEIGHT)))
                if len(frames) == n:
                    break
    else:
        print(f"note: {KARMA} not found; using synthetic noise frames (JPEG sizes will differ)")
        rng = np.random.default_rng(0)
        frames = [cv2.GaussianBlur(rng.integers(0, 255, (HEIGHT, WIDTH, 3), np.uint8), (5, 5), 0) for _ in range(8)]
    return [frames[i % len(frames)] for i in range(n)]


def env_infos(n: int) -> list[dict]:
    """Plausible GimbalTrackEnv infos: a target on a square, an aim point lagging it, continuous wind."""
    rng = np.random.default_rng(1)
    t = np.arange(n) / FPS
    target = np.stack([2.7 * np.cos(t / 3), 5.8 + 2.7 * np.sin(t / 3)], -1)
    aim = target + 0.3 * np.stack([np.sin(t), np.cos(t)], -1)
    infos = []
    for i in range(n):
        infos.append({
            "aim_error_m": aim[i] - target[i], "pixel_error": 20.0, "engaged": False, "out_of_frame": False,
            "target_xy": target[i], "aim_xy": aim[i], "wind_force": rng.uniform(-5, 5, 3),
            "command_dps": rng.normal(0, 10, 2), "yaw_deg": float(np.degrees(np.arctan2(aim[i, 0], aim[i, 1]))),
            "pitch_deg": -60.0, "drone_pos": np.array([0.0, 0.0, 10.0]),
        })
    return infos


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--quality", type=int, default=75)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    from flightrl.viz import record_dataset_episode, record_eval_episodes, trace_from_infos
    from flightrl.viz.log import jpeg_image
    from flightrl.viz.record import EvalEpisode
    from tests.factory import make_dataset

    frames = real_frames(args.frames)
    trace = trace_from_infos(env_infos(args.frames), width=WIDTH, height=HEIGHT, fps=FPS, hfov_deg=80.0,
                             rewards=np.zeros(args.frames - 1))
    budget = 5.0
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # Alternate the two timings, so load from other processes falls on both alike.
        jpeg, evals = [], []
        for r in range(args.repeat):
            start = time.perf_counter()
            for f in frames:
                jpeg_image(f, args.quality)
            jpeg.append(time.perf_counter() - start)
            start = time.perf_counter()
            out = record_eval_episodes(tmp / f"eval{r}.rrd", {"ddpg": EvalEpisode(trace, frames)},
                                       jpeg_quality=args.quality)
            evals.append(time.perf_counter() - start)
        eval_mb = out.stat().st_size / 1e6

        print(f"writing a {args.frames}-frame {WIDTH}x{HEIGHT} dataset for case 2 (not timed)...", flush=True)
        ds = make_dataset(tmp / "ds", episodes=(args.frames,), width=WIDTH, height=HEIGHT, fps=int(FPS))
        from flightrl.dataset.load import load_flight

        flight = load_flight(ds)
        views = []
        for r in range(args.repeat):
            start = time.perf_counter()
            out = record_dataset_episode(flight, tmp / f"ds{r}.rrd", 0, jpeg_quality=args.quality)
            views.append(time.perf_counter() - start)
        ds_mb = out.stat().st_size / 1e6

    def line(name: str, times: list[float], mb: float | None = None) -> str:
        best = min(times)
        size = f", {mb:.1f} MB ({mb * 1e3 / args.frames:.0f} kB/frame)" if mb is not None else ""
        return (f"{name:<44} best {best:5.2f} s  median {np.median(times):5.2f} s  "
                f"{best * 1e3 / args.frames:5.1f} ms/frame  {best / budget:4.2f} x budget{size}")

    print(f"\n{args.frames} frames {WIDTH}x{HEIGHT}, JPEG quality {args.quality}, {args.repeat} repeats, budget {budget} s")
    print(line("JPEG encode only (viz.log.jpeg_image)", jpeg))
    print(line("eval episode: record_eval_episodes", evals, eval_mb))
    print(line("dataset episode: record_dataset_episode", views, ds_mb))


if __name__ == "__main__":
    main()
