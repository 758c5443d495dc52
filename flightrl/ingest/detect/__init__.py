"""Target detection at ingest: boxes per camera frame, one tracked target per episode.

Detectors (``--detector``):

* ``log``: the recording's own ``vision_msgs/Detection2DArray`` boxes. The pipeline already
  has them from the source, so ``make_detector("log")`` returns ``None``: "no detector to run,
  use the logged boxes".
* ``pad``: landing pads of the common styles (an H of either polarity on a disc or square, a
  painted helipad circle, ArUco / AprilTag marked pads, plain platforms with a centre mark),
  OpenCV only, no weights (``pad.py``). Through a flight, a pad once found is followed in a
  window around it and the whole frame is searched on a cadence (``pad_follow.py``);
  ``pad_every_frame=True`` (``--pad-every-frame``) searches every frame whole.
* ``yolo``: any YOLOv5/YOLOv8/YOLO11 model exported to ONNX, run with onnxruntime on the CPU
  (``yolo.py``; ``--weights FILE.onnx``). With ``int8=Int8Options(...)`` (``--int8``) it runs a
  static INT8 copy of the model, calibrated on frames of the flight once and cached.
* ``track``: any target, no weights: the user's one box (``init_box`` at ``init_time``)
  followed forward and backward through the flight by optical flow, scored and re-found by
  template matching (``track.py``; ``--init-box X Y W H --init-time S``).
* ``none``: no boxes at all; every frame has the target invisible.

Whatever the source of boxes, ``TargetTracker`` turns them into one target per episode, and
``detection_stats`` summarises the result for the replay environment's detector model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from flightrl.errors import ConfigError, SourceError, choice_error
from flightrl.ingest.detect.stats import detection_stats
from flightrl.ingest.detect.tracker import TargetTracker
from flightrl.ingest.records import Box

DETECTORS = ("log", "pad", "yolo", "track", "none")
CALIBRATION_FRAMES = 16
"""``--int8`` calibrates on this many frames spread over the flight: enough for stable activation
ranges, few enough to take tens of seconds."""

__all__ = ["CALIBRATION_FRAMES", "DETECTORS", "Detector", "Int8Options", "NoDetector", "TargetTracker", "detection_stats",
           "check_int8", "make_detector"]


class Detector(Protocol):
    name: str
    settings: dict
    """Recorded in the flight metadata (DetectorInfo.settings)."""

    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        """RGB uint8 H×W×3 frames → pixel boxes (top-left origin) per frame.

        Ingest hands over a flight's frames in order, ``batch_frames`` at a time when the detector
        has that attribute, and calls its ``reset()`` (when it has one) at each new episode."""
        ...


class NoDetector:
    """``--detector none``: a recording without a target; every frame has no box."""

    name = "none"
    settings: dict = {}

    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        return [[] for _ in images]


@dataclass
class Int8Options:
    """``--int8``: run YOLO as a static INT8 copy of its weights (``yolo.cached_int8``)."""

    calibration_frames: Callable[[], Sequence[np.ndarray]]
    """RGB frames of the flight to calibrate on; called only when the cache lacks the model."""
    cache_dir: str | Path | None = None
    """Default ``~/.cache/flightrl/int8``."""
    progress: bool = True
    """A bar over the calibration frames on stderr."""
    log: Callable[[str], None] | None = None
    """Says whether the copy was reused or made (default: a line on stderr)."""


def check_int8(name: str | None) -> None:
    """``--int8`` quantises a YOLO model; with any other detector it is a mistake worth saying."""
    if name != "yolo":
        given = f"--detector {name}" if name else "no --detector"
        raise ConfigError(f"--int8 quantises the YOLO model, but {given} was given", where="--int8",
                          fix="add --detector yolo --weights FILE.onnx, or leave out --int8")


def make_detector(
    name: str,
    *,
    weights: str | Path | None = None,
    classes: list[int | str] | None = None,
    conf: float | None = None,
    iou: float = 0.45,
    imgsz: int = 640,
    batch: int = 8,
    int8: Int8Options | None = None,
    init_box: Sequence[float] | None = None,
    init_time: float = 0.0,
    pad_fast: bool = False,
    pad_every_frame: bool = False,
) -> Detector | None:
    """The detector named by ``--detector``; ``None`` for ``log`` (use the recording's boxes).

    ``conf``: the detector's own default when None (YOLO 0.25). ``init_box`` (x, y, w, h pixels)
    and ``init_time`` (seconds from the first frame): the target for ``track``. ``pad_fast``: the pad
    detector's stable regions searched at 480 pixels wide, not 960; ``pad_every_frame``: its whole-frame search
    on every frame, no pad followed from one frame to the next (frames that are not one flight's, in order)."""
    if name not in DETECTORS:
        raise choice_error("detector", name, DETECTORS)
    if int8 is not None:
        check_int8(name)
    if name == "log":
        return None
    if name == "none":
        return NoDetector()
    if name == "pad":
        from flightrl.ingest.detect.pad import PadDetector
        from flightrl.ingest.detect.pad_follow import PadFollower

        options = {"region_width": 480} if pad_fast else {}
        pads = PadDetector(**options) if conf is None else PadDetector(conf=conf, **options)
        return pads if pad_every_frame else PadFollower(pads)
    if name == "track":
        from flightrl.ingest.detect.track import BoxTracker

        return BoxTracker(init_box, init_time)
    conf = 0.25 if conf is None else conf
    if weights is None:
        raise ConfigError(
            "the yolo detector needs a model",
            where="--weights",
            fix="pass --weights FILE.onnx (export one with `yolo export model=yolov8n.pt format=onnx`)",
        )
    from flightrl.ingest.detect.yolo import YoloDetector

    if int8 is None:
        return YoloDetector(weights, classes=classes, conf=conf, iou=iou, imgsz=imgsz, batch=batch)
    return _int8_yolo(weights, int8, classes=classes, conf=conf, iou=iou, imgsz=imgsz, batch=batch)


def _int8_yolo(weights: str | Path, int8: Int8Options, *, imgsz: int, **options) -> Detector:
    """``--int8``: the cached INT8 copy of ``weights`` (made first if absent) as a YoloDetector."""
    from flightrl.ingest.detect.yolo import YoloDetector, cached_int8

    model, reused = cached_int8(weights, int8.calibration_frames, imgsz=imgsz, cache_dir=int8.cache_dir,
                                progress=int8.progress, log=int8.log)
    try:
        detector = YoloDetector(model, imgsz=imgsz, **options)
    except SourceError as err:
        if not reused:
            raise
        raise SourceError(f"the cached INT8 model cannot be loaded ({err.message})", where=model,
                          fix="delete it; the next --int8 ingest quantises the weights again") from None
    # The metadata names the model the user gave, and says that its INT8 copy ran.
    detector.settings.update(weights=Path(weights).name, precision="int8", int8_model=str(model),
                             int8_cache="reused" if reused else "created")
    return detector
