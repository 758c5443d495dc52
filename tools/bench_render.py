"""Rendering speed of the replay environment's camera view (target: ≥ 100 frames/s at 960×480 on 2 cores).

The renderer is built once from real AU-AIR frames (1920×1080 JPEGs: a 1919×1079 ground texture,
a car as the target), then renders a wobbling tracking trajectory: yaw and pitch sweeping around
the nominal pose, hover drift and shake, the target moving. Timed with OpenCV on 1 and on 2
threads; wall-clock and CPU time both printed (on a shared machine wall time is noisy, CPU time
per frame is the steadier figure).

    .venv/bin/python tools/bench_render.py [--frames 600] [--width 960 --height 480]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from flightrl.env import camera
from flightrl.env.render import RenderState, SceneRenderer

AUAIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "auair_subset"
TARGET_FPS = 100.0


def renderer_for(width: int, height: int) -> SceneRenderer:
    """AU-AIR frames when present; else a synthetic ground of the same size (the speed is the same)."""
    if AUAIR.is_dir():
        annotations = {a["image_name"]: a for a in json.loads((AUAIR / "annotations.json").read_text())["annotations"]}
        ground = cv2.cvtColor(cv2.imread(str(AUAIR / "images" / "frame_20190829091111_x_0000249.jpg")),
                              cv2.COLOR_BGR2RGB)
        name = "frame_20190829091111_x_0001973.jpg"
        box = annotations[name]["bbox"][0]
        car = cv2.cvtColor(cv2.imread(str(AUAIR / "images" / name)), cv2.COLOR_BGR2RGB)
        car = car[box["top"]:box["top"] + box["height"], box["left"]:box["left"] + box["width"]]
        source = "AU-AIR 1920x1080"
    else:
        rng = np.random.default_rng(0)
        ground = cv2.GaussianBlur(rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8), (0, 0), 3)
        car = np.full((185, 420, 3), 230, np.uint8)
        source = "synthetic 1920x1080 (AU-AIR not found)"
    print(f"ground: {source}")
    return SceneRenderer.from_images(ground, car, width, height, 80.0, altitude_m=10.0, ground_altitude_m=15.0)


def trajectory(n: int, seed: int = 0) -> list[RenderState]:
    """A tracking episode's poses: gimbal sweeping around −60°, drift + shake, target walking."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    yaw = 25.0 * np.sin(0.7 * t) + rng.normal(0, 0.3, n)
    pitch = -60.0 + 12.0 * np.sin(0.45 * t) + rng.normal(0, 0.3, n)
    drift = np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0) * [1, 1, 0.2]
    states = []
    for k in range(n):
        cam = np.array([0.0, 0.0, 10.0]) + drift[k]
        aim, _ = camera.aim_point(cam, yaw[k], pitch[k])
        offset = 1.5 * np.array([np.cos(0.3 * t[k]), np.sin(0.5 * t[k])])
        states.append(RenderState(cam, float(yaw[k]), float(pitch[k]), aim + offset, 4.5))
    return states


def timed(renderer: SceneRenderer, states: list[RenderState]) -> tuple[float, float]:
    """(frames/s wall, CPU ms per frame of this process, all its threads)."""
    for state in states[:20]:  # warm-up: caches, OpenCV's thread pool
        renderer.render(state)
    wall, cpu = time.perf_counter(), time.process_time()
    for state in states:
        renderer.render(state)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return len(states) / wall, 1000.0 * cpu / len(states)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--width", type=int, default=960)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs (load on a shared machine)")
    args = parser.parse_args()

    start = time.perf_counter()
    renderer = renderer_for(args.width, args.height)
    print(f"build (texture + patch): {1000 * (time.perf_counter() - start):.0f} ms, texture "
          f"{renderer.texture.image.shape[1]}x{renderer.texture.image.shape[0]}")
    states = trajectory(args.frames)
    no_target = [RenderState(s.cam_pos, s.yaw_deg, s.pitch_deg, s.target_xy, s.target_size_m, False) for s in states]
    threads_before = cv2.getNumThreads()
    results = {}
    for threads in (1, 2):
        cv2.setNumThreads(threads)
        runs = [timed(renderer, states) for _ in range(args.repeats)]
        fps, cpu_ms = max(r[0] for r in runs), min(r[1] for r in runs)
        ground_cpu = min(timed(renderer, no_target)[1] for _ in range(args.repeats))
        results[threads] = fps
        print(f"cv2 threads={threads}: wall {fps:7.1f} frames/s ({fps / TARGET_FPS:.2f}x the {TARGET_FPS:.0f} fps "
              f"target); CPU {cpu_ms:.2f} ms/frame = {1000 / cpu_ms:.0f} frames/s per core "
              f"({1000 / cpu_ms / TARGET_FPS:.2f}x); of which ground {ground_cpu:.2f} ms, "
              f"target composite {cpu_ms - ground_cpu:.2f} ms")
    cv2.setNumThreads(threads_before)
    print(f"{args.width}x{args.height}, {args.frames} frames, best of {args.repeats}; "
          f"2 threads / 1 thread = {results[2] / results[1]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
