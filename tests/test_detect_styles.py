"""The pad detector on pads of every common style, rendered onto real aerial frames with exact
boxes (``flightrl.ingest.detect.pad_styles``; the full labelled set is ``tools/pad_testset.py``),
and on pad-free real frames (false detections counted)."""

from __future__ import annotations

import functools
import importlib.util
import sys

import numpy as np
import pytest

from flightrl.ingest.detect import make_detector
from flightrl.ingest.detect.pad_styles import (
    PAD_STYLES,
    SceneParams,
    pad_homography,
    pad_texture,
    place_pad,
    render_scene,
)
from tests.conftest import REPO, SHARED_DATA, shared_file


@functools.cache
def load_testset_tool():
    spec = importlib.util.spec_from_file_location("pad_testset", REPO / "tools" / "pad_testset.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["pad_testset"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("style", PAD_STYLES)
def test_a_placed_pad_covers_exactly_its_box(style):
    rng = np.random.default_rng(1)
    pad = pad_texture(style, rng)
    pad.rgba[..., :3] = 255
    if style in ("h_dark_square", "h_light_square", "fiducial", "platform_square"):
        pad.rgba[..., 3] = 255  # square pads: the whole texture is the pad
    else:  # round pads: the disc (a plain round platform's alpha)
        pad.rgba[..., 3] = pad_texture("platform_disc", np.random.default_rng(1)).rgba[..., 3]
    for yaw, tilt in ((0, 0), (30, 25), (75, 50)):
        frame = np.zeros((300, 400, 3), np.uint8)
        box = place_pad(frame, pad, pad_homography(256, 90, yaw, tilt, (200.3, 150.6)))
        ys, xs = np.nonzero(frame[..., 0] > 127)
        painted = [(xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2, np.ptp(xs) + 1, np.ptp(ys) + 1]
        np.testing.assert_allclose(box, painted, atol=1.5)


def test_scenes_are_jpeg_frames_of_the_asked_size():
    params = SceneParams("fiducial", 80.0, 10.0, 20.0, 8.0, (300.0, 200.0), 1.0, 1.0, 0.6, 0.8, 4.0, 30.0, 2.0, 70)
    frame, box = render_scene(np.full((480, 960, 3), 120, np.uint8), params, np.random.default_rng(0))
    assert frame.shape == (480, 960, 3) and frame.dtype == np.uint8
    assert 70 <= max(box[2], box[3]) <= 81 and abs(box[0] - 300) < 5 and abs(box[1] - 200) < 5


@pytest.mark.shared_data
@pytest.mark.slow
def test_every_style_is_found_on_real_aerial_frames(tmp_path):
    shared_file("real/auair_subset")
    tool = load_testset_tool()
    frames = tool.build(tmp_path / "set", per_style=16, seed=11)
    results = tool.score(make_detector("pad", pad_every_frame=True), tmp_path / "set", frames)
    print(tool.report(results, None))
    scoped = [r for r in results if tool.in_scope(r)]
    by_style = {s: np.mean([r["hit"] for r in scoped if r["style"] == s]) for s in PAD_STYLES}
    # Floors a little under what this set measured; the README has the full set's figures.
    assert np.mean([r["hit"] for r in scoped]) >= 0.4
    assert by_style["fiducial"] >= 0.7 and by_style["h_dark_disc"] >= 0.4 and by_style["h_dark_square"] >= 0.4
    # Painted helipads: 8 of the 9 in scope (10 of 13 when the scope went by the scenes' nominal size, a round
    # pad's box being 0.71-1 of it; 8 of those 13 without the H's from stable regions).
    assert by_style["h_circle"] >= 0.7
    hits, false = sum(r["hit"] for r in results), sum(r["false"] for r in results)
    assert hits / (hits + false) >= 0.9  # precision


@pytest.mark.shared_data
@pytest.mark.slow
def test_no_pads_on_the_real_aerial_frames_without_any():
    shared_file("real/auair_subset")
    tool = load_testset_tool()
    counts = tool.false_on_real(make_detector("pad", pad_every_frame=True), SHARED_DATA)
    print(counts)
    assert counts["AU-AIR"] == (0, 80)
    assert counts["karma.mp4"] == (0, 362)  # measured: 0 of 362, and 0 of the 80 AU-AIR frames


def test_the_fiducial_gate_passes_a_marker_and_stops_a_dark_h():
    import cv2

    from flightrl.ingest.detect.fiducial import _dark_border
    from flightrl.ingest.detect.pad import h_template

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    window = np.full((120, 120), 235, np.uint8)
    window[20:100, 20:100] = cv2.aruco.generateImageMarker(dictionary, 7, 80, borderBits=1)
    square = np.float32([[20, 20], [99, 20], [99, 99], [20, 99]])
    assert _dark_border(window, square, 128)
    h = np.full((120, 120), 235, np.uint8)  # a dark H: its hull is a quadrilateral, two sides open
    outline = h_template(80).reshape(-1, 2) + 20
    cv2.fillPoly(h, [np.round(outline).astype(np.int32)], 20)
    assert not _dark_border(h, square, 128)


@pytest.mark.slow
def test_small_h_pads_are_found():
    """40-pixel pads of the three H-on-a-pad styles on textured ground, clear views: the hole of a
    small pad's blob is judged as its mark (before that change: 4 of these 18; now 10)."""
    from flightrl.ingest.detect.pad import PadDetector
    from tests.test_detect_pad import background, iou

    ground = background(np.random.default_rng(3), 960, 480)
    detector, found = PadDetector(threads=1), 0
    for style in ("h_light_square", "h_dark_square", "h_dark_disc"):
        for seed in range(6):
            params = SceneParams(style, 40.0, 20.0 + 25 * seed, 10.0, 8.0, (300.0 + 60 * seed, 240.0), 1.0, 1.0, 0.0,
                                 0.0, 0.0, 0.0, 1.0, 90)
            frame, box = render_scene(ground, params, np.random.default_rng(seed))
            found += max((iou(b, box) for b in detector.detect_one(frame)), default=0.0) >= 0.5
    assert found >= 9


def _found_on_ground(styles, size: float, tilt: float) -> int:
    """How many of 6 clear views per style (yaw 20–145°) of a ``size``-pixel pad ``tilt``° off
    vertical on the pad tests' textured ground are found (IoU ≥ 0.5)."""
    from flightrl.ingest.detect.pad import PadDetector
    from tests.test_detect_pad import background, iou

    ground = background(np.random.default_rng(3), 960, 480)
    detector, found = PadDetector(threads=1), 0
    for style in styles:
        for seed in range(6):
            params = SceneParams(style, size, 20.0 + 25 * seed, tilt, 8.0, (300.0 + 60 * seed, 240.0), 1.0, 1.0, 0.0,
                                 0.0, 0.0, 0.0, 1.0, 90)
            frame, box = render_scene(ground, params, np.random.default_rng(seed))
            found += max((iou(b, box) for b in detector.detect_one(frame)), default=0.0) >= 0.5
    return found


@pytest.mark.slow
@pytest.mark.parametrize(("size", "tilt"), [(40.0, 10.0), (60.0, 40.0)])
def test_small_and_tilted_platforms_are_found_whole(size, tilt):
    """Plain platforms with a thin centre mark, found as a pad-shaped blob with a centred hole
    (``pad_nested.py``): before it 2 of these 12 at each pose, with it 7 (40 px) and 8 (60 px, 40°)."""
    assert _found_on_ground(("platform_square", "platform_disc"), size, tilt) >= 6


@pytest.fixture(scope="module")
def labelled_set(tmp_path_factory):
    """``labelled_set(seed)``: (folder, labels) of the labelled set's 50 frames per style for
    ``seed``, as ``tools/pad_testset.py`` builds it (each seed built once per module)."""
    shared_file("real/auair_subset")
    tool, built = load_testset_tool(), {}

    def get(seed: int):
        if seed not in built:
            folder = tmp_path_factory.mktemp(f"pad_set_{seed}")
            built[seed] = folder, tool.build(folder, per_style=50, seed=seed)
        return built[seed]

    return get


def _found(labelled_set, seed: int, name: str) -> bool:
    from flightrl.ingest.detect.pad import PadDetector

    folder, frames = labelled_set(seed)
    frame = [f for f in frames if f["file"] == name]
    return bool(frame) and load_testset_tool().score(PadDetector(threads=1), folder, frame)[0]["hit"]


@pytest.mark.shared_data
@pytest.mark.slow
def test_a_platform_with_a_faint_cross_is_found_whole(labelled_set, monkeypatch):
    """The labelled set's seed 1, square platforms: a notched mark (a cross, an X) found as a stable
    region may be 40 grey levels from its pad, not 60 (``pad_nested.MIN_NOTCHED_MARK_CONTRAST``;
    frame 13: a cross 54 levels darker). Seed 1 drew the threshold; seeds 2 and 3 are in the README."""
    from flightrl.ingest.detect import pad_nested

    assert _found(labelled_set, 1, "platform_square_0013.jpg")
    monkeypatch.setattr(pad_nested, "MIN_NOTCHED_MARK_CONTRAST", pad_nested.MIN_MARK_CONTRAST)
    assert not _found(labelled_set, 1, "platform_square_0013.jpg")


@pytest.mark.shared_data
@pytest.mark.slow
def test_a_yellow_helipad_is_found_by_its_h_in_the_colour_plane(labelled_set):
    """Seed 0's frame 38: a yellow helipad on grass whose H, joined to its ring, forms no stable region
    in the grey frame; in the Lab b plane (blue–yellow, searched at half size) it does."""
    import cv2

    from flightrl.ingest.detect.pad import region_marks
    from flightrl.ingest.detect.pad_regions import COLOUR_DELTA, _stable_regions, mark_outlines

    folder, frames = labelled_set(0)
    label = next(f for f in frames if f["file"] == "h_circle_0038.jpg")
    frame = load_testset_tool().read_rgb(folder / label["file"])
    cx, cy, w, _ = label["box"]

    def h_near_the_pad(regions, boxes) -> bool:
        marks = region_marks(mark_outlines(regions, boxes, 1))
        return any(abs(m.centre[0] - cx) < 0.1 * w and abs(m.centre[1] - cy) < 0.1 * w for m in marks)

    assert not h_near_the_pad(*_stable_regions(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY), 1))
    half = cv2.resize(frame, (frame.shape[1] // 2, frame.shape[0] // 2), interpolation=cv2.INTER_AREA)
    assert h_near_the_pad(*_stable_regions(cv2.cvtColor(half, cv2.COLOR_RGB2Lab)[..., 2], 2, COLOUR_DELTA))
    assert _found(labelled_set, 0, "h_circle_0038.jpg")
