"""The landing-pad detector on drawn pads, on the embedded sample flight, and on a real flight
without any pad (false detections counted)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from flightrl.ingest.detect import TargetTracker, detection_stats, make_detector
from flightrl.ingest.detect.pad import PAD_CLASS, PadDetector, h_score, h_template
from flightrl.ingest.detect.pad_outline import ellipse_box
from flightrl.ingest.detect.tracker import target_rows, track_boxes
from tests.conftest import shared_file

PAD_STYLES = ("ringed_disc", "plain_disc", "square")


def pad_texture(style: str, rng: np.random.Generator, pixels: int = 200) -> np.ndarray:
    """RGBA pad, alpha = its outline: a white H on a dark or coloured disc or square."""
    img = np.zeros((pixels, pixels, 4), np.uint8)
    c = pixels / 2
    base = tuple(int(v) for v in rng.choice([(40, 42, 48), (160, 30, 30), (30, 60, 150), (20, 110, 40)]))
    white = (240, 240, 240)
    if style == "square":
        img[:] = (*white, 255)
        img[8:-8, 8:-8, :3] = base
    else:
        cv2.circle(
            img, (int(c), int(c)), int(c), (*white, 255) if style == "ringed_disc" else (*base, 255), -1
        )
        cv2.circle(img, (int(c), int(c)), int(c * 0.9), (*base, 255), -1)
        if style == "ringed_disc":
            cv2.circle(img, (int(c), int(c)), int(c * 0.78), (*white, 255), max(2, pixels // 50))
    # The H: posts 0.22 and bar 0.24 of its size, about half the pad.
    hw, hh = 0.5 * pixels * rng.uniform(0.9, 1.1), 0.46 * pixels
    post, bar = 0.22 * hw, 0.24 * hh
    x0, y0 = c - hw / 2, c - hh / 2
    for rect in (
        (x0, y0, x0 + post, y0 + hh),
        (x0 + hw - post, y0, x0 + hw, y0 + hh),
        (x0, c - bar / 2, x0 + hw, c + bar / 2),
    ):
        cv2.rectangle(
            img, (round(rect[0]), round(rect[1])), (round(rect[2]), round(rect[3])), (*white, 255), -1
        )
    return img


_NOISE = np.random.default_rng(12345).standard_normal((560, 1100, 3), dtype=np.float32)  # fits 960x480


def gaussian_noise(rng: np.random.Generator, height: int, width: int, channels: int = 3) -> np.ndarray:
    """Unit Gaussian noise: a random crop of one fixed field (drawing it anew costs ~40 ms)."""
    y, x = rng.integers(0, _NOISE.shape[0] - height), rng.integers(0, _NOISE.shape[1] - width)
    return _NOISE[y : y + height, x : x + width, :channels]


def background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """Grass/dirt-like texture with a few bright clutter shapes (stripes, blobs, a letter T)."""
    noise = cv2.resize(rng.random((height // 8, width // 8)).astype(np.float32), (width, height))
    fine = gaussian_noise(rng, height, width, 1)[..., 0]
    tone = np.array(rng.choice([(70, 110, 50), (120, 100, 70), (90, 90, 95)]), np.float32)
    img = tone * (0.7 + 0.6 * noise[..., None]) + 8 * fine[..., None]
    img = np.clip(img, 0, 255).astype(np.uint8)
    for _ in range(3):  # bright clutter that must not be taken for a pad
        x, y = int(rng.uniform(0, width)), int(rng.uniform(0, height))
        cv2.line(
            img, (x, y), (x + int(rng.uniform(-200, 200)), y + int(rng.uniform(-60, 60))), (230, 230, 225), 4
        )
        cv2.circle(
            img,
            (int(rng.uniform(0, width)), int(rng.uniform(0, height))),
            int(rng.uniform(5, 20)),
            (220, 220, 210),
            -1,
        )
    x, y = int(rng.uniform(0, width - 40)), int(rng.uniform(0, height - 40))
    cv2.rectangle(img, (x, y), (x + 30, y + 6), (235, 235, 235), -1)  # a "T"
    cv2.rectangle(img, (x + 12, y), (x + 18, y + 30), (235, 235, 235), -1)
    return img


def draw_pad_scene(rng: np.random.Generator, width: int = 960, height: int = 480, style: str | None = None):
    """(RGB frame, true pad box cx, cy, w, h) with a pad of random style, size, rotation and tilt."""
    style = style or str(rng.choice(PAD_STYLES))
    pad = pad_texture(style, rng)
    n = pad.shape[0]
    diameter = rng.uniform(50, 150)  # pixels across, in a 960-wide frame
    angle = math.radians(rng.uniform(0, 360))
    tilt = rng.uniform(0.7, 1.0)  # perspective foreshortening of the vertical axis
    cx, cy = rng.uniform(diameter, width - diameter), rng.uniform(diameter, height - diameter)
    c, s = math.cos(angle), math.sin(angle)
    to_centre = np.array([[1.0, 0, -n / 2], [0, 1, -n / 2], [0, 0, 1]])
    rotate_scale = (
        np.diag([1.0, tilt, 1.0])
        @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        * [[diameter / n], [diameter / n], [1]]
    )
    # A keystone (the farther side smaller, up to ±15 %), as an oblique camera sees the ground.
    keystone = np.array([[1.0, 0, 0], [0, 1, 0], [0, rng.uniform(-0.3, 0.3) / diameter, 1]])
    to_place = np.array([[1.0, 0, cx], [0, 1, cy], [0, 0, 1]])
    homography = to_place @ keystone @ rotate_scale @ to_centre
    # Warp and blend only inside the pad's bounding box (the rest of the frame is untouched).
    corners = cv2.perspectiveTransform(np.array([[[0, 0], [n, 0], [n, n], [0, n]]], np.float64), homography)[
        0
    ]
    x0, y0 = np.floor(corners.min(0)).astype(int) - 1
    x1, y1 = np.ceil(corners.max(0)).astype(int) + 1
    shift = np.array([[1.0, 0, -x0], [0, 1, -y0], [0, 0, 1]])
    warped = cv2.warpPerspective(pad, shift @ homography, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR)
    alpha = warped[..., 3:4].astype(np.float32) / 255
    frame = background(rng, width, height)
    roi = frame[y0:y1, x0:x1].astype(np.float32)
    frame[y0:y1, x0:x1] = np.clip(roi * (1 - alpha) + warped[..., :3] * alpha, 0, 255).astype(np.uint8)
    frame = np.clip(frame + 2.5 * gaussian_noise(rng, height, width), 0, 255).astype(np.uint8)
    ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 85])  # as a camera stream would
    frame = cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED)
    ys, xs = np.nonzero(alpha[..., 0] > 0.5)
    xs, ys = xs + x0, ys + y0
    box = np.array(
        [(xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2, np.ptp(xs) + 1, np.ptp(ys) + 1], float
    )
    return frame, box


def iou(box, truth) -> float:
    ax0, ay0, ax1, ay1 = box.cx - box.w / 2, box.cy - box.h / 2, box.cx + box.w / 2, box.cy + box.h / 2
    bx0, by0, bx1, by1 = (
        truth[0] - truth[2] / 2,
        truth[1] - truth[3] / 2,
        truth[0] + truth[2] / 2,
        truth[1] + truth[3] / 2,
    )
    inter = max(0.0, min(ax1, bx1) - max(ax0, bx0)) * max(0.0, min(ay1, by1) - max(ay0, by0))
    return inter / (box.w * box.h + truth[2] * truth[3] - inter)


def hit_rate(detections, truths) -> float:
    hits = [
        max((iou(b, t) for b in boxes), default=0.0) >= 0.5
        for boxes, t in zip(detections, truths, strict=True)
    ]
    return float(np.mean(hits))


# --- the H test itself ----------------------------------------------------------------------------


def outline(points) -> np.ndarray:
    mask = np.zeros((120, 120), np.uint8)
    cv2.fillPoly(mask, [np.asarray(points, np.int32) + 10], 1)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return contours[0]


def test_h_score_accepts_an_h_at_any_angle_and_rejects_other_shapes():
    h = h_template(80).reshape(-1, 2)
    for degrees in (0, 30, 90, 135):
        rotation = cv2.getRotationMatrix2D((40, 40), degrees, 1.0)
        rotated = h @ rotation[:, :2].T + rotation[:, 2] + 10
        assert h_score(outline(rotated)) > 0.75, degrees
    square = [(0, 0), (80, 0), (80, 80), (0, 80)]
    u_shape = [(0, 0), (20, 0), (20, 50), (60, 50), (60, 0), (80, 0), (80, 80), (0, 80)]
    bow_tie = [(0, 0), (80, 0), (45, 40), (80, 80), (0, 80), (35, 40)]
    t_shape = [(0, 0), (80, 0), (80, 20), (50, 20), (50, 80), (30, 80), (30, 20), (0, 20)]
    plus = [
        (30, 0),
        (50, 0),
        (50, 30),
        (80, 30),
        (80, 50),
        (50, 50),
        (50, 80),
        (30, 80),
        (30, 50),
        (0, 50),
        (0, 30),
        (30, 30),
    ]
    for shape in (square, u_shape, bow_tie, t_shape, plus):
        assert h_score(outline(shape)) < 0.25, shape


# --- drawn pads ------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("style", PAD_STYLES)
def test_finds_drawn_pads_of_every_style(style):
    rng = np.random.default_rng(sum(map(ord, style)))
    scenes = [draw_pad_scene(rng, style=style) for _ in range(40)]
    detections = make_detector("pad", pad_every_frame=True).detect([frame for frame, _ in scenes])
    rate = hit_rate(detections, [box for _, box in scenes])
    print(f"pad style {style}: found with IoU >= 0.5 in {rate:.1%} of 40 frames")
    # Measured with the many-style detector: ringed_disc 87.5 %, plain_disc 97.5 %, square 100 %
    # (the H-only detector before it: ≥ 95 % each; it reported H-shaped texture more readily).
    assert rate >= 0.85
    assert all(b.class_id == PAD_CLASS and 0 < b.confidence <= 1 for boxes in detections for b in boxes)


@pytest.mark.slow
def test_no_pad_no_box():
    rng = np.random.default_rng(7)
    frames = [background(rng, 960, 480) for _ in range(20)]
    assert sum(len(b) for b in PadDetector().detect(frames)) == 0


def test_settings_are_recorded():
    detector = make_detector("pad", conf=0.4)
    assert detector.name == "pad" and detector.settings["conf"] == 0.4
    assert detector.settings["work_width"] == 480


# --- the embedded sample flight ----------------------------------------------------------------------


def sample_frames(folder, topic):
    from rosbags.highlevel import AnyReader

    from flightrl.sample_flight import vision_msgs_typestore

    frames = []
    with AnyReader([folder], default_typestore=vision_msgs_typestore()) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        for connection, _, raw in reader.messages(connections=connections):
            jpeg = np.asarray(reader.deserialize(raw, connection.msgtype).data, np.uint8)
            frames.append(cv2.cvtColor(cv2.imdecode(jpeg, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))
    return frames


@pytest.mark.slow
@pytest.mark.parametrize(("width", "height"), [(640, 320), (960, 480)])
def test_finds_the_pad_of_the_sample_flight(tmp_path, width, height):
    sample_flight = pytest.importorskip("flightrl.sample_flight")
    truth = sample_flight.render_sample_flight(
        tmp_path / "bag", seconds=4.0, fps=10, width=width, height=height, seed=3
    )
    frames = sample_frames(tmp_path / "bag", sample_flight.IMAGE_TOPIC)
    assert len(frames) == len(truth.pad_box_px)
    visible = np.flatnonzero(truth.visible)
    assert len(visible) > 0.8 * len(frames)
    detections = PadDetector().detect(frames)
    rate = hit_rate([detections[i] for i in visible], truth.pad_box_px[visible])
    print(
        f"sample flight {width}x{height}: pad found with IoU >= 0.5 in {rate:.1%} of {len(visible)} visible frames"
    )
    assert rate >= 0.95

    # Through the tracker into observation.target rows, as ingest does: one target, few misses.
    tracked = track_boxes(detections, (width, height), TargetTracker(target_class=PAD_CLASS))
    on_target = [t is not None and iou(t, truth.pad_box_px[i]) >= 0.5 for i, t in enumerate(tracked)]
    assert np.mean([on_target[i] for i in visible]) >= 0.95
    stats = detection_stats(target_rows(tracked, (width, height)))
    assert stats.miss_rate <= 0.05
    true_width = truth.pad_box_px[visible, 2] / width
    assert stats.box_width_mean == pytest.approx(true_width.mean(), rel=0.1)


# --- a real flight without a pad -----------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.shared_data
def test_few_false_pads_on_a_real_coastline_flight():
    import av

    path = shared_file("real/gopro_karma/karma.mp4")
    detector = PadDetector()
    frames = false_frames = 0
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            frames += 1
            false_frames += bool(detector.detect_one(frame.to_ndarray(format="rgb24")))
    print(
        f"karma.mp4 (no pad): false pad detections in {false_frames} of {frames} frames ({false_frames / frames:.1%})"
    )
    assert frames == 362
    assert false_frames <= 0.02 * frames  # measured: 0 of 362 (0.0 %) at the default settings


# --- around an H without an outline: a ring, or a plain pad ---------------------------------------


def _h_on(ground: np.ndarray, ring: bool, plain: bool, degrees: float = 30.0, squash: float = 0.75):
    """``ground`` with a light H (48 px tall, posts turned ``degrees``, foreshortened ``squash``
    across them) and optionally a ring 1.9 H heights wide or a plain dark disc around it: (grey
    image, H outline, centre, post axis, height, width)."""
    image = ground.copy()
    angle = math.radians(degrees)
    axis = np.array([math.cos(angle), math.sin(angle)])
    across = np.array([-axis[1], axis[0]])
    centre = np.array([160.0, 120.0])
    height, width = 48.0, 48.0 * 0.82 * squash

    def place(u, v):  # (along the posts, across) in H heights and widths → image pixels
        return centre + np.outer(u * height, axis) + np.outer(v * width, across)

    theta = np.linspace(0, 2 * math.pi, 96, endpoint=False)
    if plain:
        cv2.fillPoly(image, [np.round(place(np.cos(theta), np.sin(theta) / 0.82)).astype(np.int32)], 60)
    if ring:
        for k in (0.9, 0.95):
            cv2.polylines(image, [np.round(place(k * np.cos(theta), k * np.sin(theta) / 0.82)).astype(np.int32)],
                          True, 230, 3)
    template = h_template(64).reshape(-1, 2) / 64 - 0.5  # x across, y along the posts
    outline = place(template[:, 1], template[:, 0]).astype(np.float32)
    cv2.fillPoly(image, [np.round(outline).astype(np.int32)], 230)
    return image, outline.reshape(-1, 1, 2), centre, axis, height, width / 0.82


def test_a_ring_around_an_h_is_measured_and_texture_is_not_plain():
    from flightrl.ingest.detect.pad_ring import plain_around, ring_diameter

    rng = np.random.default_rng(5)
    texture = cv2.resize(rng.integers(40, 200, (30, 40)).astype(np.uint8), (320, 240), interpolation=cv2.INTER_NEAREST)
    image, _, centre, axis, height, width = _h_on(texture, ring=True, plain=False)
    diameter = ring_diameter(image, centre, axis, height, width, 1)
    assert diameter is not None and 1.8 <= diameter <= 2.15, diameter
    bare, *_ = _h_on(texture, ring=False, plain=False)
    assert ring_diameter(bare, centre, axis, height, width, 1) is None
    assert not plain_around(bare, centre, axis, height, width, 230.0)
    on_pad, *_ = _h_on(texture, ring=False, plain=True)
    assert plain_around(on_pad, centre, axis, height, width, 230.0)


def _thin_ring_around_an_h(ground: np.ndarray, ring: int = 1):
    """(grey image, H outline, centre, H size, the ring's outer bounds x0, y0, x1, y1 in
    continuous pixels): a light H 24 px tall, narrow (0.7 of its height), inside a painted ring
    2 px wide seen 40° off vertical along another direction than the H's posts, as a small
    helipad's ring is; ``ring`` -1 paints the ring darker than the ground instead, 0 none."""
    image = ground.copy()
    centre = np.array([160.0, 120.0])
    outline = (h_template(64).reshape(-1, 2) / 64 - 0.5) * [0.7 * 24, 24] + centre
    cv2.fillPoly(image, [np.round(outline).astype(np.int32)], 230)
    a, b, degrees = 19.0, 19.0 * math.cos(math.radians(40)), 60.0  # the ring's centre line
    if ring:
        cv2.ellipse(image, np.round(centre * 16).astype(np.int32).tolist(), (int(a * 16), int(b * 16)), degrees,
                    0, 360, 230 if ring > 0 else 10, 2, cv2.LINE_AA, 4)
    x0, y0, x1, y1 = ellipse_box(*(centre + 0.5), a + 1, b + 1, math.radians(degrees))
    return image, outline.astype(np.float32), centre, 24.0, (x0, y0, x1, y1)


def test_a_thin_ring_is_fitted_as_an_ellipse_whatever_its_perspective():
    """A ring fitted along rays, not sampled through the H's own perspective: the ring's box
    within 1.5 px; none on the bare texture, where the ring is of the other polarity, or on
    specks that stand out on most rays but lie on no one ellipse."""
    from flightrl.ingest.detect.pad_ring import ring_ellipse

    rng = np.random.default_rng(5)
    texture = cv2.resize(rng.integers(60, 140, (30, 40)).astype(np.uint8), (320, 240),
                         interpolation=cv2.INTER_NEAREST)
    texture = cv2.GaussianBlur(texture, (0, 0), 3)
    image, outline, centre, size, truth = _thin_ring_around_an_h(texture)
    found = ring_ellipse(image, centre, size, 1, outline)
    assert found is not None
    np.testing.assert_allclose(found, truth, atol=1.5)
    bare, *_ = _thin_ring_around_an_h(texture, ring=0)
    assert ring_ellipse(bare, centre, size, 1, outline) is None
    dark, *_ = _thin_ring_around_an_h(texture, ring=-1)
    assert ring_ellipse(dark, centre, size, 1, outline) is None
    speckled = texture.copy()  # bright specks on most rays, on no one ellipse
    for x, y in np.random.default_rng(6).uniform((0, 0), (320, 240), (1500, 2)):
        cv2.circle(speckled, (int(x), int(y)), 1, 230, -1)
    speckled, *_ = _thin_ring_around_an_h(speckled, ring=0)
    assert ring_ellipse(speckled, centre, size, 1, outline) is None


def _ringed_pad_frame(light: bool, degrees: float) -> tuple[np.ndarray, np.ndarray]:
    """(RGB frame, true box) of a 120-px square pad with a ring at 0.38 of its width around an H
    (half its width, turned ``degrees``): a white H and ring on a dark square, or dark ones on a
    light square with the H's corners touching the ring."""
    frame = np.full((240, 320, 3), (120, 105, 90), np.uint8)
    pad, ink = ((235, 235, 230), (30, 30, 30)) if light else ((35, 45, 90), (240, 240, 240))
    cv2.rectangle(frame, (100, 60), (219, 179), pad, -1)
    cv2.circle(frame, (160, 120), 45, ink, 4)
    rotation = cv2.getRotationMatrix2D((0, 0), degrees, 1.0)[:, :2]
    scale = 80 if light else 60  # the light pad's H reaches the ring
    outline = (h_template(1).reshape(-1, 2) - 0.5) * [scale * 0.8, scale] @ rotation.T + [160, 120]
    cv2.fillPoly(frame, [np.round(outline * 16).astype(np.int32)], ink, cv2.LINE_AA, 4)
    return frame, np.array([160.0, 120.0, 120.0, 120.0])


@pytest.mark.parametrize("light", [False, True])
def test_a_pad_with_a_ring_around_its_h_is_boxed_to_its_edge(light):
    """The ring is printed on the pad: the pad's colour goes on past it (a dark square: found
    before too), and an H that touches its ring is cut free of it (a light square: no pad was
    found before ``_h_in_ring``)."""
    frame, box = _ringed_pad_frame(light, 35.0)
    boxes = PadDetector(threads=1).detect_one(frame)
    assert max((iou(b, box) for b in boxes), default=0.0) >= 0.5, boxes


def test_a_plain_pad_is_measured_along_rays_even_where_its_colour_runs_into_the_ground():
    from flightrl.ingest.detect.pad_ring import radial_extent

    frame = np.full((240, 320, 3), (90, 110, 70), np.uint8)
    cv2.circle(frame, (160, 120), 60, (235, 235, 230), -1)
    cv2.rectangle(frame, (215, 112), (319, 128), (235, 235, 230), -1)  # a path of the pad's colour
    cv2.line(frame, (140, 120), (180, 120), (30, 30, 30), 5)  # the centre cross
    cv2.line(frame, (160, 100), (160, 140), (30, 30, 30), 5)
    x0, y0, x1, y1 = radial_extent(frame, (160.0, 120.0), 22.0)
    assert abs(x0 - 100) <= 5 and abs(x1 - 221) <= 5 and abs(y0 - 60) <= 5 and abs(y1 - 181) <= 5
    rng = np.random.default_rng(0)
    frame[:] = rng.integers(0, 255, (240, 320, 1), np.uint8)  # texture: no plain pad
    assert radial_extent(frame, (160.0, 120.0), 22.0) is None


def test_small_blobs_are_looked_at_closer_marks_first():
    """A small H (12 px) ranks before specks of texture of about its size (an L, a T, a wedge)."""
    from flightrl.ingest.detect.pad import _small_rank

    h = outline(np.round(h_template(12).reshape(-1, 2)))
    specks = ([(0, 0), (4, 0), (4, 6), (10, 6), (10, 10), (0, 10)], [(0, 0), (12, 0), (0, 12)],
              [(0, 0), (12, 0), (12, 4), (8, 4), (8, 12), (4, 12), (4, 4), (0, 4)])
    for speck in map(outline, specks):
        assert _small_rank(h, cv2.contourArea(h)) < _small_rank(speck, cv2.contourArea(speck))


def _square_mark(kind: str, score: float, cx: float, cy: float, side: float = 20.0):
    from flightrl.ingest.detect.pad import Mark

    corners = np.float32([[cx - side / 2, cy - side / 2], [cx + side / 2, cy - side / 2],
                          [cx + side / 2, cy + side / 2], [cx - side / 2, cy + side / 2]])
    return Mark(kind, corners.reshape(-1, 1, 2), score)


def test_marks_are_grouped_by_pad_best_first():
    from flightrl.ingest.detect.pad import _by_pad

    weak_h, good_h = _square_mark("h", 0.2, 100, 100), _square_mark("h", 0.6, 102, 101)
    fiducial, elsewhere = _square_mark("fiducial", 0.1, 99, 99), _square_mark("h", 0.9, 200, 100)
    groups = _by_pad([weak_h, elsewhere, good_h, fiducial])
    assert [[m.score for m in g] for g in groups] == [[0.1, 0.6, 0.2], [0.9]]  # a decoded marker outranks


def test_the_first_mark_of_a_place_with_a_pad_is_measured_and_no_more(monkeypatch):
    """Two outlines of one H (the coarse search's and a stable region's) may differ enough that only
    the second finds its ring: marks are measured in order until one has a pad reaching ``conf``,
    at most ``MAX_TRIES`` of them."""
    from flightrl.ingest.detect import pad as pad_module

    monkeypatch.setattr(pad_module, "MAX_TRIES", 3)
    detector = PadDetector(threads=1)
    marks = [_square_mark("h", s, 100, 100) for s in (0.8, 0.6, 0.5, 0.4)]
    confidence = {0.8: 0.3, 0.6: 0.7, 0.5: 0.9, 0.4: 0.9}
    measured = []

    def pad_box(image, mark):
        measured.append(mark.score)
        return pad_module._pad(90, 90, 110, 110, confidence[mark.score])

    monkeypatch.setattr(detector, "_pad_box", pad_box)
    image = np.zeros((200, 200, 3), np.uint8)
    assert detector._first_pad(image, marks).confidence == 0.7 and measured == [0.8, 0.6]
    confidence.update({0.6: 0.2, 0.5: 0.1})
    measured.clear()
    assert detector._first_pad(image, marks).confidence == 0.1  # none reaches conf: the last measured
    assert measured == [0.8, 0.6, 0.5]  # MAX_TRIES of the 4


def _painted_helipad_about_as_bright_as_its_ground(rng: np.random.Generator):
    """(RGB frame, the ring's outer bounds): an orange-yellow H and ring painted on brown earth, the paint 4–5 grey
    levels from the ground (36 apart in Lab), the ring 2 px wide and worn through in four places."""
    ground, paint = np.float32([120, 100, 70]), (150, 105, 5)
    noise = cv2.resize(rng.normal(0, 10, (60, 120)).astype(np.float32), (960, 480))
    image = np.clip(ground + noise[..., None] + rng.normal(0, 3, (480, 960, 3)), 0, 255).astype(np.uint8)
    centre, size = np.array([480.0, 240.0]), 30.0
    outline = (h_template(64).reshape(-1, 2) / 64 - 0.5) * [0.8 * size, size] + centre
    cv2.fillPoly(image, [np.round(outline * 16).astype(np.int32)], paint, cv2.LINE_AA, 4)
    radius = 0.95 * size
    for start in range(0, 360, 90):
        cv2.ellipse(image, np.round(centre * 16).astype(np.int32).tolist(), (int(radius * 16),) * 2, 0, start + 10,
                    start + 80, paint, 2, cv2.LINE_AA, 4)
    return cv2.GaussianBlur(image, (0, 0), 0.8), ellipse_box(*(centre + 0.5), radius + 1, radius + 1, 0.0)


def test_a_ring_of_the_hs_paint_is_looked_for_in_its_colour_where_grey_does_not_show_it(monkeypatch):
    """A yellow ring on brown earth barely differs from it in grey; in the H's paint (Lab distance from the ground
    along the H's colour) it stands out, and the pad is boxed to it. Without that plane no pad is reported."""
    from flightrl.ingest.detect import pad

    image, (x0, y0, x1, y1) = _painted_helipad_about_as_bright_as_its_ground(np.random.default_rng(3))
    truth = ((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0)
    boxes = PadDetector(threads=1).detect_one(image)
    assert len(boxes) == 1 and iou(boxes[0], truth) >= 0.8, boxes
    monkeypatch.setattr(pad, "_paint_plane", lambda *args: None)
    assert PadDetector(threads=1).detect_one(image) == []
