"""Target detection at ingest: boxes per camera frame, one tracked target per episode.

Detectors (``--detector``):

* ``log``: the recording's own ``vision_msgs/Detection2DArray`` boxes. The pipeline already
  has them from the source, so ``make_detector("log")`` returns ``None``: "no detector to run,
  use the logged boxes".
* ``pad``: landing pads (an H on a disc or square), OpenCV only, no weights (``pad.py``).
* ``yolo``: any YOLOv5/YOLOv8/YOLO11 model exported to ONNX, run with onnxruntime on the CPU
  (``yolo.py``; ``--weights FILE.onnx``).
* ``none``: no boxes at all; every frame has the target invisible.

Whatever the source of boxes, ``TargetTracker`` turns them into one target per episode, and
``detection_stats`` summarises the result for the replay environment's detector model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from flightrl.errors import ConfigError, choice_error
from flightrl.ingest.detect.stats import detection_stats
from flightrl.ingest.detect.tracker import TargetTracker
from flightrl.ingest.records import Box

DETECTORS = ("log", "pad", "yolo", "none")

__all__ = ["DETECTORS", "Detector", "NoDetector", "TargetTracker", "detection_stats", "make_detector"]


class Detector(Protocol):
    name: str
    settings: dict
    """Recorded in the flight metadata (DetectorInfo.settings)."""

    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        """RGB uint8 H×W×3 frames → pixel boxes (top-left origin) per frame."""
        ...


class NoDetector:
    """``--detector none``: a recording without a target; every frame has no box."""

    name = "none"
    settings: dict = {}

    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        return [[] for _ in images]


def make_detector(
    name: str,
    *,
    weights: str | Path | None = None,
    classes: list[int | str] | None = None,
    conf: float = 0.25,
    iou: float = 0.45,
    imgsz: int = 640,
    batch: int = 8,
) -> Detector | None:
    """The detector named by ``--detector``; ``None`` for ``log`` (use the recording's boxes)."""
    if name not in DETECTORS:
        raise choice_error("detector", name, DETECTORS)
    if name == "log":
        return None
    if name == "none":
        return NoDetector()
    if name == "pad":
        from flightrl.ingest.detect.pad import PadDetector

        return PadDetector(conf=conf)
    if weights is None:
        raise ConfigError(
            "the yolo detector needs a model",
            where="--weights",
            fix="pass --weights FILE.onnx (export one with `yolo export model=yolov8n.pt format=onnx`)",
        )
    from flightrl.ingest.detect.yolo import YoloDetector

    return YoloDetector(weights, classes=classes, conf=conf, iou=iou, imgsz=imgsz, batch=batch)
