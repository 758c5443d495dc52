"""The replay environment's camera view: geometry agrees with camera.project, real frames in, images out."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from flightrl.dataset.load import load_flight
from flightrl.env import camera
from flightrl.env.render import (
    RenderConfig,
    RenderState,
    SceneRenderer,
    ground_rows,
    ground_texture_from_frame,
    ground_texture_from_image,
    soft_mask,
    target_patch_from_image,
)
from flightrl.errors import DatasetError
from tests.conftest import shared_file
from tests.factory import make_dataset

W, H, HFOV, ALT = 320, 160, 80.0, 10.0
MAGENTA = (255, 0, 255)


def nominal_state(yaw=0.0, pitch=-60.0, target_dx=0.0, target_dy=0.0, size=1.5, cam=(0.0, 0.0, ALT)):
    """A camera at ``cam`` and a target ``(dx, dy)`` metres from the camera's aim point."""
    aim, _ = camera.aim_point(np.array(cam), yaw, pitch)
    return RenderState(np.array(cam, float), yaw, pitch, aim + [target_dx, target_dy], size)


def auair_scene():
    """A nadir AU-AIR parking-lot frame as the ground and a car cut from another frame (1920×1080 JPEGs)."""
    root = shared_file("real/auair_subset")
    annotations = {a["image_name"]: a for a in json.loads((root / "annotations.json").read_text())["annotations"]}

    def rgb(name):
        return cv2.cvtColor(cv2.imread(str(root / "images" / name)), cv2.COLOR_BGR2RGB)

    ground = cv2.resize(rgb("frame_20190829091111_x_0000249.jpg"), (960, 540), interpolation=cv2.INTER_AREA)
    name = "frame_20190829091111_x_0001973.jpg"
    box = annotations[name]["bbox"][0]  # a car seen from above
    car = rgb(name)[box["top"]:box["top"] + box["height"], box["left"]:box["left"] + box["width"]]
    return ground, car


@pytest.fixture(scope="module")
def auair_renderer():
    ground, car = auair_scene()
    return SceneRenderer.from_images(ground, car, W, H, HFOV, altitude_m=ALT, ground_altitude_m=15.0)


@pytest.fixture(scope="module")
def flat_renderer():
    """Grey noise ground and a pure magenta, hard-edged target: the target's pixels are easy to find."""
    rng = np.random.default_rng(0)
    ground = rng.integers(60, 140, size=(400, 400, 3), dtype=np.uint8)
    ground[..., 1] = ground[..., 0]  # grey: never close to magenta
    ground[..., 2] = ground[..., 0]
    patch = np.full((40, 60, 3), MAGENTA, np.uint8)
    config = RenderConfig(feather=0.0)
    return SceneRenderer.from_parts(ground_texture_from_image(ground, 0.05), target_patch_from_image(patch, 0.0),
                                    W, H, HFOV, altitude_m=ALT, config=config)


def magenta_mask(image):
    return (image[..., 0] > 200) & (image[..., 1] < 60) & (image[..., 2] > 200)


def test_output_is_rgb_uint8_of_the_requested_size(auair_renderer):
    image = auair_renderer.render(nominal_state())
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    assert image.std() > 10  # a real textured view, not a blank frame


def test_same_state_renders_the_same_image(auair_renderer):
    state = nominal_state(yaw=12.0, pitch=-55.0, target_dx=0.4)
    first = auair_renderer.render(state)
    assert np.array_equal(first, auair_renderer.render(state))
    ground, car = auair_scene()
    twin = SceneRenderer.from_images(ground, car, W, H, HFOV, altitude_m=ALT, ground_altitude_m=15.0)
    assert np.array_equal(first, twin.render(state))


@pytest.mark.parametrize("yaw, pitch, dx, dy", [(0, -60, 0, 0), (25, -50, 1.5, -1.0), (-140, -75, -0.8, 2.0),
                                                (10, -90, 1.0, 0.5), (0, -35, -3.0, 0.0)])
def test_target_lands_where_camera_project_puts_its_footprint(flat_renderer, yaw, pitch, dx, dy):
    state = nominal_state(yaw, pitch, dx, dy)
    mask = magenta_mask(flat_renderer.render(state))
    u, v, front = camera.project(flat_renderer.target_corners(state), state.cam_pos, yaw, pitch,
                                 flat_renderer.f_px, W, H)
    assert front.all() and mask.sum() > 30
    rows, cols = np.nonzero(mask)
    # Pixel i covers [i, i+1): the drawn box spans the projected corners to within a pixel or so.
    assert abs(cols.min() - u.min()) <= 1.5 and abs(cols.max() + 1 - u.max()) <= 1.5
    assert abs(rows.min() - v.min()) <= 1.5 and abs(rows.max() + 1 - v.max()) <= 1.5
    # And its centre of mass sits on the projected target centre (perspective shifts it a little).
    uc, vc, _ = camera.project(np.array([*state.target_xy, 0.0]), state.cam_pos, yaw, pitch, flat_renderer.f_px,
                               W, H)
    assert abs(cols.mean() + 0.5 - uc) < 1.5 and abs(rows.mean() + 0.5 - vc) < 1.5


def test_target_not_drawn_when_absent_or_out_of_view(flat_renderer):
    state = nominal_state(target_dx=0.3)
    assert magenta_mask(flat_renderer.render(state)).sum() > 30
    state.visible = False
    assert magenta_mask(flat_renderer.render(state)).sum() == 0
    far = nominal_state(target_dx=40.0)
    assert magenta_mask(flat_renderer.render(far)).sum() == 0


def image_shift(before, after):
    """(dx, dy) the content near the image centre moved from ``before`` to ``after`` (phase correlation)."""
    centre = (slice(H // 4, 3 * H // 4), slice(W // 4, 3 * W // 4))
    a, b = (cv2.cvtColor(im[centre], cv2.COLOR_RGB2GRAY).astype(np.float32) for im in (before, after))
    window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, window)
    return dx, dy


def test_yaw_right_moves_the_ground_left_and_pitch_down_moves_it_up(auair_renderer):
    pitch, step = -60.0, 3.0
    base = nominal_state(pitch=pitch, target_dx=30.0)  # target out of view: the ground alone
    turned = RenderState(base.cam_pos, base.yaw_deg + step, pitch, base.target_xy, base.target_size_m)
    dx, dy = image_shift(auair_renderer.render(base), auair_renderer.render(turned))
    # Turning about the vertical axis by Δψ rotates the view about the camera's down axis by Δψ·cos θ.
    expected = auair_renderer.f_px * np.radians(step) * np.cos(np.radians(pitch))
    assert dx < 0 and abs(-dx - expected) < 0.25 * expected and abs(dy) < 0.25 * expected
    lowered = RenderState(base.cam_pos, base.yaw_deg, pitch - step, base.target_xy, base.target_size_m)
    dx, dy = image_shift(auair_renderer.render(base), auair_renderer.render(lowered))
    expected = auair_renderer.f_px * np.radians(step)
    assert dy < 0 and abs(-dy - expected) < 0.25 * expected and abs(dx) < 0.25 * expected


def test_wind_drift_of_the_camera_moves_the_ground_opposite(auair_renderer):
    base = nominal_state(pitch=-90.0, target_dx=30.0)
    drifted = RenderState(base.cam_pos + [0.2, 0.0, 0.0], -0.0, -90.0, base.target_xy, base.target_size_m)
    dx, dy = image_shift(auair_renderer.render(base), auair_renderer.render(drifted))
    expected = auair_renderer.f_px * 0.2 / ALT  # straight down, yaw 0: east is image right
    assert abs(-dx - expected) < 0.25 * expected and abs(dy) < 0.25 * expected


@pytest.mark.parametrize("pitch", [-20.0, -5.0, 0.0, 10.0, 30.0, 70.0, -110.0])
def test_views_near_and_above_the_horizon_fill_the_sky_with_a_plain_colour(auair_renderer, pitch):
    image = auair_renderer.render(RenderState(np.array([0.0, 0.0, ALT]), 30.0, pitch, np.array([0.0, 20.0]), 1.5))
    assert image.shape == (H, W, 3)
    sky = np.array(auair_renderer.config.sky_rgb, np.uint8)
    v0, v1 = ground_rows(H, auair_renderer.f_px, pitch, auair_renderer.config.min_depression_deg)
    sky_rows = np.r_[0:v0, v1:H]
    assert (image[sky_rows] == sky).all()
    half_vfov = np.degrees(np.arctan(H / 2 / auair_renderer.f_px))
    if pitch < half_vfov - 5.0:
        assert v1 - v0 > 0 and image[v0:v1].std() > 5  # the lowest rows still see textured ground
    if pitch > half_vfov:
        assert v1 - v0 == 0  # all sky


def test_ground_rows_match_rays_that_hit_the_ground():
    f = camera.focal_px(W, HFOV)
    for pitch in (-110.0, -90.0, -60.0, -20.0, 0.0, 30.0):
        v0, v1 = ground_rows(H, f, pitch, 0.0)
        rows = np.arange(H) + 0.5
        with np.errstate(invalid="ignore"):  # rays that miss the ground have infinite range
            _, hits = camera.pixel_ray_to_ground(np.full(H, W / 2), rows, np.array([0, 0, ALT]), 0.0, pitch, f, W, H)
        assert np.array_equal(np.flatnonzero(hits), np.arange(v0, v1)), pitch


def test_back_projected_frame_renders_back_to_the_same_view(auair_renderer):
    """Ground → image (render) then image → ground (texture) is a round trip through one camera model."""
    yaw, pitch = 35.0, -55.0
    view = auair_renderer.render(nominal_state(yaw, pitch, target_dx=30.0))
    texture = ground_texture_from_frame(view, yaw, pitch, ALT, HFOV)
    again = SceneRenderer.from_parts(texture, auair_renderer.patch, W, H, HFOV, altitude_m=ALT)
    other_yaw = nominal_state(yaw + 1.0, pitch, target_dx=30.0)
    rerendered = again.render(nominal_state(yaw, pitch, target_dx=30.0)).astype(float)
    # Compare the lower-middle of the view: the texture keeps only a trapezoid's inscribed rectangle.
    window = (slice(H // 2, H - 4), slice(W // 3, 2 * W // 3))
    same = np.abs(rerendered[window] - view[window]).mean()
    shifted = np.abs(auair_renderer.render(other_yaw).astype(float)[window] - view[window]).mean()
    assert same < 6.0 and same < 0.4 * shifted


def test_soft_mask_is_opaque_inside_and_fades_to_zero_at_the_edges():
    alpha = soft_mask(40, 80, 0.25)
    assert alpha[20, 40] == 255 and alpha[0, 0] < 20 and alpha[20, 0] < 40
    assert np.all(np.diff(alpha[20, :40].astype(int)) >= 0)  # monotone ramp towards the middle
    assert soft_mask(10, 10, 0.0).min() == 255


@pytest.fixture(scope="module")
def factory_flight(tmp_path_factory):
    return load_flight(make_dataset(tmp_path_factory.mktemp("render") / "ds", episodes=(30, 20), width=96,
                                    height=64))


def test_renderer_from_a_dataset_uses_its_frames_and_target(factory_flight):
    renderer = SceneRenderer(factory_flight, W, H, HFOV, altitude_m=ALT, episode=1, seed=3)
    start, _ = factory_flight.episode_bounds[1]
    assert factory_flight.target[start + renderer.patch_frame, 5] == 1  # the patch comes from a detection
    state = nominal_state(target_dx=0.5, size=2.0)
    image = renderer.render(state)
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    # The factory's target is a near-white square on a darker texture: it shows where project puts it.
    bright = image.min(axis=2) > 200
    uc, vc, _ = camera.project(np.array([*state.target_xy, 0.0]), state.cam_pos, 0.0, -60.0, renderer.f_px, W, H)
    rows, cols = np.nonzero(bright)
    assert len(rows) > 50
    assert abs(cols.mean() + 0.5 - uc) < 3 and abs(rows.mean() + 0.5 - vc) < 3
    # ... and only there: the ground frame had its copy of the target inpainted away.
    state.visible = False
    assert (renderer.render(state).min(axis=2) > 200).sum() < 5


def test_renderer_seed_and_episode_choices(factory_flight):
    a = SceneRenderer(factory_flight, W, H, HFOV, altitude_m=ALT, seed=1)
    b = SceneRenderer(factory_flight, W, H, HFOV, altitude_m=ALT, seed=1)
    assert (a.ground_frame, a.patch_frame) == (b.ground_frame, b.patch_frame)
    assert np.array_equal(a.render(nominal_state()), b.render(nominal_state()))
    with pytest.raises(DatasetError, match="episode 5"):
        SceneRenderer(factory_flight, W, H, HFOV, altitude_m=ALT, episode=5)


@pytest.fixture(scope="module")
def sample_flight(tmp_path_factory):
    """The embedded sample flight (a short one), ingested with its logged boxes: real pipeline, real files."""
    from flightrl.ingest.pipeline import ingest
    from flightrl.sample_flight import sample_flight_path

    tmp = tmp_path_factory.mktemp("sample")
    bag = sample_flight_path(tmp / "cache", seconds=4, fps=10)
    ingest(bag, tmp / "dataset", detector="log", progress=False)
    return load_flight(tmp / "dataset")


@pytest.mark.slow
def test_pad_detector_finds_the_rendered_pad_where_it_is_drawn(sample_flight):
    from flightrl.ingest.detect import make_detector

    width, height = 960, 480  # the paper's screen
    renderer = SceneRenderer(sample_flight, width, height, sample_flight.metadata.camera.hfov_deg,
                             altitude_m=sample_flight.metadata.altitude_m)
    detector = make_detector("pad", pad_every_frame=True)  # independent frames, not a flight
    rng = np.random.default_rng(7)
    in_view = found = 0
    for _ in range(30):  # poses around the env's nominal one, with hover drift and an off-centre pad
        yaw, pitch = rng.uniform(-40, 40), rng.uniform(-75, -55)
        cam = np.array([*rng.normal(0.0, 0.3, 2), sample_flight.metadata.altitude_m + rng.normal(0.0, 0.2)])
        aim, _ = camera.aim_point(cam, yaw, pitch)
        state = RenderState(cam, yaw, pitch, aim + rng.uniform(-2.0, 2.0, 2), 1.1)
        u, v, _ = camera.project(np.array([*state.target_xy, 0.0]), cam, yaw, pitch, renderer.f_px, width, height)
        if not (60 < u < width - 60 and 60 < v < height - 60):
            continue  # not wholly in view
        in_view += 1
        boxes = detector.detect([renderer.render(state)])[0]
        found += any(abs(b.cx - u) < 6 and abs(b.cy - v) < 6 for b in boxes)
    assert in_view >= 20
    assert found >= 0.9 * in_view, f"pad found in {found} of {in_view} rendered frames"


def test_tiled_mirror_draws_the_same_pixels_as_reflecting_the_texture(auair_renderer):
    """The speed-up (a tiled mirror image, BORDER_WRAP) must not change what is drawn."""
    from flightrl.env.render import _CONTINUOUS_TO_INDEX, _INDEX_TO_CONTINUOUS

    state = nominal_state(yaw=-35.0, pitch=-45.0, target_dx=40.0, cam=(37.0, -12.0, ALT))
    drawn = auair_renderer.render(state)
    g2i = camera.ground_to_image_homography(state.cam_pos, state.yaw_deg, state.pitch_deg, auair_renderer.f_px, W, H)
    m = _CONTINUOUS_TO_INDEX @ g2i @ auair_renderer.texture.pixel_to_ground @ _INDEX_TO_CONTINUOUS
    reflected = cv2.warpPerspective(auair_renderer.texture.image, m, (W, H), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REFLECT)
    v0, v1 = ground_rows(H, auair_renderer.f_px, state.pitch_deg, auair_renderer.config.min_depression_deg)
    diff = np.abs(drawn[v0:v1].astype(int) - reflected[v0:v1])
    assert v1 - v0 > H // 2 and np.percentile(diff, 99) <= 2  # equal up to fixed-point rounding


def test_recorded_patch_keeps_the_target_opaque_and_its_surroundings_clear(factory_flight):
    renderer = SceneRenderer(factory_flight, W, H, HFOV, altitude_m=ALT)
    alpha = renderer.patch.rgba[..., 3]
    h, w = alpha.shape
    assert alpha[h // 2 - 2:h // 2 + 3, w // 2 - 2:w // 2 + 3].min() > 240  # the white square
    corners = [alpha[:h // 10, :w // 10], alpha[:h // 10, -w // 10:], alpha[-h // 10:, :w // 10],
               alpha[-h // 10:, -w // 10:]]
    assert max(float(c.mean()) for c in corners) < 30  # the recorded ground around it does not show
