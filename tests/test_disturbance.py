"""The disturbance measured from frames: rotation maths, and a truth test on warped real frames.

The truth test warps a real aerial photograph (AU-AIR, ../shared/data) with a known gimbal motion
plus a known shake (two sinusoids, coloured noise and a gust per axis, ``tests/shakefactory.py``)
and checks the estimate against the shake: RMS within 15 %, dominant frequencies within 10 %, the
gimbal's motion removed once (neither left in nor taken twice).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from flightrl.fidelity.disturbance import fit_rotation, gimbal_axes, image_motion, kabsch, remove_gimbal
from flightrl.fidelity.spectrum import fit_axis
from tests.conftest import shared_file
from tests.shakefactory import known_shake, rotation, warped_recording

PHOTO = "frame_20190906150731_xx_0000424.jpg"


def test_gimbal_axes_invert_a_yaw_and_pitch_change_at_any_pitch():
    rng = np.random.default_rng(0)
    for _ in range(20):
        yaw, pitch = rng.uniform(-180, 180), rng.uniform(-89, 30)
        dyaw, dpitch = rng.uniform(-0.05, 0.05, 2)
        q = rotation(yaw, pitch).T @ rotation(yaw + dyaw, pitch + dpitch)  # the camera's turn, its own axes
        rotvec, _ = cv2.Rodrigues(q)
        got = gimbal_axes(rotvec.ravel(), pitch + dpitch / 2)
        np.testing.assert_allclose(got, [dyaw, dpitch, 0.0], atol=2e-5)


def test_kabsch_and_ransac_recover_a_rotation_among_outliers():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(200, 3)) + [0, 0, 4]
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    true, _ = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))
    b = a @ true.T + rng.normal(scale=1e-4, size=a.shape)
    np.testing.assert_allclose(kabsch(a, b), true, atol=1e-4)
    b[:60] = rng.normal(size=(60, 3))  # 30 % of the tracks on a moving object
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    found, inliers = fit_rotation(a, b, 1e-3, 100, np.random.default_rng(0))
    np.testing.assert_allclose(found, true, atol=2e-4)
    assert inliers[60:].mean() > 0.95 and inliers[:60].mean() < 0.05


@pytest.fixture(scope="module")
def photo():
    """A textured AU-AIR frame (Bebop 2 over a car park), as the view of a camera with 1.8× the test's field."""
    image = cv2.imread(str(shared_file(f"real/auair_subset/images/{PHOTO}")))
    return cv2.resize(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), (640, 360), interpolation=cv2.INTER_AREA)


def gimbal_motion(n: int, fps: float) -> np.ndarray:
    """A logged gimbal sweep: yaw ±8° over 10 s, pitch −45 ± 4° over 7 s."""
    t = np.arange(n) / fps
    return np.stack([8.0 * np.sin(2 * np.pi * t / 10.0), -45.0 + 4.0 * np.sin(2 * np.pi * t / 7.0)], 1)


@pytest.mark.slow
def test_disturbance_of_warped_real_frames_matches_the_known_shake(photo):
    fps, n = 15.0, 300
    shake = known_shake(n, fps, seed=3)
    gimbal = gimbal_motion(n, fps)
    rec = warped_recording(photo, gimbal, shake)
    changes, tracks = image_motion(rec.frames, rec.target, rec.state[:, 1], rec.f_px)
    est = remove_gimbal(changes, tracks, rec.state, fps)
    truth = shake.frame_rates()
    assert est.valid.all() and tracks.min() >= 50

    rms, true_rms = np.sqrt(np.mean(est.rate_dps ** 2, 0)), np.sqrt(np.mean(truth ** 2, 0))
    np.testing.assert_allclose(rms, true_rms, rtol=0.15)
    assert np.sqrt(np.mean((est.rate_dps - truth) ** 2)) < 0.1 * true_rms.min()  # step by step, not only in RMS
    for axis in range(2):
        model = fit_axis(est.rate_dps[:, axis], fps)
        for want in shake.tones_hz[axis]:
            assert min(abs(f - want) for f in model.dominant_hz) < 0.1 * want, (axis, model.dominant_hz)
        assert model.gust_count == 1
    # The gimbal's own motion is gone from the disturbance (removed once), and all of it is in the image.
    gimbal_rate = est.gimbal_dps
    for axis in range(2):
        assert abs(np.corrcoef(est.rate_dps[:, axis] - truth[:, axis], gimbal_rate[:, axis])[0, 1]) < 0.3
    np.testing.assert_allclose(est.image_dps, gimbal_rate + truth, atol=0.5)
    assert np.sqrt(np.mean(est.roll_dps ** 2)) < 0.2  # a 2-axis gimbal makes no roll
    # A log whose angles already hold the shake (a camera IMU's attitude) explains all the image motion.
    imu = remove_gimbal(changes, tracks, rec.state + shake.angles(), fps)
    assert np.sqrt(np.mean(imu.rate_dps ** 2)) < 0.1 * true_rms.min()
