"""The replay env over a dataset of many flights (issue 15 item 4): each episode draws its flight and flies at
that flight's altitude and field of view with its detector's noise; --flights / --flight-weights choose them;
held-out flights lend nothing to training; eval reports per flight.

The dataset is the real path a user takes for flights ingested apart (different --altitude and --hfov):
two `flightrl ingest` runs of real ROS1 bags, lerobot's own ``aggregate_datasets``, then `flightrl metadata
rebuild`; every dataset is read back from its files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from flightrl.cli import main
from flightrl.dataset.load import load_flight
from flightrl.dataset.metadata import DetectionStats, combine, pool_detection_stats
from flightrl.env.config import make_config
from flightrl.env.detection import DetectorNoise
from flightrl.env.flights import FlightTable, parse_flight_weights
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.env.transitions import transitions_from_dataset
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.errors import ConfigError
from flightrl.ingest.fleet import aggregate
from tests import bagfactory

FLIGHTS = (("low.bag", 1, 8.0, 70.0), ("high.bag", 2, 14.0, 90.0))  # name, seed, altitude (m), hfov (deg)
N = 12


def cli(*args) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([*map(str, args)])
    return rc, out.getvalue() + err.getvalue()


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    """Each flight ingested alone at its own altitude and field of view."""
    root = tmp_path_factory.mktemp("flights")
    out = []
    for name, seed, altitude, hfov in FLIGHTS:
        bag = bagfactory.write_ros1_bag(root / name, bagfactory.make_flight(N, seed=seed, width=64, height=32)).path
        ds = root / f"{name}.ds"
        rc, text = cli("ingest", bag, "--out", ds, "--altitude", altitude, "--hfov", hfov, "--no-progress")
        assert rc == 0, text
        out.append(ds)
    return out


@pytest.fixture(scope="module")
def both(parts):
    """The two flights in one dataset (lerobot's aggregate, then flightrl's metadata rebuild)."""
    merged = parts[0].parent / "both"
    aggregate(parts, merged, "local/both")
    rc, text = cli("metadata", "rebuild", merged, "--from", *parts)
    assert rc == 0, text
    return load_flight(merged)


def altitudes(env: GimbalTrackVectorEnv, info: dict) -> tuple[np.ndarray, np.ndarray]:
    """Each env's camera height (the info's drone z at reset: no drift yet) and its flight's altitude."""
    records = env.flight.metadata.records()
    return info["drone_pos"][:, 2], np.array([records[env.flight_of(i)].altitude_m for i in range(env.num_envs)])


@pytest.mark.slow
def test_each_episode_flies_its_own_flights_altitude_and_camera(both):
    env = GimbalTrackVectorEnv(200, both, wind="none")
    obs, info = env.reset(seed=0)
    height, expected = altitudes(env, info)
    np.testing.assert_allclose(height, expected)
    low = expected == 8.0
    assert 60 < low.sum() < 140  # each flight equally likely
    # the same nominal aim (pitch −60°) from 8 m with a 70° lens and from 14 m with a 90° one: the pad's box
    # is larger in the low flight's image (box width: observation column 2)
    seen = info["visible"]  # a missed detection holds no box at reset
    assert obs[low & seen, 2].min() > obs[~low & seen, 2].max()
    assert len(set(np.round(obs[low & seen, 2], 6))) == len(set(np.round(obs[~low & seen, 2], 6))) == 1
    # autoreset draws again: after many steps, envs have changed flights and each still flies its own
    for _ in range(400):
        obs, _, _, _, info = env.step(np.zeros((200, 2)))
    height, expected = altitudes(env, info)
    np.testing.assert_allclose(height, expected, atol=1.0)  # wind none: no drift, only the step's numbers


@pytest.mark.slow
def test_single_env_seeded_s_plus_i_is_vector_row_i_across_flights(both):
    vec = GimbalTrackVectorEnv(6, both, path="random")
    obs_v, _ = vec.reset(seed=40)
    singles = [GimbalTrackEnv(both, path="random") for _ in range(6)]
    obs_s = np.stack([e.reset(seed=40 + i)[0] for i, e in enumerate(singles)])
    assert len({vec.flight_of(i) for i in range(6)}) == 2
    rng = np.random.default_rng(0)
    for _ in range(60):
        np.testing.assert_allclose(obs_v, obs_s, atol=1e-6)
        action = rng.uniform(-1, 1, (6, 2))
        obs_v, r_v, *_ = vec.step(action)
        steps = [e.step(a) for e, a in zip(singles, action, strict=True)]
        np.testing.assert_allclose(r_v, [s[1] for s in steps], atol=1e-9)
        # same-step autoreset: an env that ended shows its next episode's first observation
        obs_s = np.stack([e.reset()[0] if term or trunc else o
                          for e, (o, _, term, trunc, _) in zip(singles, steps, strict=True)])


def test_check_env_passes_on_many_flights(both):
    check_env(GimbalTrackEnv(both), skip_render_check=True)


@pytest.mark.slow
def test_flight_weights_choose_flights_by_name_and_pattern(both):
    env = GimbalTrackVectorEnv(50, both, wind="none", flight_weights={"high.bag": 1})
    height, _ = altitudes(env, env.reset(seed=0)[1])
    np.testing.assert_allclose(height, 14.0)
    env = GimbalTrackVectorEnv(800, both, wind="none", flight_weights=parse_flight_weights("low*", "high=1,low*=3",
                                                                                           None))
    height, _ = altitudes(env, env.reset(seed=0)[1])
    assert abs(np.mean(height == 8.0) - 0.75) < 0.06  # 3 : 1
    env = GimbalTrackVectorEnv(50, both, wind="none", flight_weights=parse_flight_weights(None, None, "low.bag"))
    height, _ = altitudes(env, env.reset(seed=0)[1])
    np.testing.assert_allclose(height, 14.0)


def test_unknown_or_empty_flight_choices_are_one_line_errors(both):
    with pytest.raises(ConfigError, match=r"no flight of the dataset is called 'nope.bag'.*low\.bag, high\.bag"):
        make_config(both, flight_weights={"nope.bag": 1})
    with pytest.raises(ConfigError, match="leave no flight"):
        make_config(both, flight_weights={"*": 0})
    with pytest.raises(ConfigError, match="NAME=WEIGHT"):
        parse_flight_weights(None, "low.bag", None)


def test_a_given_altitude_flies_every_flight_there(both):
    cfg = make_config(both, altitude_m=10.0)
    assert cfg.flight_geometry is False
    env = GimbalTrackVectorEnv(40, both, config=cfg, wind="none")
    height, _ = altitudes(env, env.reset(seed=0)[1])
    np.testing.assert_allclose(height, 10.0)
    assert make_config(both).flight_geometry is True


@pytest.mark.slow
def test_a_held_out_flight_lends_no_recorded_track(both):
    records = both.metadata.records()
    env = GimbalTrackVectorEnv(60, both, path="recorded", flight_weights={"low.bag": 1})
    env.reset(seed=0)
    low_episodes = {e for e in range(both.num_episodes) if records[both.episode_flights()[e]].altitude_m == 8.0}
    assert {env.recorded_episode(i) for i in range(60)} <= low_episodes
    assert {env.flight_of(i) for i in range(60)} == {0 if records[0].altitude_m == 8.0 else 1}


@pytest.mark.slow
def test_offline_transitions_take_each_episodes_own_flight(both, parts):
    """The recorded transitions of the merged dataset are each flight's own, as if read from its dataset."""
    merged = transitions_from_dataset(both)
    alone = [transitions_from_dataset(p) for p in parts]
    for key in ("obs", "action", "reward", "next_obs", "terminated"):
        np.testing.assert_allclose(merged[key], np.concatenate([a[key] for a in alone]), atol=1e-6, err_msg=key)
    held_out = transitions_from_dataset(both, config=make_config(both, flight_weights={"low.bag": 1}))
    low = [i for i, (name, *_) in enumerate(FLIGHTS) if name == "low.bag"][0]
    np.testing.assert_allclose(held_out["obs"], alone[low]["obs"], atol=1e-6)  # high.bag lends none


@pytest.mark.slow
def test_vector_env_snapshot_resumes_the_same_flights(both):
    env = GimbalTrackVectorEnv(32, both)
    env.reset(seed=3)
    for _ in range(30):
        env.step(np.full((32, 2), 0.1))
    snap = env.state_dict()
    again = GimbalTrackVectorEnv(32, both)
    again.reset(seed=99)
    again.load_state_dict(snap)
    for _ in range(200):
        a = env.step(np.full((32, 2), -0.2))
        b = again.step(np.full((32, 2), -0.2))
        np.testing.assert_array_equal(a[0], b[0])
    assert [env.flight_of(i) for i in range(32)] == [again.flight_of(i) for i in range(32)]


@pytest.mark.slow
def test_eval_reports_all_flights_then_each(both, tmp_path):
    out = tmp_path / "eval.json"
    rc, text = cli("eval", "--controller", "ibvs", "--dataset", both.root, "--episodes", 2, "--per-flight",
                   "--episode-steps", 20, "--json", out)
    assert rc == 0, text
    assert "all 2 flights" in text and text.count("wind continuous, path square") == 3
    assert ", low.bag" in text and ", high.bag" in text
    rows = json.loads(out.read_text())
    assert [(r["flights"], r["one_flight"]) for r in rows] == [("all 2 flights", False), ("low.bag", True),
                                                               ("high.bag", True)]
    low, high = (r["total_error_m"] for r in rows[1:])
    assert high > low  # the same seeds flown higher: the same pixel errors are more metres on the ground
    rc, text = cli("eval", "--controller", "ibvs", "--dataset", both.root, "--held-out", "--episodes", 1)
    assert rc == 2 and "--held-out needs a --policy run" in text


def test_a_flight_without_boxes_takes_the_detector_noise_of_the_flights_with_boxes(both):
    """A flight ingested with --detector none has no detection statistics to replay: it takes those of the
    flights that have boxes, not the dataset's pooled ones, which count its frames as misses."""
    records = both.metadata.records()
    blind = dataclasses.replace(records[1], detector=dataclasses.replace(records[1].detector,
                                                                         stats=DetectionStats(frames=N)))
    flight = dataclasses.replace(both, metadata=combine([records[0], blind], both.metadata.episodes))
    table = FlightTable.build(make_config(flight), flight)
    assert table.noise[0] == DetectorNoise.from_stats(records[0].detector.stats)
    assert table.noise[1] == DetectorNoise.from_stats(pool_detection_stats([records[0].detector.stats]))
    pooled = flight.metadata.detector.stats  # the blind flight's frames are half of its misses
    assert pooled.miss_rate > 0.5 > records[0].detector.stats.miss_rate
    assert table.noise[1] != DetectorNoise.from_stats(pooled)


@pytest.mark.slow
def test_a_saved_eval_episode_re_renders_with_its_own_flights_camera(both, tmp_path):
    """`flightrl view RUN` re-renders saved eval episodes from the dataset: an episode of the high flight
    (14 m, a 90° lens) must be drawn with that flight's camera and ground, as the env drew it live."""
    from flightrl.viz.record import render_trace, rollout
    from flightrl.viz.trace import EpisodeTrace

    env = GimbalTrackEnv(both, render_mode="rgb_array", episode_steps=6, wind="none")
    def flight_at(seed: int) -> int:
        env.reset(seed=seed)
        return int(both.episode_flights()[env.render_episode()])

    high = next(s for s in range(50) if flight_at(s) == 1)
    episode = rollout(env, lambda obs: np.full(2, 0.3), seed=high, render=True)
    trace = episode.trace
    assert trace.dataset_episode == env.render_episode() and both.episode_flights()[trace.dataset_episode] == 1
    trace = EpisodeTrace.load(trace.save(tmp_path / "ep.npz"))  # as `flightrl view RUN` reads it back
    frames = render_trace(trace, both, env.config.to_dict())
    assert len(frames) == len(episode.frames)
    for ours, live in zip(frames, episode.frames, strict=True):
        np.testing.assert_array_equal(ours, live)
    # the box drawn in the view is the high flight's (a 90° lens at 14 m), not the dataset's mean camera
    low_view = dataclasses.replace(env.config, flight_geometry=False, hfov_deg=70.0, altitude_m=8.0)
    assert not np.array_equal(render_trace(trace, both, low_view.to_dict())[0], frames[0])
