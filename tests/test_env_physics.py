"""The replay world's models: camera geometry, gimbal, hover and wind, target paths, detector noise."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flightrl.dataset import schema
from flightrl.env import camera, geometry, noise, target, wind
from flightrl.env.config import make_config
from flightrl.env.detection import DetectorNoise, detector_missing, jitter, target_in_image
from flightrl.env.gimbal import gimbal_step, response_alpha
from flightrl.env.mathops import ARRAY, SCALAR
from flightrl.env.sim import World, initial_state, sense


@pytest.fixture(scope="module")
def flight(env_flight):
    return env_flight


def world(flight, **overrides) -> World:
    return World(make_config(flight, **overrides), flight)


# --- camera geometry ---------------------------------------------------------------------------------

def test_pose_geometry_equals_camera_module_for_floats_and_arrays():
    rng = np.random.default_rng(0)
    yaw, pitch = rng.uniform(-400, 400, 50), rng.uniform(-89, -5, 50)
    cam = np.stack([rng.uniform(-2, 2, 50), rng.uniform(-2, 2, 50), rng.uniform(3, 20, 50)], -1)
    points = np.stack([rng.uniform(-10, 10, 50), rng.uniform(-10, 10, 50), np.zeros(50)], -1)
    f = camera.focal_px(960, 80.0)
    want_aim, _ = camera.aim_point(cam, yaw, pitch)
    want_u, want_v, front = camera.project(points, cam, yaw, pitch, f, 960, 480)
    pose = geometry.gimbal_pose(yaw, pitch, ARRAY)
    np.testing.assert_allclose(np.stack(geometry.aim_point(cam[:, 0], cam[:, 1], cam[:, 2], pose, ARRAY), -1),
                               want_aim, atol=1e-9)
    u, v, depth = geometry.ground_to_pixel(points[:, 0], points[:, 1], cam[:, 0], cam[:, 1], cam[:, 2], pose, f,
                                           960, 480, ARRAY)
    np.testing.assert_array_equal(depth > 1e-6, front)
    assert front.sum() > 30  # most points are in front; pixels of the others are meaningless in both
    np.testing.assert_allclose(u[front], want_u[front], rtol=1e-12)
    np.testing.assert_allclose(v[front], want_v[front], rtol=1e-12)
    for i in np.flatnonzero(front)[:5]:  # the float path gives the same numbers
        a = geometry.gimbal_pose(float(yaw[i]), float(pitch[i]), SCALAR)
        ui, vi, _ = geometry.ground_to_pixel(float(points[i, 0]), float(points[i, 1]), *map(float, cam[i]), a, f, 960,
                                             480, SCALAR)
        assert ui == pytest.approx(want_u[i], rel=1e-12) and vi == pytest.approx(want_v[i], rel=1e-12)


def test_box_is_the_extent_of_the_projected_footprint():
    cam, yaw, pitch, f = np.array([0.3, -0.2, 10.0]), 17.0, -55.0, camera.focal_px(960, 80.0)
    tx, ty, half = 2.0, 6.0, 0.5
    corners = np.array([[tx - half, ty - half, 0], [tx + half, ty - half, 0], [tx + half, ty + half, 0],
                        [tx - half, ty + half, 0]])
    cu, cv, _ = camera.project(corners, cam, yaw, pitch, f, 960, 480)
    pose = geometry.gimbal_pose(yaw, pitch, SCALAR)
    u, v, w, h, front, in_frame = target_in_image(tx, ty, *cam, pose, half, f, 960, 480, SCALAR)
    assert w == pytest.approx(cu.max() - cu.min(), rel=1e-12) and h == pytest.approx(cv.max() - cv.min(), rel=1e-12)
    assert front and in_frame


def test_zero_aim_error_and_centred_target_when_the_gimbal_points_at_it(flight):
    w = world(flight, wind="none", detection_noise=False)
    tx, ty = 1.7, 4.2
    yaw, pitch = geometry.look_at([0.0, 0.0, w.config.altitude_m], [tx, ty])
    s = initial_state(float(yaw), float(pitch), 10, SCALAR)
    sense(s, tx, ty, 0.5, 0.5, 0.5, w.params, SCALAR)
    assert s.dist == pytest.approx(0.0, abs=1e-9)
    assert (s.aim_x, s.aim_y) == pytest.approx((tx, ty), abs=1e-9)
    assert (s.u, s.v) == pytest.approx((w.config.width / 2, w.config.height / 2), abs=1e-9)
    assert s.err_x == pytest.approx(0.0, abs=1e-9) and s.err_y == pytest.approx(0.0, abs=1e-9)
    assert s.engaged and s.visible


def test_target_right_of_centre_is_reduced_by_yaw_right_and_below_by_pitch_down():
    cam, f = (0.0, 0.0, 10.0), camera.focal_px(96, 80.0)
    u0, v0, *_ = target_in_image(1.0, 4.0, *cam, geometry.gimbal_pose(0.0, -60.0, SCALAR), 0.5, f, 96, 64, SCALAR)
    u1, *_ = target_in_image(1.0, 4.0, *cam, geometry.gimbal_pose(2.0, -60.0, SCALAR), 0.5, f, 96, 64, SCALAR)
    _, v1, *_ = target_in_image(1.0, 4.0, *cam, geometry.gimbal_pose(0.0, -62.0, SCALAR), 0.5, f, 96, 64, SCALAR)
    assert u0 > 48 and u1 < u0  # DESIGN.md: increasing yaw moves a right-of-centre target left
    assert v0 > 32 and v1 < v0  # and decreasing pitch moves a below-centre target up


# --- gimbal ------------------------------------------------------------------------------------------

def gimbal_run(cmd, steps, *, dt=0.1, tau=0.05, accel=1e9, limits=(-110.0, 70.0), pitch0=-60.0):
    yaw, pitch, yr, pr = 0.0, pitch0, 0.0, 0.0
    out = []
    for _ in range(steps):
        yaw, pitch, yr, pr = gimbal_step(yaw, pitch, yr, pr, cmd[0], cmd[1], 0.0, 0.0, dt=dt,
                                         alpha=response_alpha(dt, tau), max_rate_change=accel * dt,
                                         pitch_min=limits[0], pitch_max=limits[1], xp=SCALAR)
        out.append((yaw, pitch, yr, pr))
    return np.array(out)


def test_rate_follows_the_command_with_a_first_order_lag():
    run = gimbal_run((100.0, 0.0), 5, dt=0.02, tau=0.05)
    n = np.arange(1, 6)
    np.testing.assert_allclose(run[:, 2], 100.0 * (1 - np.exp(-n * 0.02 / 0.05)), rtol=1e-12)


def test_slew_is_limited_by_the_acceleration_limit_and_the_command():
    run = gimbal_run((120.0, -120.0), 30, dt=0.1, tau=0.05, accel=300.0, limits=(-1e4, 1e4))
    rates = np.concatenate([[[0.0, 0.0]], run[:, 2:4]])
    assert np.abs(np.diff(rates, axis=0)).max() <= 300.0 * 0.1 + 1e-9
    assert rates[1, 0] == pytest.approx(30.0)  # the limit binds from rest
    assert np.abs(rates).max() <= 120.0 + 1e-9
    assert rates[-1, 0] == pytest.approx(120.0, rel=1e-6)


def test_pitch_stops_at_its_limits_with_the_rate_zeroed_and_yaw_is_unlimited():
    down = gimbal_run((120.0, -120.0), 40)
    assert down[:, 1].min() == -110.0 and down[-1, 1] == -110.0 and down[-1, 3] == 0.0
    assert down[-1, 0] > 360.0  # 40 steps at 120 deg/s turn well past a full circle
    up = gimbal_run((0.0, 120.0), 80, pitch0=-110.0)
    assert up[:, 1].max() == 70.0 and up[-1, 3] == 0.0
    assert np.all(np.diff(up[:, 1]) >= 0)


# --- hover and wind ----------------------------------------------------------------------------------

def test_position_hold_drifts_a_third_of_a_metre_in_5_newtons_and_recovers_in_two_seconds(flight):
    cfg = make_config(flight, fps=100.0)
    kw = dict(dt=cfg.dt, mass=cfg.drone_mass_kg, stiffness=cfg.hold_stiffness_n_per_m,
              damping=cfg.hold_damping_n_s_per_m)
    pos = vel = 0.0
    track = []
    for i in range(1500):  # 10 s of a steady 5 N, then 5 s calm
        pos, vel = wind.hover_step(pos, vel, 5.0 if i < 1000 else 0.0, **kw)
        track.append(pos)
    track = np.array(track)
    assert 0.3 <= track[999] <= 1.0 and track[999] == pytest.approx(5.0 / cfg.hold_stiffness_n_per_m, rel=0.01)
    assert track[:1000].max() <= track[999] * 1.01  # critically damped: no overshoot
    assert abs(track[1000 + 200]) < 0.05 * track[999]  # back within 5 % two seconds after the gust


def test_continuous_wind_is_uniform_in_the_configured_range(flight):
    w = world(flight, wind="continuous", wind_force_n=5.0)
    plan = w.plan(np.uint64(12345))
    inputs = w.step_inputs(np.uint64(12345), plan, np.arange(60_000))
    forces = np.stack([inputs.fx, inputs.fy, inputs.fz])
    assert forces.min() >= -5.0 and forces.max() <= 5.0
    assert forces.min() < -4.99 and forces.max() > 4.99
    np.testing.assert_allclose(forces.mean(axis=1), 0.0, atol=0.05)
    np.testing.assert_allclose(forces.var(axis=1), 25.0 / 3.0, rtol=0.02)  # var of U(-F, F) = F²/3
    assert np.abs(np.corrcoef(forces)[np.triu_indices(3, 1)]).max() < 0.02  # X, Y, Z independent
    assert abs(np.corrcoef(inputs.fx[:-1], inputs.fx[1:])[0, 1]) < 0.02  # and fresh every step


def test_vector_env_streams_are_independent_per_env(flight):
    w = world(flight, wind="continuous")
    keys = noise.key_from_rng(np.random.default_rng(0), 64)
    plan = w.plan(keys)
    fx = np.stack([w.step_inputs(keys, plan, np.full(64, t)).fx for t in range(400)], 1)  # (envs, steps)
    corr = np.corrcoef(fx)[np.triu_indices(64, 1)]
    assert np.abs(corr).max() < 0.25 and abs(corr.mean()) < 0.01


def test_single_wind_is_one_gust_in_the_middle_of_each_side_of_the_square(flight):
    w = world(flight, wind="single", path="square")
    cfg = w.config
    key = np.uint64(7)
    inputs = w.step_inputs(key, w.plan(key), np.arange(cfg.episode_steps + 1))
    magnitude = np.hypot(inputs.fx, inputs.fy)
    on = magnitude > 0
    starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
    assert len(starts) == 4  # one lap, four sides
    assert np.all(inputs.fz == 0)
    np.testing.assert_allclose(magnitude[on], cfg.gust_force_n)
    assert on.sum() == 4 * w.gust_steps
    half = cfg.square_side_m / 2
    for start in starts:
        middle = start + w.gust_steps // 2
        offset = np.array([inputs.target_x[middle] - w.center[0], inputs.target_y[middle] - w.center[1]])
        # The middle of a side: one coordinate on the side (±half), the other at the centre.
        assert sorted(np.abs(offset)) == pytest.approx([0.0, half], abs=cfg.target_speed_mps * cfg.dt)
    directions = np.arctan2(inputs.fy[starts], inputs.fx[starts])
    assert len(np.unique(np.round(directions, 6))) == 4


def test_single_wind_on_other_paths_is_four_evenly_spaced_gusts(flight):
    w = world(flight, wind="single", path="circle", episode_steps=400)
    inputs = w.step_inputs(np.uint64(3), w.plan(np.uint64(3)), np.arange(401))
    on = np.hypot(inputs.fx, inputs.fy) > 0
    starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
    np.testing.assert_array_equal(starts + w.gust_steps // 2, [50, 150, 250, 350])


def test_mixed_wind_is_single_plus_continuous_and_none_is_calm(flight):
    key, t = np.uint64(99), np.arange(500)
    parts = {}
    for mode in ("none", "single", "continuous", "mixed"):
        w = world(flight, wind=mode)
        parts[mode] = w.step_inputs(key, w.plan(key), t)
    for axis in ("fx", "fy", "fz"):
        assert np.all(getattr(parts["none"], axis) == 0)
        np.testing.assert_allclose(getattr(parts["mixed"], axis),
                                   getattr(parts["single"], axis) + getattr(parts["continuous"], axis))


# --- target paths ------------------------------------------------------------------------------------

def test_square_path_has_the_configured_area_and_speed(flight):
    w = world(flight, path="square", square_area_m2=30.0, target_speed_mps=0.5, fps=50.0)
    cfg = w.config
    t = np.arange(cfg.episode_steps + 1)
    x, y = target.square_path(t * cfg.dt, center=w.center, side_m=cfg.square_side_m, speed_mps=0.5)
    assert (x.max() - x.min()) * (y.max() - y.min()) == pytest.approx(30.0, rel=1e-9)
    assert (x.mean(), y.mean()) == pytest.approx(w.center, abs=0.01)
    speed = np.hypot(np.diff(x), np.diff(y)) / cfg.dt
    assert np.median(speed) == pytest.approx(0.5, rel=1e-9) and speed.max() <= 0.5 + 1e-9
    assert (x[0], y[0]) == pytest.approx((w.center[0] - cfg.square_side_m / 2, w.center[1] - cfg.square_side_m / 2))
    # episode_steps default: one lap (to the nearest step)
    assert (x[-1], y[-1]) == pytest.approx((x[0], y[0]), abs=0.5 * 0.5 * cfg.dt)
    assert x[1] > x[0] and y[1] == y[0]  # east first, counter-clockwise


def test_circle_and_figure8_keep_their_speed_inside_the_region(flight):
    w = world(flight, fps=50.0)
    t = np.arange(5000) * 0.02
    cx, cy = target.circle_path(t, center=w.center, radius_m=math.sqrt(30 / math.pi), speed_mps=0.5)
    np.testing.assert_allclose(np.hypot(np.diff(cx), np.diff(cy)) / 0.02, 0.5, rtol=1e-3)
    fx, fy = target.figure8_path(t, center=w.center, side_m=w.side_m, speed_mps=0.5)
    assert np.mean(np.hypot(np.diff(fx), np.diff(fy)) / 0.02) == pytest.approx(0.5, rel=0.01)
    assert np.abs(fx - w.center[0]).max() <= w.side_m / 2 + 1e-9


def test_random_path_starts_uniformly_in_the_region_and_stays_there(flight):
    w = world(flight, path="random")
    keys = noise.key_from_rng(np.random.default_rng(1), 4000)
    plan = w.plan(keys)
    half = w.side_m / 2
    rel = plan.start_xy - np.array(w.center)
    assert np.abs(rel).max() <= half
    np.testing.assert_allclose(rel.mean(0), 0.0, atol=0.1)
    np.testing.assert_allclose(rel.var(0), w.side_m**2 / 12, rtol=0.06)
    speeds = np.hypot(*plan.velocity_xy.T)
    assert speeds.max() <= w.config.random_speed_max_mps
    x, y = target.random_path(np.arange(3000.0)[:, None], center=w.center, side_m=w.side_m,
                              start_xy=plan.start_xy[:50], velocity_xy=plan.velocity_xy[:50])
    assert np.abs(x - w.center[0]).max() <= half + 1e-9 and np.abs(y - w.center[1]).max() <= half + 1e-9


def test_recorded_track_projects_back_onto_the_datasets_boxes(flight):
    meta = flight.metadata
    tracks = target.recorded_tracks(flight, altitude_m=meta.altitude_m, hfov_deg=meta.camera.hfov_deg)
    assert [t.episode for t in tracks] == [0]
    xy, rows = tracks[0].xy, flight.episode(0)
    state, box = flight.state[rows], flight.target[rows]
    seen = box[:, schema.TVIS] > 0
    assert (~seen).any()  # the factory drops some frames: those are interpolated
    points = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    cam = np.broadcast_to([0.0, 0.0, meta.altitude_m], points.shape)
    u, v, _ = camera.project(points, cam, state[:, 0], state[:, 1], camera.focal_px(flight.width, meta.camera.hfov_deg),
                             flight.width, flight.height)
    np.testing.assert_allclose(u[seen] / flight.width, box[seen, schema.TX], atol=1e-5)
    np.testing.assert_allclose(v[seen] / flight.height, box[seen, schema.TY], atol=1e-5)
    assert tracks[0].start_yaw_deg == pytest.approx(float(state[0, 0]))


# --- detector ----------------------------------------------------------------------------------------

def test_detector_misses_and_jitter_follow_the_datasets_statistics(flight):
    stats = dataclasses.replace(flight.metadata.detector.stats, miss_rate=0.2, mean_miss_run=3.0, center_jitter=0.01)
    dn = DetectorNoise.from_stats(stats)
    draws = noise.step_uniforms(np.uint64(5), np.arange(100_000))
    missing, was = np.empty(len(draws), bool), False
    for i, u in enumerate(draws[:, noise.MISS].tolist()):
        was = detector_missing(was, u, dn, SCALAR)
        missing[i] = was
    assert missing.mean() == pytest.approx(0.2, abs=0.01)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, missing.astype(int), 0])))[::2]
    assert runs.mean() == pytest.approx(3.0, rel=0.05)
    frame_error = jitter(draws[:, noise.JITTER_U], dn)
    assert np.std(np.diff(frame_error)) == pytest.approx(0.01, rel=0.02)  # center_jitter: frame-to-frame std
    assert DetectorNoise.from_stats(stats, enabled=False).p_lose == 0.0


def test_slow_control_rates_integrate_the_hover_in_substeps(flight):
    from flightrl.env.gimbal_env import GimbalTrackEnv

    assert [wind.hover_substeps(dt) for dt in (1 / 30, 0.1, 0.2, 0.5)] == [1, 1, 2, 5]
    env = GimbalTrackEnv(flight, fps=2.0, wind="continuous", terminate_on_out_of_frame=False,
                         terminate_on_engage=False)
    env.reset(seed=0)
    drift = [env.step(np.zeros(2, np.float32))[4]["drone_pos"] - [0, 0, env.config.altitude_m] for _ in range(200)]
    drift = np.abs(np.array(drift))
    assert 0.01 < drift.max() < 1.0  # stable: the 5 N gusts move it centimetres, never away
