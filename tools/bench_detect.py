"""Benchmark the ingest detectors on the CPU: frames per second, end to end.

* YOLO: a network of yolov8n's architecture and size (Conv-BN-SiLU backbone with C2f blocks,
  SPPF, PAN neck, decoupled DFL head; ≈ 8.7 GFLOPs at 640×640, 3.2 M parameters; random
  weights, since no weights are downloaded) exported to ONNX with output [1, 84, 8400], run
  through ``YoloDetector`` on 960×480 frames: letterbox + inference + decode + NMS.
  Target: ≥ 15 frames/s on 2 cores.
* Pad: ``PadDetector`` (and with ``--pad-fast``: stable regions searched at 480 wide) on 960×480
  frames of synthetic H pads (the pad tests' scenes), and on 960×480 crops of real aerial frames
  (AU-AIR, karma.mp4; busier: more candidate marks).
  Target: ≥ 200 frames/s.
* Pad through a flight (the ingest default, ``PadFollower``: found pads followed in a window, the whole
  frame searched on a cadence): 7 rendered 90-frame pad flights (``tools/bench_pad_flights.py``, one a
  style, seed 0) and karma.mp4 as a flight (362 frames, no pad), on the cores this process may use.
* Track: ``BoxTracker`` (``--detector track``) following a box through 960×480 views of a real
  AU-AIR frame panned, zoomed and rolled (the tracker tests' flights), forward from frame 0.

    .venv/bin/python tools/bench_detect.py [--frames 64] [--threads N] [--skip-yolo] [--baseline REV]

``--baseline REV`` times the pad detector of git revision REV beside the working tree's, on the
same frames, alternating, so both see the same machine load.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def build_yolov8n_like(num_classes: int = 80):
    """yolov8n's layers (ultralytics yolov8.yaml, scale n: depth 0.33, width 0.25), in plain torch."""
    import torch
    from torch import nn

    class Conv(nn.Sequential):
        def __init__(self, c_in, c_out, k=1, s=1):
            super().__init__(
                nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False), nn.BatchNorm2d(c_out), nn.SiLU()
            )

    class Bottleneck(nn.Module):
        def __init__(self, c, shortcut):
            super().__init__()
            self.cv1, self.cv2, self.add = Conv(c, c, 3), Conv(c, c, 3), shortcut

        def forward(self, x):
            y = self.cv2(self.cv1(x))
            return x + y if self.add else y

    class C2f(nn.Module):
        def __init__(self, c_in, c_out, n=1, shortcut=False):
            super().__init__()
            self.c = c_out // 2
            self.cv1 = Conv(c_in, 2 * self.c)
            self.cv2 = Conv((2 + n) * self.c, c_out)
            self.m = nn.ModuleList(Bottleneck(self.c, shortcut) for _ in range(n))

        def forward(self, x):
            ys = list(self.cv1(x).chunk(2, 1))
            ys.extend(m(ys[-1]) for m in self.m)
            return self.cv2(torch.cat(ys, 1))

    class SPPF(nn.Module):
        def __init__(self, c_in, c_out, k=5):
            super().__init__()
            self.cv1, self.cv2 = Conv(c_in, c_in // 2), Conv(c_in // 2 * 4, c_out)
            self.pool = nn.MaxPool2d(k, 1, k // 2)

        def forward(self, x):
            y = [self.cv1(x)]
            y.extend(self.pool(y[-1]) for _ in range(3))
            return self.cv2(torch.cat(y, 1))

    class Detect(nn.Module):
        reg_max = 16

        def __init__(self, nc, channels, strides=(8, 16, 32)):
            super().__init__()
            c2, c3 = max(16, channels[0] // 4, self.reg_max * 4), max(channels[0], min(nc, 100))
            self.box = nn.ModuleList(
                nn.Sequential(Conv(c, c2, 3), Conv(c2, c2, 3), nn.Conv2d(c2, 4 * self.reg_max, 1))
                for c in channels
            )
            self.cls = nn.ModuleList(
                nn.Sequential(Conv(c, c3, 3), Conv(c3, c3, 3), nn.Conv2d(c3, nc, 1)) for c in channels
            )
            self.strides = strides
            for head, s in zip(self.cls, strides, strict=True):  # ultralytics' prior: few anchors fire
                nn.init.constant_(head[-1].bias, math.log(5 / nc / (640 / s) ** 2))
            self.register_buffer("bins", torch.arange(self.reg_max, dtype=torch.float32).view(1, 1, -1, 1))

        def forward(self, features):
            boxes, scores, anchors, strides = [], [], [], []
            for x, box, cls, s in zip(features, self.box, self.cls, self.strides, strict=True):
                b, _, h, w = x.shape
                boxes.append(box(x).view(b, 4 * self.reg_max, -1))
                scores.append(cls(x).view(b, -1, h * w))
                ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
                anchors.append(torch.stack([xs.flatten(), ys.flatten()]))
                strides.append(torch.full((1, h * w), float(s)))
            dist = torch.cat(boxes, 2).view(b, 4, self.reg_max, -1).softmax(2)
            dist = (dist * self.bins).sum(2)  # distribution focal loss → distances (l, t, r, b)
            anchor, stride = torch.cat(anchors, 1), torch.cat(strides, 1)
            lt, rb = dist[:, :2], dist[:, 2:]
            xywh = torch.cat([anchor + (rb - lt) / 2, lt + rb], 1) * stride
            return torch.cat([xywh, torch.cat(scores, 2).sigmoid()], 1)

    class YoloV8n(nn.Module):
        def __init__(self, nc):
            super().__init__()
            self.stem = nn.Sequential(Conv(3, 16, 3, 2), Conv(16, 32, 3, 2), C2f(32, 32, 1, True))
            self.p3 = nn.Sequential(Conv(32, 64, 3, 2), C2f(64, 64, 2, True))
            self.p4 = nn.Sequential(Conv(64, 128, 3, 2), C2f(128, 128, 2, True))
            self.p5 = nn.Sequential(Conv(128, 256, 3, 2), C2f(256, 256, 1, True), SPPF(256, 256))
            self.up = nn.Upsample(scale_factor=2, mode="nearest")
            self.top_down4, self.top_down3 = C2f(384, 128), C2f(192, 64)
            self.down3, self.bottom_up4 = Conv(64, 64, 3, 2), C2f(192, 128)
            self.down4, self.bottom_up5 = Conv(128, 128, 3, 2), C2f(384, 256)
            self.detect = Detect(nc, (64, 128, 256))

        def forward(self, x):
            p3 = self.p3(self.stem(x))
            p4 = self.p4(p3)
            p5 = self.p5(p4)
            t4 = self.top_down4(torch.cat([self.up(p5), p4], 1))
            out3 = self.top_down3(torch.cat([self.up(t4), p3], 1))
            out4 = self.bottom_up4(torch.cat([self.down3(out3), t4], 1))
            out5 = self.bottom_up5(torch.cat([self.down4(out4), p5], 1))
            return self.detect([out3, out4, out5])

    return YoloV8n(num_classes).eval()


def conv_flops(model, size: int = 640) -> float:
    """FLOPs of one 3×size×size forward pass: 2 × multiply-accumulates of every convolution."""
    import torch

    macs = []

    def hook(module, _inputs, output):
        k_h, k_w = module.kernel_size
        macs.append(output.numel() * (module.in_channels // module.groups) * k_h * k_w)

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.no_grad():
        model(torch.zeros(1, 3, size, size))
    for h in handles:
        h.remove()
    return 2.0 * sum(macs)


def export_yolo(path: Path, num_classes: int = 80) -> tuple[float, int]:
    import onnx
    import torch

    torch.manual_seed(0)
    model = build_yolov8n_like(num_classes)
    flops = conv_flops(model)
    params = sum(p.numel() for p in model.parameters())
    torch.onnx.export(
        model,
        (torch.zeros(1, 3, 640, 640),),
        str(path),
        input_names=["images"],
        output_names=["output0"],
        dynamic_axes={"images": {0: "batch"}, "output0": {0: "batch"}},
        opset_version=17,
        dynamo=False,
    )
    proto = onnx.load(str(path))
    names = {i: f"class{i}" for i in range(num_classes)}
    for key, value in {"stride": "32", "names": repr(names)}.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(path))
    return flops, params


def pad_frames(n: int, width: int = 960, height: int = 480) -> list[np.ndarray]:
    """Drawn pads of every style, size and tilt on textured ground (the pad tests' scenes)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.test_detect_pad import draw_pad_scene

    rng = np.random.default_rng(0)
    return [draw_pad_scene(rng, width, height)[0] for _ in range(n)]


def real_frames() -> list[np.ndarray]:
    """960×480 crops of the pad-free real frames under ../shared/data (none where it is absent)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import pad_testset

    if not (pad_testset.shared_data() / "real").is_dir():
        return []
    data = pad_testset.shared_data()
    return [pad_testset.fit(f) for f in pad_testset.karma_frames(data, 6)] + [
        pad_testset.fit(f) for f in pad_testset.auair_frames(data)]


def time_track() -> tuple[float, float]:
    """(frames/s, frames per CPU-second) of the tracker over an 80-frame warped AU-AIR flight."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from flightrl.ingest.detect.track import BoxTracker
    from tests.test_detect_track import auair_target, true_boxes, warped_flight

    source, (x, y, w, h) = auair_target(25)
    frames, maps = warped_flight(source, (x, y, w, h))
    cx, cy, bw, bh = true_boxes(maps[:1], np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]))[0]
    tracker = BoxTracker((cx - bw / 2, cy - bh / 2, bw, bh))
    wall, cpu = time.perf_counter(), time.process_time()
    tracker.follow(enumerate(frames), np.arange(len(frames)) / 10)
    return len(frames) / (time.perf_counter() - wall), len(frames) / (time.process_time() - cpu)


def time_follow() -> dict[str, tuple[float, float]]:
    """{what: (frames/s, frames per CPU-second)} of the pad follower through the rendered pad flights
    and through karma.mp4, a fresh follower a flight, the frames handed over as ingest does."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_pad_flights

    from flightrl.ingest.detect.pad import PadDetector
    from flightrl.ingest.detect.pad_follow import PadFollower
    from flightrl.ingest.detect.pad_styles import decode_jpeg

    pads = [[decode_jpeg(j) for j in jpegs] for _, jpegs, _ in bench_pad_flights.flights(1, 0, 90)]
    karma = bench_pad_flights.karma_frames(bench_pad_flights.shared_data())
    timed = {}
    for what, flights in (("7 rendered pad flights", pads), (f"karma.mp4 ({len(karma)} frames, no pad)", [karma])):
        wall, cpu, frames = time.perf_counter(), time.process_time(), 0
        for flight in flights:
            PadFollower(PadDetector()).detect_flight(flight)
            frames += len(flight)
        timed[what] = frames / (time.perf_counter() - wall), frames / (time.process_time() - cpu)
    return timed


PAD_MODULES = ("pad", "pad_outline", "pad_nested", "pad_regions", "pad_ring", "platform", "fiducial")
"""The pad detector's own modules (a revision may lack the newer ones)."""


def baseline_pad_detector(rev: str, folder: Path):
    """``PadDetector`` class of git revision ``rev``: its pad modules written into ``folder`` as
    package ``baseline_pad`` (imports between them redirected there) and imported."""
    import importlib
    import re
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    package = folder / "baseline_pad"
    package.mkdir(parents=True, exist_ok=True)
    (package / "__init__.py").write_text("")
    own = "|".join(PAD_MODULES)
    for name in PAD_MODULES:
        shown = subprocess.run(["git", "show", f"{rev}:flightrl/ingest/detect/{name}.py"], cwd=repo,
                               capture_output=True, text=True)
        if shown.returncode:
            continue  # a module newer than ``rev``
        text = shown.stdout
        text = re.sub(rf"flightrl\.ingest\.detect\.({own})\b", r"baseline_pad.\1", text)
        (package / f"{name}.py").write_text(text)
    sys.path.insert(0, str(folder))
    return importlib.import_module("baseline_pad.pad").PadDetector


def time_pair(detectors: dict, frames: list[np.ndarray], batch: int = 8, rounds: int = 3) -> dict:
    """{label: (frames/s, frames per CPU-second)} of each detector, best of ``rounds`` rounds, the
    detectors taking turns within each round."""
    best = {label: (0.0, 0.0) for label in detectors}
    for _ in range(rounds):
        for label, detector in detectors.items():
            fps, cpu_fps = time_fps(detector.detect, frames, batch, repeats=1)
            best[label] = (max(best[label][0], fps), max(best[label][1], cpu_fps))
    return best


def time_fps(fn, frames: list[np.ndarray], batch: int, repeats: int = 2) -> tuple[float, float]:
    """(frames per wall-clock second, frames per CPU-second of this process), best of repeats.

    On a shared machine the wall figure drops with other people's load; the CPU figure (all
    threads summed) barely moves, so it shows what the code itself costs.
    """
    fn(frames[:batch])  # warm-up: allocations, ORT's first-run planning
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        for i in range(0, len(frames), batch):
            fn(frames[i : i + batch])
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return len(frames) / best_wall, len(frames) / best_cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--threads", type=int, default=None, help="onnxruntime intra-op threads")
    parser.add_argument("--skip-yolo", action="store_true")
    parser.add_argument("--baseline", default=None, metavar="REV", help="also time the pad detector of git revision REV")
    args = parser.parse_args()

    from flightrl.ingest.detect.pad import PadDetector
    from flightrl.ingest.detect.yolo import YoloDetector, cpu_threads, quantize_int8

    print(f"cores available: {cpu_threads()}")
    rng = np.random.default_rng(0)
    if not args.skip_yolo:
        with tempfile.TemporaryDirectory() as tmp:
            weights = Path(tmp) / "yolov8n_like.onnx"
            flops, params = export_yolo(weights)
            print(
                f"yolov8n-like: {flops / 1e9:.2f} GFLOPs at 640x640, {params / 1e6:.2f} M params, output [1, 84, 8400]"
            )
            # Smooth random frames (noise upsampled), 960x480 like the paper's screen.
            frames = [
                cv2.resize(rng.integers(0, 255, (60, 120, 3), np.uint8), (960, 480))
                for _ in range(args.frames)
            ]
            start = time.perf_counter()
            int8 = quantize_int8(weights, Path(tmp) / "yolov8n_like_int8.onnx", frames[:8])
            print(f"int8 quantisation (8 calibration frames): {time.perf_counter() - start:.1f} s")
            for label, model in (("fp32", weights), ("int8", int8)):
                for batch in (1, 8):
                    detector = YoloDetector(model, batch=batch, conf=0.25, threads=args.threads)
                    fps, cpu_fps = time_fps(detector.detect, frames, batch)
                    print(
                        f"yolo {label} batch={batch}: {fps:6.1f} frames/s end to end (target 15, ratio "
                        f"{fps / 15:.2f}); {cpu_fps:5.1f} frames per CPU-second ({detector.settings['threads']} threads)"
                    )

    frames = pad_frames(max(args.frames, 200))
    real = real_frames()
    detectors = {"pad": PadDetector(), "pad --pad-fast": PadDetector(region_width=480)}
    with tempfile.TemporaryDirectory() as tmp:
        if args.baseline:
            detectors[f"pad@{args.baseline}"] = baseline_pad_detector(args.baseline, Path(tmp))()
        for what, scenes in (("960x480", frames), (f"960x480 real aerial frames ({len(real)})", real)):
            if not scenes:
                continue
            timed = time_pair(detectors, scenes, rounds=3 if scenes is frames else 2)
            for label, (fps, cpu_fps) in timed.items():
                print(f"{label} {what}: {fps:6.1f} frames/s (target 200, ratio {fps / 200:.2f}); {cpu_fps:5.1f} frames "
                      "per CPU-second (all threads summed)")
            if args.baseline:
                base = timed[f"pad@{args.baseline}"][1]
                for label in ("pad", "pad --pad-fast"):
                    print(f"  per CPU-second, {label} / {args.baseline}: {timed[label][1] / base:.2f}x")
    if real:
        for what, (fps, cpu_fps) in time_follow().items():
            print(f"pad, followed through a flight, {what}: {fps:6.1f} frames/s (target 200, ratio {fps / 200:.2f}); "
                  f"{cpu_fps:5.1f} frames per CPU-second")
    print(f"load average: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if real:
        fps, cpu_fps = time_track()
        print(f"track 960x480 (work width 640): {fps:6.1f} frames/s; {cpu_fps:5.1f} frames per CPU-second")


if __name__ == "__main__":
    main()
