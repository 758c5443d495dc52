"""Pilots of the sample flight: the default tracker flies as it always did, a pid-ff flight's recorded actions are
the controller's own on the observations the offline transitions rebuild, and the poor pilot tracks worse."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flightrl import sample_flight as sf
from flightrl.agents.pid import PIDController, PIDGains
from flightrl.cli import main
from flightrl.dataset.load import open_flight
from flightrl.env.transitions import transitions_from_dataset
from flightrl.errors import ConfigError
from tests.conftest import REPO

SHORT = sf.SampleFlightConfig(seconds=6.0, fps=10, width=160, height=80, seed=3)
FLOWN = replace(SHORT, seconds=15.0)
"""The flights the pilots fly: long enough for a sluggish pilot to fall behind (at 6 s the poor pilot's error was
only 1.5–1.6× the experts')."""
GAINS = PIDGains(kp=(2.0, 1.2), ki=(0.3, 0.3), kd=(0.03, 0.03), k_rate=(0.2, 0.2), k_command=(-0.2, -0.2),
                 servo_tau_s=0.15)
"""Hand-set PID+FF gains of a working tracker (kp 2 on the normalised error is about the tracker's gain of 6 on
degrees); the feed-forward reads the previous action, so a pilot that saw another one would not match."""

spec = importlib.util.spec_from_file_location("make_sample_flight", REPO / "tools" / "make_sample_flight.py")
make_sample_flight = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_sample_flight)


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> dict[str, tuple[Path, sf.SampleTruth]]:
    """The same scene flown by each pilot: bag folder and truth, keyed by pilot (pid-ff from a pid.json)."""
    root = tmp_path_factory.mktemp("pilots")
    gains = root / "pid.json"
    gains.write_text(json.dumps({"controller": "pid-ff", "gains": GAINS.to_dict()}))  # `flightrl train`'s layout
    out = {}
    for pilot in sf.PILOTS:
        cfg = replace(FLOWN, pilot=pilot, pilot_gains=str(gains) if pilot == "pid-ff" else None)
        out[pilot] = root / pilot, sf.render_sample_flight(root / pilot, config=cfg)
    return out


def test_the_default_pilot_flies_the_flight_it_always_flew():
    """Commands of this flight as the renderer gave them before pilots existed (flightrl 72d363d)."""
    assert sf.SampleFlightConfig().pilot == "tracker"
    sim = sf.simulate_flight(SHORT)
    before = np.array([[-6.11431517735, 8.823133220003], [18.52499433649, -6.674651243996],
                       [-14.45390535008, -2.878390354228], [7.640530744768, -15.836562088918]])
    np.testing.assert_allclose(sim.command_dps[[1, 10, 30, 59]], before, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sim.command_dps.sum(0), [-57.395015235614, 85.747694153032], rtol=0, atol=1e-8)
    # A tracker flight's truth names no pilot, so its file (part of the bag's sha256, the flight id) is unchanged.
    assert not set(sf.PILOT_FIELDS) & set(sf.truth_config(SHORT))
    assert sf.truth_config(replace(SHORT, pilot="poor"))["pilot"] == "poor"


def test_every_pilot_flies_the_same_scene(flights):
    truths = [truth for _, truth in flights.values()]
    for truth in truths[1:]:
        np.testing.assert_array_equal(truth.pad_xy, truths[0].pad_xy)
        np.testing.assert_array_equal(truth.drone_xyz, truths[0].drone_xyz)
    assert not np.array_equal(flights["pid-ff"][1].gimbal_yaw_deg, flights["tracker"][1].gimbal_yaw_deg)


@pytest.mark.slow
def test_a_pid_ff_flight_records_the_controllers_actions_on_the_dataset_observations(flights, tmp_path, capsys):
    bag, _ = flights["pid-ff"]
    assert main(["ingest", str(bag), "--out", str(tmp_path / "ds"), "--no-progress"]) == 0
    capsys.readouterr()
    flight = open_flight(tmp_path / "ds")
    # The pilot's action is the commanded rate over the rate ingest records as the gimbal's maximum.
    assert flight.metadata.gimbal.max_rate_dps == FLOWN.pilot_max_rate_dps
    assert (flight.metadata.gimbal.pitch_min_deg, flight.metadata.gimbal.pitch_max_deg) == FLOWN.pitch_limits_deg
    assert flight.num_episodes == 1 and len(flight.action) == FLOWN.frames
    data = transitions_from_dataset(tmp_path / "ds")
    obs = np.concatenate([data["obs"], data["next_obs"][-1:]])  # one row a frame
    assert len(obs) == FLOWN.frames

    def replay(gains: PIDGains) -> np.ndarray:
        controller = PIDController(gains, dt=1.0 / flight.fps)
        return np.concatenate([controller.act(row[None]) for row in obs])

    # Ingest gives each frame the command in effect over the step that follows it: the one answering that
    # frame (stamped 0.3 of a frame after it), so each observation row is paired with the pilot's action on it.
    recorded = flight.action / flight.metadata.gimbal.max_rate_dps
    assert np.abs(recorded).max() > 0.05
    np.testing.assert_allclose(replay(GAINS), recorded, rtol=0, atol=1e-5)
    # Other gains give other actions: the comparison can fail.
    detuned = replace(GAINS, k_command=(0.0, 0.0))
    assert np.abs(replay(detuned) - recorded).max() > 1e-3


def mean_pixel_error(truth: sf.SampleTruth) -> float:
    """Mean distance of the pad's true centre from the image centre, px (not the detected boxes': their
    jitter is a floor every pilot shares, which at 160×80 is most of an expert's error)."""
    centre = np.array([truth.config["width"], truth.config["height"]]) / 2
    return float(np.nanmean(np.hypot(*(np.asarray(truth.pad_center_px)[:, :2] - centre).T)))


def test_the_poor_pilot_tracks_worse_than_the_experts_but_still_tracks(flights):
    errors = {pilot: mean_pixel_error(truth) for pilot, (_, truth) in flights.items()}
    assert errors["poor"] > 1.5 * max(errors["tracker"], errors["pid-ff"]), errors  # measured 2.3×
    poor = flights["poor"][1]
    assert poor.visible.mean() > 0.9 and poor.detected.mean() > 0.8  # it still keeps the pad in view


def test_pilot_mistakes_are_one_line_that_names_the_fix(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"gains": {"kp": [1.0]}}))
    cases = [(["--pilot", "pid-ff"], "--gains: the pid-ff pilot needs its gains"),
             (["--pilot", "pid-ff", "--gains", str(tmp_path / "missing.json")], "cannot be read"),
             (["--pilot", "pid-ff", "--gains", str(bad)], "kp needs two finite numbers"),
             (["--gains", str(bad)], "only the pid-ff pilot flies on gains")]
    for flags, message in cases:
        assert make_sample_flight.main([str(tmp_path / "out"), "--seconds", "1", "--fps", "5", *flags]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and message in err, err
        assert "--gains" in err or "pid.json" in err  # the fix names the flag or the file it wants
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="unknown pilot"):
        sf.render_sample_flight(tmp_path / "out", config=replace(SHORT, pilot="autopilot"))
