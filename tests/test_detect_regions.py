"""Whole pads from stable regions (``flightrl.ingest.detect.pad_regions``): the shape test, plain
and painted pads rendered with ``pad_styles`` onto frames, lawns and stones that are no pad, the
detector's merging of a box centred in a larger one, and a scene only the region path finds."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from flightrl.ingest.detect.pad import PAD_CLASS, PadDetector, _centred_in, _overlap, _suppress_overlaps
from flightrl.ingest.detect.pad_nested import NestedPad, pad_box, painted_box
from flightrl.ingest.detect.pad_regions import MIN_SHAPE_FIT, region_pads, shape_fit
from flightrl.ingest.detect.pad_styles import (
    SceneParams,
    pad_homography,
    pad_texture,
    place_pad,
    render_scene,
)
from flightrl.ingest.records import Box
from tests.test_detect_pad import background, gaussian_noise, iou

WIDTH, HEIGHT = 960, 480
GROUND = (95, 120, 70)


def _ground(seed: int, colour=GROUND, noise: float = 3.0) -> np.ndarray:
    """A uniform ground with mild sensor noise (the pad tests' fixed noise field)."""
    field = gaussian_noise(np.random.default_rng(seed), HEIGHT, WIDTH)
    return np.clip(np.float32(colour) + noise * field, 0, 255).astype(np.uint8)


def _placed(style: str, seed: int, size: float, yaw: float, tilt: float, centre=(470.0, 250.0)):
    """(frame, true box cx, cy, w, h) of one ``style`` pad placed on ``_ground``."""
    frame = _ground(seed)
    rng = np.random.default_rng(seed)
    pad = pad_texture(style, rng)
    truth = place_pad(frame, pad, pad_homography(pad.rgba.shape[0], size, yaw, tilt, centre))
    return frame, truth


def _box_iou(corners, truth) -> float:
    """IoU of (x0, y0, x1, y1, ...) with a (cx, cy, w, h) truth."""
    x0, y0, x1, y1 = corners[:4]
    return iou(Box((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0), truth)


def _rect(contour: np.ndarray) -> tuple[int, int, int, int]:
    x, y, w, h = cv2.boundingRect(np.round(contour).astype(np.int32))
    return x, y, x + w, y + h


def _checked(image: np.ndarray, pads: list[NestedPad]) -> list[tuple]:
    """The boxes of ``pads`` whose colours pass, as the detector checks them."""
    boxes = [pad_box(image, p) if p.mark is None else painted_box(image, p) for p in pads]
    return [b for b in boxes if b is not None]


# --- 1. the shape test ------------------------------------------------------------------------------


def _fit(draw) -> float:
    mask = np.zeros((200, 200), np.uint8)
    draw(mask)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return shape_fit(max(contours, key=cv2.contourArea), mask.shape, (0, 0))


def _poly(points):
    return lambda m: cv2.fillPoly(m, [np.round(np.asarray(points)).astype(np.int32)], 255)


def _circles(*circles):
    def draw(m):
        for (x, y), r in circles:
            cv2.circle(m, (x, y), r, 255, -1)
    return draw


def _rounded_square(m):
    """A square mat whose corners are rounded to a tenth of its side."""
    cv2.rectangle(m, (50, 60), (150, 140), 255, -1)
    cv2.rectangle(m, (60, 50), (140, 150), 255, -1)
    _circles(((60, 60), 10), ((140, 60), 10), ((60, 140), 10), ((140, 140), 10))(m)


PAD_SHAPES = {
    "disc": _circles(((100, 100), 60)),
    "ellipse": lambda m: cv2.ellipse(m, ((100, 100), (140, 80), 30), 255, -1),
    "rotated square": _poly(cv2.boxPoints(((100, 100), (100, 100), 25))),
    "square in perspective": _poly([(50, 60), (150, 50), (160, 150), (40, 140)]),
    "rounded square": _rounded_square,
}
OTHER_SHAPES = {
    "three circles": _circles(((70, 80), 35), ((125, 75), 35), ((100, 130), 35)),
    "L": _poly([(30, 30), (90, 30), (90, 110), (170, 110), (170, 170), (30, 170)]),
}
# A compact lens or a short stadium fits an ellipse well (0.93-0.95): such lawns are told from pads
# by their mark (tests below), not by their shape.


@pytest.mark.parametrize("name", PAD_SHAPES)
def test_discs_and_squares_in_perspective_fit_their_shape(name):
    assert _fit(PAD_SHAPES[name]) >= MIN_SHAPE_FIT


@pytest.mark.parametrize("name", OTHER_SHAPES)
def test_irregular_outlines_do_not(name):
    assert _fit(OTHER_SHAPES[name]) < MIN_SHAPE_FIT - 0.05


def test_shape_fit_takes_the_window_origin_into_account():
    """An outline in frame pixels, judged in a window at its box's corner, fits as well as in a
    window at the frame's origin (the detector passes the region's box corner)."""
    mask = np.zeros((300, 400), np.uint8)
    cv2.circle(mask, (250, 180), 50, 255, -1)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    whole = shape_fit(contours[0], mask.shape, (0, 0))
    window = shape_fit(contours[0], (104, 104), (198, 128))
    assert window >= MIN_SHAPE_FIT and abs(window - whole) < 0.01


# --- 2. plain platforms -----------------------------------------------------------------------------


@pytest.mark.parametrize("style", ["platform_disc", "platform_square"])
@pytest.mark.parametrize(("seed", "size", "yaw", "tilt"), [(0, 80.0, 30.0, 15.0), (1, 100.0, 60.0, 30.0),
                                                           (2, 120.0, 10.0, 0.0)])
def test_plain_platforms_are_found_whole(style, seed, size, yaw, tilt):
    frame, truth = _placed(style, seed, size, yaw, tilt)
    pads = region_pads(frame, 1)
    plain = [p for p in pads if p.mark is None and _box_iou(_rect(p.outline), truth) >= 0.5]
    assert plain, f"no region outlines the pad ({len(pads)} regions)"
    boxes = [b for b in _checked(frame, plain) if _box_iou(b, truth) >= 0.8]
    assert boxes, "the pad's colours did not pass pad_box"
    for pad in plain:  # its mark is centred in it, and a small part of it
        (hx0, hy0, hx1, hy1) = _rect(pad.hole)
        assert abs((hx0 + hx1) / 2 - truth[0]) < 0.1 * size and abs((hy0 + hy1) / 2 - truth[1]) < 0.1 * size
        assert 0.03 <= pad.share <= 0.55


@pytest.mark.parametrize("style", ["platform_disc", "platform_square"])
def test_a_reduced_frame_gives_outlines_in_full_resolution_pixels(style):
    frame, truth = _placed(style, 3, 110.0, 50.0, 20.0)
    small = cv2.resize(frame, (WIDTH // 2, HEIGHT // 2), interpolation=cv2.INTER_AREA)
    pads = region_pads(small, 2)
    assert pads and max(_box_iou(_rect(p.outline), truth) for p in pads) >= 0.85
    assert max(_box_iou(b, truth) for b in _checked(frame, pads)) >= 0.85


# --- 3. painted helipads ----------------------------------------------------------------------------


@pytest.mark.parametrize(("seed", "size"), [(0, 90.0), (1, 110.0)])
def test_a_painted_helipad_is_its_ring_with_the_h_inside(seed, size):
    frame, truth = _placed("h_circle", seed, size, 25.0, 15.0)
    painted = [p for p in region_pads(frame, 1) if p.mark is not None]
    assert painted, "no ring with an H in it"
    passed = [(p, b) for p in painted if (b := painted_box(frame, p)) is not None]
    assert passed and max(_box_iou(b, truth) for _, b in passed) >= 0.8
    for pad, _ in passed:  # H inside the ring's inside, inside the ring
        (ox0, oy0, ox1, oy1), (ix0, iy0, ix1, iy1), (mx0, my0, mx1, my1) = map(_rect, (pad.outline, pad.hole,
                                                                                       pad.mark))
        assert ox0 < ix0 <= mx0 and oy0 < iy0 <= my0 and mx1 <= ix1 < ox1 and my1 <= iy1 < oy1
        assert (mx1 - mx0) * (my1 - my0) < 0.6 * (ix1 - ix0) * (iy1 - iy0)


def test_a_ring_around_ground_of_another_colour_is_no_painted_helipad():
    """The same ring and H, the ground inside the ring repainted: not one ground, so not painted
    straight on it (``painted_box`` says no, for the very candidates it passed before)."""
    frame, truth = _placed("h_circle", 0, 100.0, 25.0, 15.0)
    passed = [p for p in region_pads(frame, 1) if p.mark is not None and painted_box(frame, p) is not None]
    assert passed
    pad = passed[0]
    inside = np.zeros(frame.shape[:2], np.uint8)
    cv2.fillPoly(inside, [np.round(pad.hole).astype(np.int32)], 1)
    inside &= ~cv2.dilate(_mask_of(pad.mark, frame.shape), np.ones((5, 5), np.uint8)) & 1
    repainted = frame.copy()
    repainted[inside > 0] = (160, 60, 150)
    assert all(painted_box(repainted, p) is None for p in passed)


def _mask_of(contour: np.ndarray, shape) -> np.ndarray:
    mask = np.zeros(shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(contour).astype(np.int32)], 1)
    return mask


# --- 4. what is no pad --------------------------------------------------------------------------------

LAWN = (60, 140, 50)  # about the ground's grey: only the Lab a channel tells it from the ground
EARTH = (120, 100, 70)


def _lawn(disc: bool, mark: str, size: int = 100) -> np.ndarray:
    """Earth with a lawn (a disc, or three overlapping circles) and, at its centre, a solid dark
    stone or a thin white cross."""
    frame, c, r = _ground(0, EARTH), (WIDTH // 2, HEIGHT // 2), size // 2
    if disc:
        cv2.circle(frame, c, r, LAWN, -1, cv2.LINE_AA)
    else:
        for dx, dy in ((-25, -10), (25, -15), (0, 25)):
            cv2.circle(frame, (c[0] + dx * size // 100, c[1] + dy * size // 100), int(0.6 * r), LAWN, -1, cv2.LINE_AA)
    if mark == "stone":
        cv2.ellipse(frame, (c, (0.4 * size, 0.3 * size), 20), (45, 45, 45), -1, cv2.LINE_AA)
    else:
        arm, width = int(0.2 * size), max(2, size // 12)
        cv2.line(frame, (c[0] - arm, c[1]), (c[0] + arm, c[1]), (245, 245, 245), width, cv2.LINE_AA)
        cv2.line(frame, (c[0], c[1] - arm), (c[0], c[1] + arm), (245, 245, 245), width, cv2.LINE_AA)
    return frame


def _anything_at_the_centre(image, pads) -> bool:
    truth = (WIDTH / 2, HEIGHT / 2, 100.0, 100.0)
    return any(_box_iou(b, truth) >= 0.3 for b in _checked(image, pads))


def test_a_round_lawn_with_a_cross_is_a_pad_and_with_a_stone_is_not():
    """The control: the region path finds the disc of lawn when its mark is a thin cross; a solid
    stone in its place is no mark, and nothing is reported there, by it or by the detector."""
    crossed = _lawn(disc=True, mark="cross")
    assert _anything_at_the_centre(crossed, region_pads(crossed, 1))
    stone = _lawn(disc=True, mark="stone")
    assert not _anything_at_the_centre(stone, region_pads(stone, 1))
    assert PadDetector(threads=1).detect_one(stone) == []


def test_an_irregular_lawn_is_no_pad_whatever_its_mark():
    """Three overlapping circles of lawn: no disc, no square (the shape test), so no region pad,
    with a thin cross on it or a stone; with the stone the detector reports nothing either."""
    for mark in ("cross", "stone"):
        frame = _lawn(disc=False, mark=mark)
        assert not _anything_at_the_centre(frame, region_pads(frame, 1)), mark
    assert PadDetector(threads=1).detect_one(_lawn(disc=False, mark="stone")) == []


@pytest.mark.parametrize("square", [False, True])
def test_a_white_slab_with_a_solid_dot_is_no_region_pad_but_with_a_ring_it_is(square):
    """A solid dark dot centred on a white rectangle or square is a blob, not a printed mark
    (``MAX_MARK_SOLIDITY``); a thin ring of that size in its place is one."""
    half_w, half_h = 50, 50 if square else 35
    c = (WIDTH // 2, HEIGHT // 2)
    found = {}
    for mark, thickness in (("dot", -1), ("ring", 5)):
        frame = _ground(0, EARTH)
        cv2.rectangle(frame, (c[0] - half_w, c[1] - half_h), (c[0] + half_w, c[1] + half_h), (240, 240, 235), -1)
        cv2.circle(frame, c, 15, (30, 30, 30), thickness, cv2.LINE_AA)
        truth = (c[0], c[1], 2 * half_w + 1, 2 * half_h + 1)
        found[mark] = [b for b in _checked(frame, region_pads(frame, 1)) if _box_iou(b, truth) >= 0.5]
    assert found["dot"] == [] and found["ring"]


# --- 5. a box centred in a larger one -----------------------------------------------------------------


def _box(cx, cy, side, confidence) -> Box:
    return Box(cx, cy, side, side, confidence, PAD_CLASS)


def test_a_box_centred_in_a_larger_one_is_a_part_of_it():
    pad = _box(200, 200, 100, 0.6)
    assert _centred_in(_box(205, 198, 40, 0.9), pad)
    assert not _centred_in(_box(235, 200, 40, 0.9), pad)  # off the centre by 0.35 of its size
    assert not _centred_in(_box(200, 200, 80, 0.9), pad)  # more than half its area
    assert not _centred_in(pad, _box(205, 198, 40, 0.9))  # the larger one is no part of the smaller
    assert not _centred_in(Box(200, 200, 120, 20, 0.9, PAD_CLASS), pad)  # wider than it


def test_suppression_keeps_the_pad_not_its_mark_and_the_most_confident_of_equals():
    pad, mark = _box(200, 200, 100, 0.6), _box(203, 201, 40, 0.95)
    assert _suppress_overlaps([mark, pad], 4) == [pad]  # its H or ring, more confident, gives way
    corner = _box(240, 240, 30, 0.95)  # inside the pad but off its centre: not merged by centring
    assert _suppress_overlaps([pad, corner], 4) == [corner, pad]  # overlap 0.09 < 0.3: both kept
    weaker, stronger = _box(500, 200, 80, 0.7), _box(510, 205, 80, 0.8)
    assert _suppress_overlaps([weaker, stronger], 4) == [stronger]
    far = [_box(100 + 150 * i, 300, 60, 0.5 + 0.05 * i) for i in range(5)]
    assert _suppress_overlaps(far, 3) == far[::-1][:3]  # the most confident, at most ``limit``


def test_a_centred_box_gives_way_only_to_a_pad_that_is_kept():
    """A weak outer box beaten by another pad leaves the box centred in it standing."""
    weak_outer = _box(200, 200, 100, 0.55)
    centred = _box(200, 200, 40, 0.9)
    rival = _box(245, 200, 100, 0.8)  # beats the weak box (IoU 0.38), barely touches the centred one
    assert _overlap(rival, weak_outer) >= 0.3 > _overlap(rival, centred)
    assert _suppress_overlaps([weak_outer, centred, rival], 4) == [centred, rival]


# --- 6. the detector with and without the region path --------------------------------------------


@pytest.mark.parametrize(("style", "size"), [("platform_disc", 60.0), ("platform_disc", 70.0),
                                             ("platform_square", 60.0)])
def test_the_region_path_finds_a_red_platform_the_others_miss(style, size):
    """A red platform with a white centre mark on the pad tests' textured ground (seed 0 draws it
    red, ~the ground's grey), 60-70 px: found (IoU >= 0.5) only with ``regions`` on."""
    ground = background(np.random.default_rng(3), WIDTH, HEIGHT)
    params = SceneParams(style, size, 20.0, 10.0, 8.0, (300.0, 240.0), 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 90)
    frame, truth = render_scene(ground, params, np.random.default_rng(0))
    without = PadDetector(threads=1, regions=False).detect_one(frame)
    found = PadDetector(threads=1).detect_one(frame)
    assert max((iou(b, truth) for b in without), default=0.0) < 0.5, without
    assert max((iou(b, truth) for b in found), default=0.0) >= 0.8, found
    assert any(_box_iou(b, truth) >= 0.8 for b in _checked(frame, region_pads(frame, 1)))


# --- 7. --pad-fast ---------------------------------------------------------------------------------


def test_pad_fast_searches_regions_at_half_the_width(tmp_path, capsys):
    from flightrl.cli import main
    from flightrl.ingest.detect import make_detector

    assert make_detector("pad", pad_every_frame=True).config.region_width == 960
    fast = make_detector("pad", pad_fast=True, pad_every_frame=True)
    assert fast.config.region_width == 480 and fast.settings["region_width"] == 480
    # The price: the 70-pixel red platform that only the region path finds at 960 wide (test above)
    # is lost at 480.
    ground = background(np.random.default_rng(3), WIDTH, HEIGHT)
    params = SceneParams("platform_disc", 70.0, 20.0, 10.0, 8.0, (300.0, 240.0), 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                         90)
    frame, truth = render_scene(ground, params, np.random.default_rng(0))
    assert max((iou(b, truth) for b in fast.detect_one(frame)), default=0.0) < 0.5
    # Without --detector pad it is a usage error, said before anything is read.
    assert main(["ingest", str(tmp_path / "missing.bag"), "--out", str(tmp_path / "x"), "--pad-fast"]) != 0
    assert "--pad-fast" in capsys.readouterr().err
