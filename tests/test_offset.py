"""``--video-offset auto``: the video–log offset from the camera's motion (flightrl/ingest/sources/offset.py).

The test video's frames are a texture warped by a known camera rotation (tests/logfactory.py,
a homography per frame); the log holds that rotation on its own clock, shifted by a known
offset. The estimate must land within one frame period; an unrelated video must be refused
with a warning naming --video-offset, not guessed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.ingest.sources import TopicOverrides, open_source
from flightrl.ingest.sources.offset import estimate_for_source, ncc_valid
from tests import logfactory as lf

FPS = 30
OFFSET = 102.37
"""Log time of the video's first frame (log time = video time + offset)."""


def flight(tmp_path: Path, *, related: bool = True, seed: int = 4) -> tuple[Path, Path]:
    """A ULog of a gimbal turning (and an aircraft yawing) from log time 100 s, and a 5 s video of it
    starting at log time OFFSET (or of something else)."""
    gimbal = lf.smooth_motion(10.0, 50.0, t0=100.0, seed=seed)
    aircraft = lf.smooth_motion(10.0, 100.0, t0=100.0, seed=seed + 1, yaw_amp=4.0, pitch_mid=0.0, pitch_amp=2.0)
    log = lf.write_ulog(tmp_path / "flight.ulg", [lf.gimbal_status_topic(gimbal, 32), lf.attitude_topic(aircraft)])
    # What the camera sees turn: the gimbal's yaw plus the aircraft's (a stabilised gimbal), its pitch.
    world_yaw = gimbal.yaw + np.interp(gimbal.t, aircraft.t, aircraft.yaw)
    seen = lf.Motion(t=gimbal.t - OFFSET, yaw=world_yaw, pitch=gimbal.pitch)
    video = lf.write_video(tmp_path / "cam.mp4", seen if related else None, fps=FPS, duration_s=5.0, seed=seed)
    return log, video


def test_ncc_valid_is_the_pearson_correlation_of_every_placement():
    rng = np.random.default_rng(0)
    long, short = rng.normal(size=200), rng.normal(size=30)
    brute = [np.corrcoef(long[i:i + 30], short)[0, 1] for i in range(171)]
    np.testing.assert_allclose(ncc_valid(long, short), brute, atol=1e-9)


@pytest.mark.slow
def test_auto_offset_is_recovered_within_one_frame(tmp_path):
    log, video = flight(tmp_path)
    with open_source(log, TopicOverrides(video=str(video), video_offset="auto")) as src:
        estimate = estimate_for_source(src.log, src._video())
    assert estimate.trusted, estimate
    assert abs(estimate.offset_s - OFFSET) < 1.0 / FPS, estimate
    assert estimate.correlation > 0.8 and estimate.correlation - estimate.runner_up > 0.3
    low, high = estimate.search_range_s
    assert low <= 100.0 + 1e-6 and high >= 104.9  # every placement of the 5 s video inside the 10 s log


@pytest.mark.slow
def test_unrelated_video_and_log_are_not_guessed(tmp_path):
    log, video = flight(tmp_path, related=False)
    with open_source(log, TopicOverrides(video=str(video), video_offset="auto")) as src:
        estimate = estimate_for_source(src.log, src._video())
    assert not estimate.trusted and estimate.correlation < 0.6
    assert "--video-offset SECONDS" in estimate.warning()


@pytest.mark.slow
def test_ingest_with_auto_offset_records_the_estimate(tmp_path, capsys):
    from flightrl.dataset.metadata import FlightMetadata

    log, video = flight(tmp_path)
    out = tmp_path / "ds"
    assert main(["ingest", str(log), "--video", str(video), "--video-offset", "auto", "--out", str(out),
                 "--no-progress"]) == 0
    assert "(estimated, correlation" in capsys.readouterr().out
    offset = FlightMetadata.load(out).sync.video_offset
    assert offset["source"] == "estimated" and offset["trusted"]
    assert abs(offset["offset_s"] - OFFSET) < 1.0 / FPS
    assert offset["correlation"] > 0.8 and len(offset["search_range_s"]) == 2 and offset["step_s"] > 0


@pytest.mark.slow
def test_ingest_with_a_weak_estimate_warns_and_writes_nothing(tmp_path, capsys):
    log, video = flight(tmp_path, related=False)
    out = tmp_path / "ds"
    assert main(["ingest", str(log), "--video", str(video), "--video-offset", "auto", "--out", str(out),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    warning = next(line for line in err.splitlines() if line.startswith("warning:"))
    assert "weak correlation" in warning and "searched" in warning and "--video-offset SECONDS" in warning
    assert err.strip().splitlines()[-1].startswith("error:") and "--video-offset" in err.splitlines()[-1]
    assert not out.exists()
