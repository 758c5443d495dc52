"""The pad detector's labelled test set: build it, run a detector on it, print recall and precision.

Pads of every style (``flightrl.ingest.detect.pad_styles``) are rendered onto real aerial frames
(AU-AIR, karma.mp4, read from ../shared/data and never copied into the repository) and onto the
sample flight's ground, at random size (16–220 px, log-uniform), yaw, tilt (0–55° off vertical),
perspective, exposure, shadow, blur, noise and JPEG quality; each frame's box is the projected
pad outline, exact. The set is written (JPEG files + labels.json) to a cache folder, never into
the repository, and rebuilt only when its recipe changes.

Recall counts a pad found when a reported box overlaps its true box with IoU ≥ 0.5; precision
counts every other box reported on the set as false. False detections are also counted on the
pad-free real frames themselves (karma.mp4's 362 frames, AU-AIR's 80) at their own sizes.

    .venv/bin/python tools/pad_testset.py [--per-style 300] [--out DIR] [--detector pad] [--markdown]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flightrl.ingest.detect.pad_styles import PAD_STYLES, draw_scene_params, render_scene_jpeg  # noqa: E402

WIDTH, HEIGHT = 960, 480
RECIPE = 1
"""Bump when the set's making changes: the cached copy is then rebuilt."""
SIZE_BINS = (16, 20, 30, 45, 70, 110, 221)
TILT_BINS = (0, 15, 30, 45, 56)


def shared_data() -> Path:
    return Path(os.environ.get("FLIGHTRL_SHARED_DATA", REPO.parent / "shared" / "data"))


def cache_dir() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "flightrl" / "pad_testset"


# --- backgrounds -------------------------------------------------------------------------------------


def fit(frame: np.ndarray, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """Scale to cover width × height, then crop the middle."""
    scale = max(width / frame.shape[1], height / frame.shape[0])
    resized = cv2.resize(frame, (round(frame.shape[1] * scale), round(frame.shape[0] * scale)),
                         interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    y, x = (resized.shape[0] - height) // 2, (resized.shape[1] - width) // 2
    return np.ascontiguousarray(resized[y : y + height, x : x + width])


def auair_frames(data: Path) -> list[np.ndarray]:
    """AU-AIR's 80 real aerial frames (1920×1080, traffic scenes: no landing pad), RGB."""
    folder = data / "real" / "auair_subset" / "images"
    return [cv2.imread(str(p), cv2.IMREAD_COLOR)[..., ::-1].copy() for p in sorted(folder.glob("*.jpg"))]


def karma_frames(data: Path, step: int = 1) -> list[np.ndarray]:
    """karma.mp4 (a real coastline flight, 854×480, no landing pad), every ``step``-th frame, RGB."""
    import av

    with av.open(str(data / "real" / "gopro_karma" / "karma.mp4")) as container:
        return [f.to_ndarray(format="rgb24") for i, f in enumerate(container.decode(video=0)) if i % step == 0]


def ground_frames(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Crops of the sample flight's ground (grass, dirt, a road, bushes), 0.6–1.5× its scale."""
    from flightrl.sample_flight import SampleFlightConfig, ground_texture

    ground, _ = ground_texture(SampleFlightConfig(), np.random.default_rng(1))
    out = []
    for _ in range(n):
        scale = rng.uniform(0.6, 1.5)
        w, h = int(WIDTH / scale), int(HEIGHT / scale)
        x, y = rng.integers(0, ground.shape[1] - w), rng.integers(0, ground.shape[0] - h)
        out.append(cv2.resize(ground[y : y + h, x : x + w], (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR))
    return out


def backgrounds(data: Path, rng: np.random.Generator) -> list[tuple[str, np.ndarray]]:
    """(source, 960×480 RGB frame): AU-AIR, every 4th karma.mp4 frame, 30 crops of the sample ground."""
    return ([("auair", fit(f)) for f in auair_frames(data)] + [("karma", fit(f)) for f in karma_frames(data, 4)]
            + [("ground", f) for f in ground_frames(30, rng)])


# --- the set ---------------------------------------------------------------------------------------


def build(out: Path, per_style: int, seed: int = 0) -> list[dict]:
    """Write the set to ``out`` (unless there already, same recipe) and return its labels."""
    key = hashlib.sha256(json.dumps([RECIPE, per_style, seed, PAD_STYLES]).encode()).hexdigest()[:12]
    labels_path = out / "labels.json"
    if labels_path.exists():
        stored = json.loads(labels_path.read_text())
        if stored.get("key") == key:
            return stored["frames"]
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    pool = backgrounds(shared_data(), rng)
    frames = []
    for style in PAD_STYLES:
        for i in range(per_style):
            source, background = pool[int(rng.integers(len(pool)))]
            params = draw_scene_params(style, rng, WIDTH, HEIGHT)
            jpeg, box = render_scene_jpeg(background, params, rng)
            name = f"{style}_{i:04d}.jpg"
            (out / name).write_bytes(jpeg)
            frames.append({"file": name, "background": source, "box": [float(v) for v in box], **vars(params)})
    labels_path.write_text(json.dumps({"key": key, "frames": frames}))
    return frames


def read_rgb(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_COLOR)[..., ::-1].copy()


def iou(box, truth) -> float:
    ax0, ay0, ax1, ay1 = box.cx - box.w / 2, box.cy - box.h / 2, box.cx + box.w / 2, box.cy + box.h / 2
    bx0, by0 = truth[0] - truth[2] / 2, truth[1] - truth[3] / 2
    bx1, by1 = truth[0] + truth[2] / 2, truth[1] + truth[3] / 2
    inter = max(0.0, min(ax1, bx1) - max(ax0, bx0)) * max(0.0, min(ay1, by1) - max(ay0, by0))
    return inter / (box.w * box.h + truth[2] * truth[3] - inter)


def score(detector, folder: Path, frames: list[dict], batch: int = 16) -> list[dict]:
    """Each labelled frame with ``hit`` (a box with IoU ≥ 0.5), ``false`` (other boxes) and ``best_iou``."""
    results = []
    for start in range(0, len(frames), batch):
        chunk = frames[start : start + batch]
        found = detector.detect([read_rgb(folder / f["file"]) for f in chunk])
        for label, boxes in zip(chunk, found, strict=True):
            ious = [iou(b, label["box"]) for b in boxes]
            hits = sum(v >= 0.5 for v in ious)
            results.append({**label, "hit": hits > 0, "false": len(boxes) - min(hits, 1),
                            "best_iou": max(ious, default=0.0)})
    return results


def pad_free_frames(data: Path) -> Iterator[tuple[str, np.ndarray]]:
    for frame in karma_frames(data):
        yield "karma.mp4", frame
    for frame in auair_frames(data):
        yield "AU-AIR", frame


def false_on_real(detector, data: Path) -> dict[str, tuple[int, int]]:
    """{source: (frames with a false box, frames)} on the pad-free real frames at their own size."""
    counts: dict[str, list[int]] = {}
    for source, frame in pad_free_frames(data):
        entry = counts.setdefault(source, [0, 0])
        entry[0] += bool(detector.detect([frame])[0])
        entry[1] += 1
    return {k: (v[0], v[1]) for k, v in counts.items()}


# --- the report --------------------------------------------------------------------------------------


def _rate(rows: list[dict]) -> str:
    if not rows:
        return "–"
    return f"{100 * np.mean([r['hit'] for r in rows]):.0f}%"


def _precision(rows: list[dict]) -> str:
    hits, false = sum(r["hit"] for r in rows), sum(r["false"] for r in rows)
    return f"{100 * hits / (hits + false):.1f}%" if hits + false else "–"


def pad_px(row: dict) -> float:
    """A labelled pad's size in its frame: the widest side of its true box. (``size_px`` is the scene's nominal
    size, the projected extent of the pad's square texture: a round pad's box is 0.71–1 of it, by its yaw.)"""
    return max(row["box"][2], row["box"][3])


def in_scope(row: dict) -> bool:
    """The must-show's range: pads ≥ 30 px across, ≤ 45° off vertical."""
    return pad_px(row) >= 30 and row["tilt_deg"] <= 45


def _bins(edges) -> list[tuple[float, float, str]]:
    return [(lo, hi, f"{lo}–{hi - 1}" if i < len(edges) - 2 else f"≥ {lo}") for i, (lo, hi) in
            enumerate(zip(edges[:-1], edges[1:], strict=True))]


def report(results: list[dict], real: dict[str, tuple[int, int]] | None) -> str:
    """Markdown tables: by style; recall against size and against tilt (per style and all)."""
    styles = [s for s in PAD_STYLES if any(r["style"] == s for r in results)]
    lines = ["| style | frames | recall, all | recall, ≥ 30 px and ≤ 45° | precision |", "|---|---|---|---|---|"]
    for style in [*styles, "all"]:
        rows = [r for r in results if style in ("all", r["style"])]
        scoped = [r for r in rows if in_scope(r)]
        lines.append(f"| {style} | {len(rows)} | {_rate(rows)} | {_rate(scoped)} ({len(scoped)}) | {_precision(rows)} |")
    size_bins, tilt_bins = _bins(SIZE_BINS), _bins(TILT_BINS)
    lines += ["", "Recall against pad size (px, widest side of the box), tilt ≤ 45°:", "",
              "| style | " + " | ".join(b[2] for b in size_bins) + " |", "|---" * (len(size_bins) + 1) + "|"]
    for style in [*styles, "all"]:
        cells = [_rate([r for r in results if style in ("all", r["style"]) and r["tilt_deg"] <= 45
                        and lo <= pad_px(r) < hi]) for lo, hi, _ in size_bins]
        lines.append(f"| {style} | " + " | ".join(cells) + " |")
    lines += ["", "Recall against tilt (degrees off vertical), pads ≥ 30 px:", "",
              "| style | " + " | ".join(b[2] for b in tilt_bins) + " |", "|---" * (len(tilt_bins) + 1) + "|"]
    for style in [*styles, "all"]:
        cells = [_rate([r for r in results if style in ("all", r["style"]) and pad_px(r) >= 30
                        and lo <= r["tilt_deg"] < hi]) for lo, hi, _ in tilt_bins]
        lines.append(f"| {style} | " + " | ".join(cells) + " |")
    if real:
        frames = sum(n for _, n in real.values())
        false = sum(k for k, _ in real.values())
        parts = ", ".join(f"{src} {k}/{n}" for src, (k, n) in real.items())
        lines += ["", f"False detections on pad-free real frames: {false} of {frames} frames "
                      f"({1000 * false / frames:.1f} per 1,000; {parts})."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-style", type=int, default=300, help="frames per pad style (default 300)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help=f"where the set is kept (default {cache_dir()})")
    parser.add_argument("--styles", nargs="+", choices=PAD_STYLES, default=None, help="score only these styles")
    parser.add_argument("--skip-real", action="store_true", help="do not count false pads on the pad-free frames")
    parser.add_argument("--failures", type=Path, default=None, help="write the missed frames' names here")
    args = parser.parse_args(argv)

    from flightrl.ingest.detect import make_detector

    if not (shared_data() / "real").is_dir():
        print(f"needs the real frames under {shared_data()} (set FLIGHTRL_SHARED_DATA)", file=sys.stderr)
        return 2
    out = args.out or cache_dir() / f"seed{args.seed}_n{args.per_style}"
    started = time.perf_counter()
    frames = build(out, args.per_style, args.seed)
    print(f"labelled set: {len(frames)} frames in {out} ({time.perf_counter() - started:.0f} s)", file=sys.stderr)
    if args.styles:
        frames = [f for f in frames if f["style"] in args.styles]
    detector = make_detector("pad", pad_every_frame=True)  # independent frames, not a flight
    started = time.perf_counter()
    results = score(detector, out, frames)
    print(f"scored in {time.perf_counter() - started:.1f} s", file=sys.stderr)
    real = None if args.skip_real else false_on_real(detector, shared_data())
    print(report(results, real))
    if args.failures:
        args.failures.write_text("\n".join(f"{r['file']} size={pad_px(r):.0f} tilt={r['tilt_deg']:.0f} "
                                           f"iou={r['best_iou']:.2f} false={r['false']}" for r in results
                                           if not r["hit"] or r["false"]) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
