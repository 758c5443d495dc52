"""The pad detector through flights: a found pad followed (the ingest default: its look matched between
window searches), its window searched on every frame, and every frame searched whole (``--pad-every-frame``):
recall, false boxes and speed, side by side.

Each flight is 90 frames (3 s at 30 fps) of one pad rendered with exact boxes into a real aerial
frame (AU-AIR, karma.mp4, read from ../shared/data) or the sample flight's ground, which moves with
it: drift over ±30% of the frame, ±30° of turn, ±25% of altitude, tilt swaying ±5° about its own
(``pad_styles.render_flight``), and 9 frames with the pad out of view; pads 30–220 px (the scenes' nominal
size, ``SceneParams.size_px``: a round pad's box is 0.71–1 of it), ≤ 45° off vertical, the labelled set's
exposure, shadow, blur, noise and JPEG quality. karma.mp4 itself (362 frames, no pad) is the pad-free flight:
false boxes counted on it in every mode.

Recall counts the frames with the pad wholly in view where a box overlaps its true box with
IoU ≥ 0.5; a box in any other frame, or one that misses the pad, is false. Speed is frames per
CPU-second of this process (all threads summed), the detectors run one frame at a time.

    .venv/bin/python tools/bench_pad_flights.py [--per-style 3] [--seed 0] [--frames 90] [--modes window followed]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

from pad_testset import HEIGHT, WIDTH, backgrounds, iou, karma_frames, shared_data  # noqa: E402

from flightrl.cli.options import field_changes  # noqa: E402
from flightrl.ingest.detect.pad import PadDetector  # noqa: E402
from flightrl.ingest.detect.pad_follow import FollowConfig, PadFollower  # noqa: E402
from flightrl.ingest.detect.pad_styles import PAD_STYLES, decode_jpeg, draw_scene_params, render_flight  # noqa: E402

MODES = ("every frame", "window", "followed")
"""``every frame``: the whole-frame search on each frame (``--pad-every-frame``); ``window``: a followed pad's window
searched on every frame (``FollowConfig(verify_every=1)``, the follower before its look was matched); ``followed``:
the ingest default, the look matched between window searches."""


def flights(per_style: int, seed: int, frames: int):
    """(style, JPEG frames, (frames, 4) true boxes) for ``per_style`` flights of each style."""
    rng = np.random.default_rng(seed)
    pool = backgrounds(shared_data(), rng)
    for style in PAD_STYLES:
        for _ in range(per_style):
            _, background = pool[int(rng.integers(len(pool)))]
            params = draw_scene_params(style, rng, WIDTH, HEIGHT, size_range=(30.0, 220.0), tilt_max=45.0)
            jpegs, truth = render_flight(background, params, frames, rng)
            yield style, jpegs, truth


def run(mode: str, frames: list[np.ndarray], follow: dict | None = None) -> tuple[list, float]:
    """(boxes per frame, CPU seconds) of one flight, its frames handed over as ingest does; ``follow``: changes
    of the `FollowConfig` the two following modes run with (``--follow``)."""
    started = time.process_time()
    if mode == "every frame":
        detector = PadDetector(threads=1)
        boxes = [detector.detect_one(f) for f in frames]
    else:
        config = replace(FollowConfig(), **{**(follow or {}), **({"verify_every": 1} if mode == "window" else {})})
        boxes = PadFollower(PadDetector(threads=1), config).detect_flight(frames)
    return boxes, time.process_time() - started


def tally(boxes: list, truth: np.ndarray | None) -> tuple[int, int, int]:
    """(frames with the pad in view, of them found, false boxes)."""
    in_view = found = false = 0
    for i, frame_boxes in enumerate(boxes):
        t = None if truth is None or np.isnan(truth[i, 0]) else truth[i]
        hit = t is not None and any(iou(b, t) >= 0.5 for b in frame_boxes)
        in_view += t is not None
        found += hit
        false += len(frame_boxes) - hit
    return in_view, found, false


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-style", type=int, default=3, help="flights per pad style (default 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=90, help="frames per flight (default 90)")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES),
                        help="the modes to run, side by side (default all: " + ", ".join(MODES) + ")")
    parser.add_argument("--follow", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="change FollowConfig fields of the following modes (search_every=16 refresh_every=60): "
                             "their cadences, windows and matching")
    args = parser.parse_args(argv)
    follow = field_changes(args.follow, FollowConfig(), parser, "--follow")
    if not (shared_data() / "real").is_dir():
        print(f"needs the real frames under {shared_data()} (set FLIGHTRL_SHARED_DATA)", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    modes = [m for m in MODES if m in args.modes]
    rows: dict[str, dict[str, np.ndarray]] = {}
    cpu = {mode: [0.0, 0] for mode in modes}
    for style, jpegs, truth in flights(args.per_style, args.seed, args.frames):
        frames = [decode_jpeg(j) for j in jpegs]
        for mode in modes:
            boxes, seconds = run(mode, frames, follow)
            cpu[mode][0] += seconds
            cpu[mode][1] += len(frames)
            counts = rows.setdefault(style, {}).setdefault(mode, np.zeros(3, int))
            counts += tally(boxes, truth)
        print(f"{style}: " + ", ".join(f"{m} {rows[style][m][1]}/{rows[style][m][0]}" for m in modes),
              file=sys.stderr, flush=True)
    karma = karma_frames(shared_data())
    karma_counts, karma_cpu = {}, {}
    for mode in modes:
        boxes, seconds = run(mode, karma, follow)
        karma_counts[mode], karma_cpu[mode] = tally(boxes, None)[2], len(karma) / seconds

    arrow = " → ".join(modes)
    changed = f" (FollowConfig {', '.join(args.follow)})" if follow else ""
    print(f"{args.per_style} flights of {args.frames} frames per style, seed {args.seed}{changed}; "
          f"recall (IoU ≥ 0.5) of the frames with the pad in view and false boxes, {arrow}:\n")
    print("| style | frames in view | recall | false boxes |\n|---|---|---|---|")
    total = {mode: np.zeros(3, int) for mode in modes}
    for style, by_mode in [*rows.items(), ("all", total)]:
        if style != "all":
            for mode in modes:
                total[mode] += by_mode[mode]
        recall = " → ".join(f"{100 * by_mode[m][1] / by_mode[m][0]:.1f}" for m in modes)
        false = " → ".join(str(by_mode[m][2]) for m in modes)
        print(f"| {style} | {by_mode[modes[0]][0]} | {recall}% | {false} |")
    speed = {mode: n / s for mode, (s, n) in cpu.items()}
    print(f"\nframes per CPU-second on the pad flights, {arrow}: " + " → ".join(f"{speed[m]:.1f}" for m in modes)
          + _ratio(speed, modes))
    print(f"karma.mp4 ({len(karma)} frames, no pad), {arrow}: false boxes "
          + " → ".join(str(karma_counts[m]) for m in modes) + "; frames per CPU-second "
          + " → ".join(f"{karma_cpu[m]:.1f}" for m in modes) + _ratio(karma_cpu, modes))
    print(f"load average: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


def _ratio(speed: dict[str, float], modes: list[str]) -> str:
    """The last mode's speed as a multiple of each earlier one's."""
    last = modes[-1]
    return "".join(f"; {last} {speed[last] / speed[m]:.2f}x {m}" for m in modes[:-1])


if __name__ == "__main__":
    sys.exit(main())
