"""YOLO ONNX decoding: real ONNX files exported from tiny torch modules with known outputs.

Each model ignores its image and returns a constant prediction tensor of one layout, so the
test knows exactly which boxes, classes and scores must survive thresholding and NMS, and where
they must land in the original frame after the inverse letterbox.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from flightrl.errors import ConfigError, SourceError
from flightrl.ingest.detect import Int8Options, make_detector
from flightrl.ingest.detect.yolo import (
    SUPPORTED_LAYOUTS,
    YoloDetector,
    from_letterbox,
    int8_cache_path,
    letterbox_geometry,
    letterbox_image,
    nms,
    to_letterbox,
)

FRAME_W, FRAME_H = 960, 480
NAMES = ["pad", "person", "car"]

# Ground truth in original-frame pixels: (x0, y0, x1, y1, class, score).
TRUTH = [
    (100.0, 100.0, 200.0, 180.0, 0, 0.90),  # kept
    (104.0, 102.0, 204.0, 182.0, 0, 0.80),  # same class, IoU ≈ 0.9 with the first: suppressed
    (100.0, 100.0, 200.0, 180.0, 1, 0.70),  # same place, other class: kept (NMS is per class)
    (600.0, 300.0, 700.0, 420.0, 2, 0.60),  # kept
    (400.0, 50.0, 450.0, 90.0, 1, 0.10),  # under the confidence threshold: dropped
]
EXPECTED = [TRUTH[0], TRUTH[2], TRUTH[3]]  # most confident first


def prediction_rows(layout: str, frame_size=(FRAME_W, FRAME_H), input_size=(640, 640)) -> np.ndarray:
    """(N, attributes) rows of the given layout, placing TRUTH in network-input pixels."""
    geometry = letterbox_geometry(frame_size, input_size)
    rows = []
    for x0, y0, x1, y1, cls, score in TRUTH:
        ix0, iy0, ix1, iy1 = to_letterbox(np.array([x0, y0, x1, y1]), geometry)
        xywh = [(ix0 + ix1) / 2, (iy0 + iy1) / 2, ix1 - ix0, iy1 - iy0]
        scores = np.full(len(NAMES), 0.01)
        if layout == "yolov5":  # objectness × class score = score
            scores[cls] = 1.0
            rows.append([*xywh, score, *scores])
        else:
            scores[cls] = score
            rows.append([*xywh, *scores])
    # Background anchors that never pass the threshold, so N is larger than the attribute count.
    width = len(rows[0])
    rows += [[320.0, 320.0, 10.0, 10.0] + [0.001] * (width - 4)] * 20
    return np.array(rows, np.float32)


class ConstantHead(torch.nn.Module):
    """Returns a fixed tensor (tiled over the batch), whatever the image."""

    def __init__(self, output: np.ndarray):
        super().__init__()
        self.register_buffer("output", torch.from_numpy(output))

    def forward(self, images):
        # Touch the input so the exporter keeps it (and its batch axis) in the graph.
        zero = images.mean() * 0
        return self.output.expand(images.shape[0], *self.output.shape[1:]) + zero


def export(path, output: np.ndarray, *, names=None, dynamic_batch=False, dynamic_size=False) -> str:
    axes = {}
    if dynamic_batch or dynamic_size:
        axes = {"images": {0: "batch"}, "output0": {0: "batch"}}
        if dynamic_size:
            axes["images"].update({2: "height", 3: "width"})
    torch.onnx.export(
        ConstantHead(output),
        (torch.zeros(1, 3, 640, 640),),
        str(path),
        input_names=["images"],
        output_names=["output0"],
        dynamic_axes=axes or None,
        opset_version=17,
        dynamo=False,
    )
    if names is not None:  # as ultralytics and yolov5 write them
        proto = onnx.load(str(path))
        entry = proto.metadata_props.add()
        entry.key, entry.value = "names", repr(dict(enumerate(names)))
        onnx.save(proto, str(path))
    return str(path)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx")
    v8 = prediction_rows("yolov8").T[None]  # [1, 4+nc, N]
    v5 = prediction_rows("yolov5")[None]  # [1, N, 5+nc]
    return {
        "yolov8": export(folder / "v8.onnx", v8, names=NAMES),
        "yolov8_unnamed": export(folder / "v8_unnamed.onnx", v8),
        "yolov5": export(folder / "v5.onnx", v5, names=NAMES),
        "yolov5_unnamed_dynamic": export(folder / "v5_dyn.onnx", v5, dynamic_batch=True),
        "flat": export(folder / "flat.onnx", np.zeros((1, 7), np.float32)),
        # Dynamic height/width: a 960x480 frame goes in as 640x320 (stride-aligned, no padding).
        "yolov8_rect": export(
            folder / "v8_rect.onnx",
            prediction_rows("yolov8", input_size=None).T[None],
            names=NAMES,
            dynamic_size=True,
        ),
    }


def frame() -> np.ndarray:
    return np.zeros((FRAME_H, FRAME_W, 3), np.uint8)


def as_rows(boxes):
    return [
        (b.cx - b.w / 2, b.cy - b.h / 2, b.cx + b.w / 2, b.cy + b.h / 2, b.class_id, b.confidence)
        for b in boxes
    ]


def assert_boxes(boxes, expected, labels):
    got = as_rows(boxes)
    assert len(got) == len(expected), got
    for (gx0, gy0, gx1, gy1, gcls, gconf), (x0, y0, x1, y1, cls, score) in zip(got, expected, strict=True):
        assert gcls == labels[cls]
        assert gconf == pytest.approx(score, abs=1e-5)
        # float32 network output: exact to a thousandth of a pixel after the inverse letterbox
        assert [gx0, gy0, gx1, gy1] == pytest.approx([x0, y0, x1, y1], abs=1e-3)


@pytest.mark.parametrize("model", ["yolov8", "yolov5"])
def test_layout_decodes_to_the_original_frame(models, model):
    detector = make_detector("yolo", weights=models[model], conf=0.25, iou=0.45)
    assert detector.settings["layout"] == model
    assert detector.settings["class_names"] == NAMES
    (boxes,) = detector.detect([frame()])
    assert_boxes(boxes, EXPECTED, NAMES)


def test_dynamic_input_size_letterboxes_to_the_stride(models):
    detector = YoloDetector(models["yolov8_rect"], imgsz=640)
    assert detector.input_size is None and detector.settings["imgsz"] == 640
    assert_boxes(detector.detect([frame()])[0], EXPECTED, NAMES)


def test_detector_names():
    assert make_detector("log") is None  # the pipeline uses the recording's own boxes
    none = make_detector("none")
    assert none.name == "none" and none.detect([frame(), frame()]) == [[], []]
    with pytest.raises(ConfigError) as info:
        make_detector("ssd")
    assert "log, pad, yolo, track, none" in info.value.fix


def test_without_names_class_ids_are_labels(models):
    detector = YoloDetector(models["yolov8_unnamed"])
    assert detector.layout == "yolov8"
    assert_boxes(detector.detect([frame()])[0], EXPECTED, ["0", "1", "2"])


def test_iou_threshold_controls_suppression(models):
    # With the IoU threshold above the overlap, the second class-0 box survives.
    detector = YoloDetector(models["yolov8"], iou=0.95)
    assert_boxes(detector.detect([frame()])[0], TRUTH[:4], NAMES)


@pytest.mark.parametrize("classes", [[2], ["car"], [0, "car"]])
def test_class_filter_by_id_or_name(models, classes):
    detector = YoloDetector(models["yolov8"], classes=classes)
    wanted = {NAMES.index(c) if isinstance(c, str) else c for c in classes}
    expected = [t for t in EXPECTED if t[4] in wanted]
    assert_boxes(detector.detect([frame()])[0], expected, NAMES)


def test_unknown_class_name_is_a_config_error(models):
    with pytest.raises(ConfigError, match="boat") as info:
        YoloDetector(models["yolov8"], classes=["boat"])
    assert "car" in info.value.fix  # lists the names the model knows
    with pytest.raises(ConfigError):
        YoloDetector(models["yolov8_unnamed"], classes=["car"])


def test_dynamic_batch_and_fixed_batch_agree(models):
    frames = [frame() for _ in range(5)]
    batched = YoloDetector(models["yolov5_unnamed_dynamic"], batch=4)
    looped = YoloDetector(models["yolov5"], batch=4)
    assert batched.batch == 4 and looped.batch == 1  # a fixed batch-1 model is run frame by frame
    a, b = batched.detect(frames), looped.detect(frames)
    assert len(a) == len(b) == 5
    for boxes_a, boxes_b in zip(a, b, strict=True):
        assert_boxes(boxes_a, EXPECTED, ["0", "1", "2"])
        assert [x[:4] for x in as_rows(boxes_a)] == [x[:4] for x in as_rows(boxes_b)]


def test_a_fixed_batch_of_three_is_filled(tmp_path):
    weights = tmp_path / "batch3.onnx"
    output = np.repeat(prediction_rows("yolov8").T[None], 3, 0)
    torch.onnx.export(ConstantHead(output), (torch.zeros(3, 3, 640, 640),), str(weights), dynamo=False)
    detector = YoloDetector(weights, batch=8)
    assert detector.batch == 3  # the model's own batch, whatever was asked
    results = detector.detect([frame() for _ in range(4)])  # one full batch, one padded
    assert len(results) == 4
    for boxes in results:
        assert_boxes(boxes, EXPECTED, ["0", "1", "2"])


def test_not_an_onnx_file_names_the_file(tmp_path):
    bad = tmp_path / "weights.onnx"
    bad.write_bytes(b"this is a PyTorch checkpoint, not ONNX")
    with pytest.raises(SourceError) as info:
        make_detector("yolo", weights=bad)
    assert info.value.where == str(bad)
    assert "export" in info.value.fix
    with pytest.raises(ConfigError):
        make_detector("yolo", weights=tmp_path / "missing.onnx")
    with pytest.raises(ConfigError, match="weights"):
        make_detector("yolo")


def test_unknown_output_layout_lists_supported_ones(models):
    with pytest.raises(SourceError) as info:
        make_detector("yolo", weights=models["flat"])
    assert info.value.where == models["flat"]
    assert "[1, 7]" in info.value.message
    for layout in SUPPORTED_LAYOUTS:
        assert layout in info.value.fix


@pytest.mark.parametrize(
    ("frame_size", "input_size"),
    [
        ((960, 480), (640, 640)),
        ((854, 480), (640, 640)),
        ((480, 960), (640, 640)),
        ((1920, 1080), None),
        ((427, 241), None),
        ((640, 640), (320, 320)),
    ],
)
def test_letterbox_round_trips(frame_size, input_size):
    geometry = letterbox_geometry(frame_size, input_size, imgsz=640, stride=32)
    in_w, in_h = geometry.input_size
    if input_size is None:  # dynamic model: only stride-aligned padding, long side = imgsz
        assert in_w % 32 == 0 and in_h % 32 == 0 and max(geometry.new_size) == 640
        assert in_w - geometry.new_size[0] < 32 and in_h - geometry.new_size[1] < 32
    rng = np.random.default_rng(1)
    w, h = frame_size
    x0 = rng.uniform(0, w - 2, 50)
    y0 = rng.uniform(0, h - 2, 50)
    boxes = np.stack([x0, y0, rng.uniform(x0 + 1, w), rng.uniform(y0 + 1, h)], 1)
    there = to_letterbox(boxes, geometry)
    assert there.min() >= 0 and there[:, [0, 2]].max() <= in_w and there[:, [1, 3]].max() <= in_h
    np.testing.assert_allclose(from_letterbox(there, geometry, frame_size), boxes, atol=1e-9)


def test_letterbox_image_puts_content_where_the_mapping_says():
    image = np.zeros((480, 960, 3), np.uint8)
    image[100:200, 300:500] = 255  # a white block
    geometry = letterbox_geometry((960, 480), (640, 640))
    boxed = letterbox_image(image, geometry)
    assert boxed.shape == (640, 640, 3)
    assert (boxed[: geometry.pad_y] == 114).all() and (
        boxed[geometry.pad_y + geometry.new_size[1] :] == 114
    ).all()
    ys, xs = np.nonzero(boxed[..., 0] > 128)
    x0, y0, x1, y1 = to_letterbox(np.array([300, 100, 500, 200]), geometry)
    assert abs(xs.min() - x0) <= 1 and abs(xs.max() + 1 - x1) <= 1
    assert abs(ys.min() - y0) <= 1 and abs(ys.max() + 1 - y1) <= 1


def test_nms_keeps_best_per_cluster_and_class():
    xyxy = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30], [0, 0, 10, 10]], float)
    conf = np.array([0.5, 0.9, 0.4, 0.3])
    cls = np.array([0, 0, 0, 1])
    assert nms(xyxy, conf, cls, 0.5).tolist() == [1, 2, 3]
    assert nms(xyxy, conf, cls, 0.7).tolist() == [1, 0, 2, 3]  # IoU(0, 1) = 81/119 ≈ 0.68


class TinyConvYolo(torch.nn.Module):
    """Real convolutions and a YOLOv8-style head: [1, 4 + nc, anchors] of pixels and scores."""

    def __init__(self, nc: int = 3):
        super().__init__()
        torch.manual_seed(0)
        self.body = torch.nn.Sequential(
            torch.nn.Conv2d(3, 16, 3, 2, 1),
            torch.nn.ReLU(),
            torch.nn.Conv2d(16, 16, 3, 2, 1),
            torch.nn.ReLU(),
        )
        self.head = torch.nn.Conv2d(16, 4 + nc, 1)

    def forward(self, images):
        out = self.head(self.body(images)).flatten(2)
        return torch.cat([out[:, :4].sigmoid() * 128, out[:, 4:].sigmoid()], 1)


def export_tiny_conv_yolo(path) -> Path:
    """``TinyConvYolo`` as a named 128×128 ONNX model (quantises in about a second)."""
    torch.onnx.export(TinyConvYolo(), (torch.zeros(1, 3, 128, 128),), str(path), input_names=["images"],
                      opset_version=17, dynamo=False)  # fmt: skip
    proto = onnx.load(str(path))
    entry = proto.metadata_props.add()
    entry.key, entry.value = "names", repr(dict(enumerate(NAMES)))
    onnx.save(proto, str(path))
    return Path(path)


@pytest.mark.slow
def test_int8_copy_keeps_layout_names_and_outputs(tmp_path):
    import onnxruntime as ort

    from flightrl.ingest.detect.yolo import quantize_int8

    weights = export_tiny_conv_yolo(tmp_path / "tiny.onnx")
    rng = np.random.default_rng(0)
    frames = [cv2_smooth_frame(rng) for _ in range(6)]
    int8 = quantize_int8(weights, tmp_path / "tiny_int8.onnx", frames[:4], imgsz=128)
    ops = {node.op_type for node in onnx.load(str(int8)).graph.node}
    assert "QuantizeLinear" in ops and "DequantizeLinear" in ops
    detector = YoloDetector(int8, imgsz=128)
    assert detector.layout == "yolov8" and detector.class_names == NAMES

    tensor = np.random.default_rng(1).random((1, 3, 128, 128), dtype=np.float32)
    fp32_out = ort.InferenceSession(str(weights), providers=["CPUExecutionProvider"]).run(
        None, {"images": tensor}
    )[0]
    int8_out = detector.session.run(None, {"images": tensor})[0]
    # The decoding tail stays float: scores keep their resolution (not 8-bit steps of 0…128).
    assert np.abs(int8_out[0, :4] - fp32_out[0, :4]).mean() < 2.0  # pixels
    assert np.abs(int8_out[0, 4:] - fp32_out[0, 4:]).mean() < 0.03
    assert len(np.unique(int8_out[0, 4:])) > 100


def test_int8_cache_key_is_the_weights_content_and_imgsz(tmp_path):
    weights = export_tiny_conv_yolo(tmp_path / "tiny.onnx")
    renamed = Path(shutil.copy(weights, tmp_path / "renamed.onnx"))
    key = int8_cache_path(weights, imgsz=128, cache_dir=tmp_path / "cache")
    assert key.parent == tmp_path / "cache" and key.suffix == ".onnx"
    assert int8_cache_path(renamed, imgsz=128, cache_dir=tmp_path / "cache") == key  # same model, other name
    assert int8_cache_path(weights, imgsz=640, cache_dir=tmp_path / "cache") != key
    renamed.write_bytes(renamed.read_bytes() + b"\0")  # a retrained model: other bytes
    assert int8_cache_path(renamed, imgsz=128, cache_dir=tmp_path / "cache") != key
    with pytest.raises(ConfigError) as info:
        int8_cache_path(tmp_path / "missing.onnx")
    assert info.value.where == str(tmp_path / "missing.onnx")


@pytest.mark.slow
def test_int8_detector_quantises_once_then_reuses_the_cache(tmp_path):
    weights = export_tiny_conv_yolo(tmp_path / "tiny.onnx")
    calls, lines = [], []

    def frames():
        calls.append(1)
        rng = np.random.default_rng(len(calls))
        return [cv2_smooth_frame(rng) for _ in range(4)]

    options = Int8Options(calibration_frames=frames, cache_dir=tmp_path / "cache", progress=False,
                          log=lines.append)
    first = make_detector("yolo", weights=weights, imgsz=128, int8=options)
    cached = int8_cache_path(weights, imgsz=128, cache_dir=tmp_path / "cache")
    assert first.weights == cached and cached.is_file()
    assert first.settings["precision"] == "int8" and first.settings["int8_cache"] == "created"
    assert first.settings["weights"] == "tiny.onnx"  # the model the user named, not the hash
    assert sorted(p.name for p in cached.parent.iterdir()) == [cached.name]  # no partial file left
    assert calls == [1] and "calibrating" in lines[0] and "4 frames" in lines[0]
    stamp = cached.stat().st_mtime_ns, cached.stat().st_ino

    second = make_detector("yolo", weights=weights, imgsz=128, int8=options)
    assert calls == [1]  # no frames decoded for a model already cached
    assert second.settings["int8_cache"] == "reused" and "reusing" in lines[-1]
    assert (cached.stat().st_mtime_ns, cached.stat().st_ino) == stamp
    assert as_rows(second.detect([cv2_smooth_frame(np.random.default_rng(9))])[0]) == as_rows(
        first.detect([cv2_smooth_frame(np.random.default_rng(9))])[0])


def test_int8_with_another_detector_is_a_config_error(tmp_path):
    options = Int8Options(calibration_frames=lambda: [], cache_dir=tmp_path)
    for name in ("pad", "none", "log"):
        with pytest.raises(ConfigError) as info:
            make_detector(name, int8=options)
        assert info.value.where == "--int8" and "--detector yolo" in info.value.fix
    assert list(tmp_path.iterdir()) == []


def cv2_smooth_frame(rng) -> np.ndarray:
    import cv2

    return cv2.resize(rng.integers(0, 255, (12, 24, 3), np.uint8), (240, 120))


def test_a_model_that_takes_no_images_is_refused(tmp_path):
    weights = tmp_path / "mlp.onnx"
    torch.onnx.export(torch.nn.Linear(10, 84), (torch.zeros(1, 10),), str(weights), dynamo=False)
    with pytest.raises(SourceError, match="image batch") as info:
        YoloDetector(weights)
    assert info.value.where == str(weights)
