"""YOLO object detection from an ONNX file, on the CPU with onnxruntime.

No ultralytics or yolov5 code is needed at ingest: export the model once, then pass the file
with ``--weights``::

    yolo export model=yolov8n.pt format=onnx            # ultralytics (YOLOv8 / YOLO11)
    python export.py --weights yolov5n.pt --include onnx # yolov5 repository

Both exporters write the class names into the ONNX metadata (``names``), which lets
``--classes`` take names as well as ids.

The pipeline per batch of frames is: letterbox (keep the aspect ratio, pad with grey 114 up to
the model's input size, or to the next multiple of the stride for models with dynamic height
and width) → RGB float32 NCHW in [0, 1] → inference → decode → confidence threshold → class
filter → non-maximum suppression per class → boxes mapped back to the original frame by
inverting the letterbox.

Output layouts understood, recognised from the output tensor's shape (B = batch, N = anchors,
nc = number of classes):

* ``yolov8``: ``[B, 4 + nc, N]``: rows cx, cy, w, h (input pixels), then one score per class
  (already sigmoid). Confidence = the best class score. YOLOv8, YOLO11 and later.
* ``yolov5``: ``[B, N, 5 + nc]``: columns cx, cy, w, h, objectness, then class scores.
  Confidence = objectness × best class score. YOLOv5, YOLOv7.

The attribute axis is the shorter of the last two. When the model names its classes, a
``[B, N, 4 + nc]`` output (a transposed YOLOv8 export) is recognised too; without names an
attribute-last output is read as YOLOv5. Exports with NMS built in (``nms=True``, end-to-end
heads such as YOLOv10 ``[B, 300, 6]``) are not supported: export without NMS.

Speed: a yolov8n-sized model (8.7 GFLOPs) runs at roughly 10–20 frames/s on 2 CPU cores in
float32. ``quantize_int8`` writes a static INT8 copy of a model, calibrated on frames of the
flight itself, which runs about 1.5–2× faster; ``YoloDetector`` loads it like any other.
``cached_int8`` (behind ``flightrl ingest --int8``) quantises a model once and keeps the copy in
``~/.cache/flightrl/int8/``, keyed by the weights' content and ``imgsz``, so later ingests with the
same weights load it straight away.
"""

from __future__ import annotations

import ast
import hashlib
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from flightrl.errors import ConfigError, SourceError
from flightrl.ingest.records import Box

SUPPORTED_LAYOUTS = (
    "yolov8 [batch, 4+classes, anchors] (YOLOv8/YOLO11: xywh + class scores)",
    "yolov5 [batch, anchors, 5+classes] (YOLOv5/YOLOv7: xywh + objectness + class scores)",
)
PAD_VALUE = 114  # the grey both ultralytics and yolov5 letterbox with
MAX_DETECTIONS = 300  # per frame, after NMS
MAX_CANDIDATES = 30000  # per frame, before NMS (highest confidence first)


# --- letterbox: pure functions, so the inverse can be tested to round-trip ---------------------


@dataclass(frozen=True)
class Letterbox:
    """How a frame was placed in the network input: scaled by ``scale``, shifted by the pads."""

    scale: float
    pad_x: int
    pad_y: int
    new_size: tuple[int, int]
    """(width, height) of the scaled frame inside the input."""
    input_size: tuple[int, int]
    """(width, height) of the network input."""


def letterbox_geometry(
    image_size: tuple[int, int], input_size: tuple[int, int] | None, *, imgsz: int = 640, stride: int = 32
) -> Letterbox:
    """Where a (width, height) frame goes in the network input.

    ``input_size`` is the model's fixed (width, height); ``None`` for dynamic spatial axes, in
    which case the frame is scaled to fit ``imgsz`` and padded only to the next stride multiple.
    """
    width, height = image_size
    box_w, box_h = input_size if input_size is not None else (imgsz, imgsz)
    scale = min(box_w / width, box_h / height)
    new_w, new_h = round(width * scale), round(height * scale)
    if input_size is None:  # minimal padding, stride-aligned (ultralytics' auto=True)
        box_w = int(np.ceil(new_w / stride) * stride)
        box_h = int(np.ceil(new_h / stride) * stride)
    # Split the padding evenly, the odd pixel going right/bottom (as ultralytics does).
    pad_x = (box_w - new_w) // 2
    pad_y = (box_h - new_h) // 2
    return Letterbox(scale, pad_x, pad_y, (new_w, new_h), (box_w, box_h))


def letterbox_image(image: np.ndarray, geometry: Letterbox) -> np.ndarray:
    """The frame resized and padded into the network input (H × W × 3 uint8)."""
    new_w, new_h = geometry.new_size
    in_w, in_h = geometry.input_size
    if (image.shape[1], image.shape[0]) != (new_w, new_h):
        image = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    canvas = np.full((in_h, in_w, 3), PAD_VALUE, np.uint8)
    canvas[geometry.pad_y : geometry.pad_y + new_h, geometry.pad_x : geometry.pad_x + new_w] = image
    return canvas


def to_letterbox(xyxy: np.ndarray, geometry: Letterbox) -> np.ndarray:
    """Original-frame pixel corners (…, 4) → network-input pixel corners."""
    offset = np.array([geometry.pad_x, geometry.pad_y, geometry.pad_x, geometry.pad_y], np.float64)
    return np.asarray(xyxy, np.float64) * geometry.scale + offset


def from_letterbox(xyxy: np.ndarray, geometry: Letterbox, image_size: tuple[int, int]) -> np.ndarray:
    """Network-input pixel corners (…, 4) → original-frame pixel corners, clipped to the frame."""
    offset = np.array([geometry.pad_x, geometry.pad_y, geometry.pad_x, geometry.pad_y], np.float64)
    out = (np.asarray(xyxy, np.float64) - offset) / geometry.scale
    width, height = image_size
    return np.clip(out, 0.0, [width, height, width, height])


# --- decoding and NMS: pure numpy ----------------------------------------------------------------


def detect_layout(shape: tuple[int, ...], num_names: int | None = None) -> str:
    """'yolov8', 'yolov8t' (transposed, attribute-last) or 'yolov5' for a raw output shape.

    Raises ValueError when the shape is neither; the caller turns it into a user error.
    """
    if len(shape) != 3 or min(shape[1:]) < 5:
        raise ValueError(f"output shape {list(shape)}")
    attrs_first = shape[1] < shape[2]
    attrs = shape[1] if attrs_first else shape[2]
    if attrs_first:
        if num_names is not None and attrs != 4 + num_names:
            raise ValueError(f"output shape {list(shape)} does not match the model's {num_names} class names")
        return "yolov8"
    if num_names is not None and attrs == 4 + num_names:
        return "yolov8t"
    if attrs < 6 or (num_names is not None and attrs != 5 + num_names):
        raise ValueError(f"output shape {list(shape)}")
    return "yolov5"


def decode(raw: np.ndarray, layout: str, conf: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One frame's raw output → (xyxy (K, 4), confidence (K,), class id (K,)) in input pixels,
    for the K anchors whose best class scores at least ``conf``."""
    attrs = raw if layout == "yolov8" else raw.T  # → (attributes, N): each attribute one row
    scores = attrs[5:] * attrs[4:5] if layout == "yolov5" else attrs[4:]  # yolov5: × objectness
    class_id = scores.argmax(0)
    confidence = np.take_along_axis(scores, class_id[None], 0)[0]
    keep = np.flatnonzero(confidence >= conf)  # threshold first: the rest touches few anchors
    cx, cy, w, h = attrs[:4, keep].astype(np.float64)
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
    return xyxy, confidence[keep].astype(np.float64), class_id[keep]


def iou_one_to_many(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one xyxy box with each of (M, 4) boxes."""
    ix0 = np.maximum(box[0], boxes[:, 0])
    iy0 = np.maximum(box[1], boxes[:, 1])
    ix1 = np.minimum(box[2], boxes[:, 2])
    iy1 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(ix1 - ix0, 0, None) * np.clip(iy1 - iy0, 0, None)
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(area + areas - inter, 1e-12)


def nms(xyxy: np.ndarray, confidence: np.ndarray, class_id: np.ndarray, iou: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression, per class, most confident first.

    Boxes of different classes never suppress each other: each class is shifted to its own
    region of the plane (the usual offset trick), so one pass does every class.
    """
    if len(xyxy) == 0:
        return np.zeros(0, np.int64)
    span = float(np.abs(xyxy).max()) * 2 + 1
    shifted = xyxy + (class_id.astype(np.float64) * span)[:, None]
    order = np.argsort(-confidence, kind="stable")
    keep = []
    while order.size and len(keep) < MAX_DETECTIONS:
        best, order = order[0], order[1:]
        keep.append(best)
        order = order[iou_one_to_many(shifted[best], shifted[order]) <= iou]
    return np.array(keep, np.int64)


# --- the detector ---------------------------------------------------------------------------------


def cpu_threads() -> int:
    """Cores this process may use (the affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _class_names(metadata: dict[str, str]) -> list[str] | None:
    """The class names both exporters store as a dict literal ``{0: 'person', ...}``."""
    text = metadata.get("names")
    if not text:
        return None
    try:
        names = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return None
    if isinstance(names, dict):
        return [str(names[k]) for k in sorted(names)]
    if isinstance(names, list | tuple):
        return [str(n) for n in names]
    return None


class YoloDetector:
    """A YOLO ONNX model as a flightrl detector: ``detect(frames) -> boxes per frame``."""

    name = "yolo"

    def __init__(
        self,
        weights: str | Path,
        *,
        classes: list[int | str] | None = None,
        conf: float = 0.25,
        iou: float = 0.45,
        imgsz: int = 640,
        batch: int = 8,
        threads: int | None = None,
    ):
        import onnxruntime as ort

        self.weights = Path(weights)
        if not self.weights.is_file():
            raise ConfigError("weights file not found", where=self.weights, fix="pass --weights FILE.onnx")
        options = ort.SessionOptions()
        # One inference at a time, its convolutions spread over every core we are allowed.
        options.intra_op_num_threads = threads or cpu_threads()
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        # Idle worker threads sleep instead of spinning: ingest decodes video beside inference,
        # and on a busy 2-core machine spinning threads steal the cores the decoder needs.
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(
                str(self.weights), options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
            raise SourceError(
                f"not a loadable ONNX model ({type(exc).__name__})",
                where=self.weights,
                fix="export the model to ONNX: `yolo export model=yolov8n.pt format=onnx` or yolov5 "
                "`python export.py --include onnx`",
            ) from None

        model_input = self.session.get_inputs()[0]
        self.input_name = model_input.name
        self.input_dtype = np.float16 if "float16" in model_input.type else np.float32
        if len(model_input.shape) != 4:
            raise SourceError(
                f"the model's input is {model_input.shape}, not an image batch [batch, 3, height, width]",
                where=self.weights,
                fix="export a YOLO detection model: `yolo export model=yolov8n.pt format=onnx`",
            )
        _, _, in_h, in_w = model_input.shape
        self.input_size = (in_w, in_h) if isinstance(in_w, int) and isinstance(in_h, int) else None
        self.fixed_batch = model_input.shape[0] if isinstance(model_input.shape[0], int) else None

        meta = self.session.get_modelmeta().custom_metadata_map
        self.class_names = _class_names(meta)
        self.stride = int(meta.get("stride", 32)) if str(meta.get("stride", "32")).isdigit() else 32

        self.class_filter = self._class_filter(classes)
        self.conf, self.iou, self.imgsz = float(conf), float(iou), int(imgsz)
        output_shape = tuple(self.session.get_outputs()[0].shape)
        if not all(isinstance(d, int) for d in output_shape):
            # Symbolic axes: run once on a blank frame, so a bad model fails now, not mid-ingest.
            in_w, in_h = self.input_size or (self.imgsz, self.imgsz)
            blank = np.full((self.fixed_batch or 1, 3, in_h, in_w), PAD_VALUE / 255, self.input_dtype)
            output_shape = self.session.run(None, {self.input_name: blank})[0].shape
        self.layout = self._layout(output_shape)
        self.batch = max(1, int(batch)) if self.fixed_batch is None else self.fixed_batch
        self.settings = {
            "weights": self.weights.name,
            "layout": self.layout,
            "classes": list(classes) if classes else None,
            "conf": self.conf,
            "iou": self.iou,
            "imgsz": list(self.input_size) if self.input_size else self.imgsz,
            "batch": self.batch,
            "threads": options.intra_op_num_threads,
            "class_names": self.class_names,
        }

    def _layout(self, shape: tuple[int, ...]) -> str:
        try:
            return detect_layout(shape, len(self.class_names) if self.class_names else None)
        except ValueError as exc:
            raise SourceError(
                f"unsupported YOLO output layout: {exc}",
                where=self.weights,
                fix="supported layouts: " + "; ".join(SUPPORTED_LAYOUTS) + ". Export without NMS",
            ) from None

    def _class_filter(self, classes: list[int | str] | None) -> np.ndarray | None:
        """Class ids to keep, from ids or names; None keeps every class."""
        if not classes:
            return None
        ids = []
        for c in classes:
            if isinstance(c, int | np.integer) or str(c).isdigit():
                ids.append(int(c))
            elif self.class_names and c in self.class_names:
                ids.append(self.class_names.index(c))
            else:
                known = ", ".join(self.class_names) if self.class_names else "none (the model has no names)"
                raise ConfigError(
                    f"unknown class {c!r}",
                    where="--classes",
                    fix=f"give class ids or one of the names: {known}",
                )
        return np.array(sorted(set(ids)), np.int64)

    def class_label(self, class_id: int) -> str:
        if self.class_names and 0 <= class_id < len(self.class_names):
            return self.class_names[class_id]
        return str(class_id)

    # The pipeline's entry point.
    def detect(self, images: list[np.ndarray]) -> list[list[Box]]:
        results: list[list[Box]] = []
        for start in range(0, len(images), self.batch):
            chunk = images[start : start + self.batch]
            geometries = [
                letterbox_geometry(
                    (im.shape[1], im.shape[0]), self.input_size, imgsz=self.imgsz, stride=self.stride
                )
                for im in chunk
            ]
            # A batch shares one input size; with dynamic axes, frames of another size run alone.
            groups: dict[tuple[int, int], list[int]] = {}
            for i, g in enumerate(geometries):
                groups.setdefault(g.input_size, []).append(i)
            chunk_results: list[list[Box]] = [[] for _ in chunk]
            for members in groups.values():
                batch = np.stack([letterbox_image(chunk[i], geometries[i]) for i in members])
                if self.fixed_batch is not None and len(members) < self.fixed_batch:  # pad a fixed batch
                    filler = np.full((self.fixed_batch - len(members), *batch.shape[1:]), PAD_VALUE, np.uint8)
                    batch = np.concatenate([batch, filler])
                raw = self._infer(batch)
                for row, i in enumerate(members):
                    size = (chunk[i].shape[1], chunk[i].shape[0])
                    chunk_results[i] = self._boxes(raw[row], geometries[i], size)
            results.extend(chunk_results)
        return results

    def _infer(self, batch_hwc: np.ndarray) -> np.ndarray:
        tensor = np.ascontiguousarray(batch_hwc.transpose(0, 3, 1, 2), dtype=self.input_dtype)
        tensor /= self.input_dtype(255.0)
        raw = self.session.run(None, {self.input_name: tensor})[0]
        return raw.astype(np.float32, copy=False)

    def _boxes(self, raw: np.ndarray, geometry: Letterbox, image_size: tuple[int, int]) -> list[Box]:
        xyxy, confidence, class_id = decode(raw, self.layout, self.conf)
        if self.class_filter is not None:  # after picking each anchor's best class, as ultralytics
            keep = np.isin(class_id, self.class_filter)
            xyxy, confidence, class_id = xyxy[keep], confidence[keep], class_id[keep]
        if len(confidence) > MAX_CANDIDATES:
            top = np.argsort(-confidence)[:MAX_CANDIDATES]
            xyxy, confidence, class_id = xyxy[top], confidence[top], class_id[top]
        kept = nms(xyxy, confidence, class_id, self.iou)
        corners = from_letterbox(xyxy[kept], geometry, image_size)
        return [
            Box(
                cx=float((x0 + x1) / 2),
                cy=float((y0 + y1) / 2),
                w=float(x1 - x0),
                h=float(y1 - y0),
                confidence=float(c),
                class_id=self.class_label(int(k)),
            )
            for (x0, y0, x1, y1), c, k in zip(corners, confidence[kept], class_id[kept], strict=True)
        ]


# --- optional INT8 quantisation ---------------------------------------------------------------------


def _decoding_tail(model) -> list[str]:
    """Nodes after the last convolution (box decoding, score sigmoid, concat): kept in float.

    The output concatenates box pixels (0…640) with scores (0…1); one 8-bit scale for both
    would flatten every score to zero.
    """
    nodes = list(model.graph.node)
    consumers: dict[str, list[int]] = {}
    for i, node in enumerate(nodes):
        for name in node.input:
            consumers.setdefault(name, []).append(i)
    # ONNX stores nodes in topological order, so walking it backwards sees consumers first.
    reaches_conv = [False] * len(nodes)
    for i in reversed(range(len(nodes))):
        reaches_conv[i] = any(
            nodes[j].op_type == "Conv" or reaches_conv[j]
            for out in nodes[i].output
            for j in consumers.get(out, [])
        )
    return [
        n.name for n, reaches in zip(nodes, reaches_conv, strict=True) if n.op_type != "Conv" and not reaches
    ]


def quantize_int8(
    weights: str | Path, out: str | Path, frames: list[np.ndarray], *, imgsz: int = 640, progress: bool = False
) -> Path:
    """A static INT8 (QDQ, per-channel) copy of a YOLO ONNX model at ``out``, calibrated on
    ``frames`` (a few RGB frames of the flight: 8–16 are enough). Takes tens of seconds;
    ``progress`` shows a bar over the calibration frames on stderr."""
    import tempfile

    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process
    from tqdm import tqdm

    detector = YoloDetector(weights, imgsz=imgsz, batch=1)
    bar = tqdm(total=len(frames), unit="frame", desc="int8 calibration", disable=not progress, file=sys.stderr,
               dynamic_ncols=True, leave=False)

    class Frames(CalibrationDataReader):
        def __init__(self):
            self._frames = iter(frames)

        def get_next(self):
            frame = next(self._frames, None)
            if frame is None:
                return None
            bar.update(1)
            size = (frame.shape[1], frame.shape[0])
            geometry = letterbox_geometry(size, detector.input_size, imgsz=imgsz, stride=detector.stride)
            tensor = letterbox_image(frame, geometry)[None].transpose(0, 3, 1, 2).astype(np.float32) / 255
            if detector.fixed_batch:  # a model exported for a fixed batch sees the frame that many times
                tensor = np.repeat(tensor, detector.fixed_batch, 0)
            return {detector.input_name: tensor}

    out = Path(out)
    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        quant_pre_process(str(weights), str(prepared), skip_symbolic_shape=True)
        quantize_static(
            str(prepared),
            str(out),
            Frames(),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=_decoding_tail(onnx.load(str(prepared))),
        )
        bar.close()
    # Keep the class names and stride the exporter wrote.
    model = onnx.load(str(out))
    original = {p.key: p.value for p in onnx.load(str(weights), load_external_data=False).metadata_props}
    present = {p.key for p in model.metadata_props}
    for key, value in original.items():
        if key not in present:
            entry = model.metadata_props.add()
            entry.key, entry.value = key, value
    onnx.save(model, str(out))
    return out


# --- the INT8 cache behind `flightrl ingest --int8` ---------------------------------------------------

INT8_RECIPE = "qdq-per-channel-u8s8-float-tail-v1"
"""Part of the cache key: change it with ``quantize_int8``'s recipe, so older copies are not reused."""


def default_int8_cache_dir() -> Path:
    """``~/.cache/flightrl/int8`` (``$XDG_CACHE_HOME`` respected, as for the sample flight)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "flightrl" / "int8"


def int8_cache_path(weights: str | Path, *, imgsz: int = 640, cache_dir: str | Path | None = None) -> Path:
    """Where the INT8 copy of ``weights`` lives: named by the sha256 of the model's bytes, ``imgsz``
    and the recipe, so a renamed copy of the same model shares it and a retrained one does not."""
    weights = Path(weights)
    if not weights.is_file():
        raise ConfigError("weights file not found", where=weights, fix="pass --weights FILE.onnx")
    digest = hashlib.sha256(f"{INT8_RECIPE}\0imgsz={int(imgsz)}\0".encode())
    with weights.open("rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
    folder = Path(cache_dir) if cache_dir is not None else default_int8_cache_dir()
    return folder / f"{digest.hexdigest()}.onnx"


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def cached_int8(
    weights: str | Path,
    calibration_frames: Callable[[], Sequence[np.ndarray]],
    *,
    imgsz: int = 640,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> tuple[Path, bool]:
    """(path of the INT8 copy of ``weights``, whether it was reused from the cache).

    On a miss, ``calibration_frames()`` is called (only then: decoding frames costs time) and the
    model is quantised into a temporary file beside the cache entry, then renamed into place, so
    a crash or a second ingest running at the same time never sees half a model. ``log`` says
    which of the two happened (default: a line on stderr).
    """
    log = log or _stderr
    cached = int8_cache_path(weights, imgsz=imgsz, cache_dir=cache_dir)
    if cached.is_file():
        log(f"int8: reusing the cached INT8 copy of {Path(weights).name}: {cached}")
        return cached, True
    frames = list(calibration_frames())
    if not frames:
        raise SourceError("no camera frames to calibrate the INT8 model on", where=weights,
                          fix="run without --int8")
    log(f"int8: calibrating an INT8 copy of {Path(weights).name} on {len(frames)} frames of this flight "
        f"(tens of seconds, once per model); caching it at {cached}")
    try:
        cached.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the INT8 cache folder ({exc.strerror})", where=cached.parent,
                          fix="pass --int8-cache DIR, a folder you can write to") from None
    partial = cached.with_name(f".{cached.stem}.{os.getpid()}.partial.onnx")
    started = time.perf_counter()
    try:
        quantize_int8(weights, partial, frames, imgsz=imgsz, progress=progress)
        partial.replace(cached)
    except (ConfigError, SourceError):
        raise
    except Exception as exc:  # onnxruntime's quantiser raises plain exceptions for graphs it cannot handle
        reason = (str(exc).strip().splitlines() or [""])[0][:200]  # the CLI prints one line
        raise SourceError(f"INT8 quantisation failed ({type(exc).__name__}: {reason})", where=weights,
                          fix="run without --int8 (the float model works as it is)") from exc
    finally:
        partial.unlink(missing_ok=True)
    log(f"int8: quantised in {time.perf_counter() - started:.1f} s, cached at {cached}")
    return cached, False
