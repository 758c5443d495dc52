"""flightrl.viz and `flightrl view`: recordings read back with rerun's own reader and CLI.

Every recording here is opened with ``rerun.experimental.RrdReader`` (the SDK's reader) and
``rerun rrd verify``; the entities, timelines and row counts are checked against the dataset
or the episode that was logged.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from rerun.experimental import RrdReader

import flightrl  # noqa: F401  (registers the env)
from flightrl.agents.pid import PIDController, PIDGains
from flightrl.cli import main as cli_main
from flightrl.dataset.load import load_flight
from flightrl.errors import DatasetError, FlightrlError
from flightrl.viz import (
    EpisodeTrace,
    log_episode,
    new_recording,
    record_dataset_episode,
    record_eval_episodes,
    rollout,
    save_eval_episodes,
    trace_from_flight,
)
from flightrl.viz.blueprint import episode_blueprint
from flightrl.viz.record import load_eval_episodes
from tests.factory import make_dataset

RERUN_CLI = Path(sys.executable).parent / "rerun"


def rrd_contents(path: Path) -> dict[str, dict]:
    """Per entity path: temporal rows, static rows and the timelines its data is indexed by."""
    contents: dict[str, dict] = defaultdict(lambda: {"rows": 0, "static_rows": 0, "timelines": set()})
    for chunk in RrdReader(path).stream():
        entry = contents[chunk.entity_path.lstrip("/")]
        if chunk.is_static:
            entry["static_rows"] += chunk.num_rows
        else:
            entry["rows"] += chunk.num_rows
            entry["timelines"].update(chunk.timeline_names)
    return dict(contents)


def component_values(path: Path, entity: str, component: str) -> list:
    """Per temporal row of ``entity``, the list of values of ``component`` (e.g. ``Boxes2D:centers``)."""
    values = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path.lstrip("/") == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            values += batch.column(batch.schema.names.index(component)).to_pylist()
    return values


def rrd_verify(path: Path) -> None:
    result = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True,
                            timeout=120, env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"})
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("viz") / "ds", episodes=(30, 24), width=96, height=64, fps=10)


@pytest.fixture(scope="module")
def flight(dataset):
    return load_flight(dataset)


# -- dataset episodes ----------------------------------------------------------------------------------


def test_trace_from_flight_matches_the_dataset(flight):
    trace = trace_from_flight(flight, 1)
    rows = flight.episode(1)
    assert trace.num_steps == rows.stop - rows.start == 24
    np.testing.assert_allclose(trace.yaw_deg, flight.state[rows, 0], rtol=1e-6)
    visible = flight.target[rows, 5] > 0
    np.testing.assert_array_equal(trace.visible, visible)
    np.testing.assert_allclose(trace.box_px[visible, 0], flight.target[rows][visible, 0] * flight.width, rtol=1e-5)
    assert np.isnan(trace.pixel_error[~visible]).all()
    # The derived ground target of a box at the image centre would coincide with the aim point; the
    # error is zero exactly where the box centre is at the centre, and grows with the pixel error.
    err = np.hypot(*trace.aim_error_m[visible].T)
    assert np.corrcoef(err, trace.pixel_error[visible])[0, 1] > 0.8
    assert np.isfinite(trace.aim_xy).all()


def test_trace_from_flight_rejects_unknown_episode(flight):
    with pytest.raises(DatasetError, match="no episode 5"):
        trace_from_flight(flight, 5)


@pytest.mark.slow
def test_dataset_recording_entities_timelines_counts(tmp_path, flight):
    out = record_dataset_episode(flight, tmp_path / "ep1.rrd", episode=1)
    rrd_verify(out)
    contents = rrd_contents(out)
    n = flight.episode_bounds[1][1] - flight.episode_bounds[1][0]
    visible = int((flight.target[flight.episode(1), 5] > 0).sum())
    assert contents["camera/image"]["rows"] == n
    assert contents["camera/image"]["timelines"] >= {"frame", "time"}
    for series in ("gimbal/yaw", "gimbal/pitch", "gimbal/command/yaw_rate", "gimbal/command/pitch_rate",
                   "error/pixel", "error/aim_x", "error/aim_y"):
        assert contents[series]["rows"] == n, series
        assert contents[series]["static_rows"] == 1, series  # its SeriesLines style
    # One box per frame where the detector saw the target, none where it did not.
    assert contents["camera/image/target"]["rows"] == n
    assert 0 < visible < n
    boxes = component_values(out, "camera/image/target", "Boxes2D:centers")
    assert [len(b) for b in boxes] == (flight.target[flight.episode(1), 5] > 0).astype(int).tolist()
    arrows = component_values(out, "camera/image/aim_error", "Arrows2D:vectors")
    assert sum(len(a) for a in arrows) == visible
    for static in ("camera/image/centre", "camera/image/frame", "ground/target_path", "ground/aim_path"):
        assert contents[static]["static_rows"] >= 1 and contents[static]["rows"] == 0, static
    assert contents["ground/aim"]["rows"] == n
    assert "reward" not in contents  # datasets carry no reward
    reader = RrdReader(out)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1


def test_images_are_jpeg_and_stride_thins_them(tmp_path, flight):
    full = record_dataset_episode(flight, tmp_path / "full.rrd", episode=0)
    thin = record_dataset_episode(flight, tmp_path / "thin.rrd", episode=0, image_stride=3)
    assert rrd_contents(thin)["camera/image"]["rows"] == 10  # frames 0, 3, ..., 27 of 30
    assert thin.stat().st_size < full.stat().st_size
    media = {str(v) for chunk in RrdReader(full).stream() if chunk.entity_path == "/camera/image"
             for name, v in zip(chunk.to_record_batch().schema.names, chunk.to_record_batch().columns, strict=True)
             if name.endswith("media_type")}
    assert any("image/jpeg" in m for m in media)


def test_video_mode_references_the_datasets_mp4(tmp_path, flight):
    """``images="video"``: the MP4 once, then per step the frame of that episode (episode 1 starts at 3 s)."""
    out = record_dataset_episode(flight, tmp_path / "video.rrd", episode=1, images="video")
    rrd_verify(out)
    refs, assets = [], 0
    for chunk in RrdReader(out).stream():
        if chunk.entity_path != "/camera/image":
            continue
        batch = chunk.to_record_batch()
        if chunk.is_static:
            assets += "AssetVideo:blob" in batch.schema.names
        else:
            refs += [v[0] for v in batch.column(batch.schema.names.index("VideoFrameReference:timestamp")).to_pylist()]
    assert assets == 1
    _, start_s = flight.video_path(1)
    expected = np.round((start_s + np.arange(24) / flight.fps) * 1e9)
    np.testing.assert_allclose(refs, expected, atol=0.5e9 / flight.fps)
    with pytest.raises(FlightrlError, match="image mode"):
        record_dataset_episode(flight, tmp_path / "x.rrd", images="png")


@pytest.mark.slow
def test_300_frame_episode_stays_small(tmp_path):
    """A 300-frame 320×160 episode (JPEG 75) stays under 6 MB: 20 kB a frame, everything included."""
    ds = make_dataset(tmp_path / "long", episodes=(300,), width=320, height=160, fps=30)
    out = record_dataset_episode(load_flight(ds), tmp_path / "long.rrd")
    size_mb = out.stat().st_size / 1e6
    assert rrd_contents(out)["camera/image"]["rows"] == 300
    assert size_mb < 6.0, f"{size_mb:.2f} MB"


# -- the aircraft's attitude beside the gimbal's ---------------------------------------------------------


def blueprint_names(blueprint) -> list:
    names = []

    def walk(item):
        names.append(getattr(item, "name", None))
        for child in getattr(item, "contents", []) or []:
            walk(child)

    walk(blueprint.root_container)
    return names


def test_aircraft_attitude_is_logged_beside_the_gimbal_only_where_the_dataset_has_it(tmp_path, flight):
    rows = flight.episode(1)
    n = rows.stop - rows.start
    attitude = np.stack([np.linspace(-5, 5, flight.num_frames), np.linspace(2, 8, flight.num_frames),
                         np.linspace(170, 200, flight.num_frames)], 1).astype(np.float32)
    with_it = record_dataset_episode(dataclasses.replace(flight, aircraft=attitude), tmp_path / "a.rrd", episode=1)
    contents = rrd_contents(with_it)
    for axis, name in enumerate(("roll", "pitch", "yaw")):
        entity = f"aircraft/{name}"
        assert contents[entity]["rows"] == n and contents[entity]["static_rows"] == 1
        assert contents[entity]["timelines"] >= {"frame", "time"}
        got = [v[0] for v in component_values(with_it, entity, "Scalars:scalars")]
        np.testing.assert_allclose(got, attitude[rows, axis], rtol=1e-6)
    trace = trace_from_flight(dataclasses.replace(flight, aircraft=attitude), 1)
    assert "aircraft attitude (deg)" in blueprint_names(episode_blueprint([""], [trace]))
    # The dataset fixture has no observation.aircraft: neither the entities nor the plot.
    without = record_dataset_episode(flight, tmp_path / "b.rrd", episode=1)
    assert flight.aircraft is None and not any(path.startswith("aircraft") for path in rrd_contents(without))
    assert "aircraft attitude (deg)" not in blueprint_names(episode_blueprint([""], [trace_from_flight(flight, 1)]))


@pytest.mark.slow
def test_cli_view_of_an_ingested_bag_shows_its_imu_attitude(tmp_path):
    """A ROS bag with an Imu topic, ingested, then `flightrl view`: the dataset's attitude in the .rrd."""
    from flightrl.ingest.pipeline import ingest
    from tests.bagfactory import make_flight, write_ros1_bag

    written = write_ros1_bag(tmp_path / "f.bag", make_flight(10, aircraft="imu"))
    ingest(written.path, tmp_path / "ds", detector="log", progress=False)
    out = tmp_path / "imu.rrd"
    assert cli_main(["view", str(tmp_path / "ds"), "--out", str(out)]) == 0
    aircraft = load_flight(tmp_path / "ds").aircraft
    for axis, name in enumerate(("roll", "pitch", "yaw")):
        got = [v[0] for v in component_values(out, f"aircraft/{name}", "Scalars:scalars")]
        np.testing.assert_allclose(got, aircraft[:, axis], rtol=1e-6)
    assert len(RrdReader(out).blueprints()) == 1


# -- evaluation episodes -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def episodes(dataset):
    env = gymnasium.make("flightrl/GimbalTrack-v0", dataset=dataset, render_mode="rgb_array", wind="continuous",
                         path="square", reward_mode="5", episode_steps=40, terminate_on_out_of_frame=False)
    pid = PIDController(PIDGains(), dt=env.unwrapped.config.dt)
    tracked = rollout(env, lambda obs: pid.act(obs[None])[0], seed=7, render=True)
    still = rollout(env, lambda obs: np.zeros(2, np.float32), seed=7, render=True)
    return {"pid": tracked, "still": still}, env


def test_rollout_trace_follows_the_env(episodes):
    eps, env = episodes
    trace = eps["pid"].trace
    assert trace.num_steps == 41 == len(eps["pid"].frames)  # reset + 40 steps (mode 5 goes on while held)
    assert np.isnan(trace.reward[0]) and np.isfinite(trace.reward[1:]).all()
    assert eps["pid"].frames[0].shape == (env.unwrapped.config.height, env.unwrapped.config.width, 3)
    # Same seed, same wind and path: only the controller differs.
    np.testing.assert_allclose(eps["pid"].trace.wind_force, eps["still"].trace.wind_force)
    np.testing.assert_allclose(eps["pid"].trace.target_xy, eps["still"].trace.target_xy)
    assert np.abs(eps["still"].trace.command_dps).max() == 0
    # The PID holds the target nearer the centre than a gimbal that never moves.
    assert np.nanmean(eps["pid"].trace.pixel_error) < np.nanmean(eps["still"].trace.pixel_error)
    # The box projected from the ground target sits where the env's pixel error says.
    vis = trace.visible
    np.testing.assert_allclose(np.hypot(trace.box_px[vis, 0] - trace.width / 2, trace.box_px[vis, 1] - trace.height / 2),
                               trace.pixel_error[vis], atol=2.0)


def test_log_episode_takes_raw_env_infos(tmp_path, episodes):
    """The brief's call: ``log_episode(rec, prefix, frames, infos, config=..., rewards=...)`` on a hand-run loop."""
    _, env = episodes
    obs, info = env.reset(seed=11)
    infos, rewards, frames = [info], [], [env.render()]
    for _ in range(12):
        obs, reward, _, _, info = env.step(np.array([0.3, -0.2], np.float32))
        infos.append(info)
        rewards.append(reward)
        frames.append(env.render())
    as_columns = {k: np.stack([i[k] for i in infos]) for k in infos[0]}
    rec = new_recording("manual")
    rec.save(tmp_path / "manual.rrd")
    a = log_episode(rec, "eval/list", frames, infos, config=env.unwrapped.config, rewards=rewards)
    b = log_episode(rec, "eval/columns", None, as_columns, config=env.unwrapped.config, rewards=rewards)
    rec.flush()
    rec.disconnect()
    np.testing.assert_allclose(a.box_px, b.box_px)
    assert a.command_dps[1:, 0].min() > 0 and a.command_dps[1:, 1].max() < 0  # the commanded signs arrive
    contents = rrd_contents(tmp_path / "manual.rrd")
    assert contents["eval/list/camera/image"]["rows"] == 13
    assert "eval/columns/camera/image" not in contents  # no frames given
    assert contents["eval/columns/gimbal/pitch"]["rows"] == 13
    with pytest.raises(ValueError, match="config"):
        log_episode(rec, "eval/x", None, infos)


def test_eval_recording_has_controllers_side_by_side(tmp_path, episodes):
    eps, _ = episodes
    out = record_eval_episodes(tmp_path / "eval.rrd", eps)
    rrd_verify(out)
    contents = rrd_contents(out)
    for key, episode in eps.items():
        n = episode.trace.num_steps
        assert contents[f"eval/{key}/camera/image"]["rows"] == n
        assert contents[f"eval/{key}/reward"]["rows"] == n
        assert contents[f"eval/{key}/gimbal/yaw"]["rows"] == n
        assert contents[f"eval/{key}/ground/wind"]["rows"] == n
        assert contents[f"eval/{key}/ground/drone"]["rows"] == n
        assert contents[f"eval/{key}/ground/target_path"]["static_rows"] == 1
    assert not any(path.startswith("camera") for path in contents)  # everything under eval/<controller>


def test_blueprint_puts_each_controller_in_view():
    names = blueprint_names(episode_blueprint(["eval/pid", "eval/ddpg"]))
    assert "pid: camera" in names and "ddpg: camera" in names
    assert "ddpg: ground (north up, m)" in names


@pytest.mark.slow
def test_saved_run_episodes_view_again_with_frames(tmp_path, dataset, flight, episodes):
    eps, env = episodes
    run = tmp_path / "run"
    save_eval_episodes(run, eps, dataset=dataset, env_config=env.unwrapped.config)
    assert load_eval_episodes(run)["pid"].frames is None  # no flight given: nothing to render from
    loaded = load_eval_episodes(run, flight=flight)
    assert set(loaded) == set(eps)
    for key in eps:
        np.testing.assert_allclose(loaded[key].trace.aim_xy, eps[key].trace.aim_xy)
        # Re-rendered from the dataset exactly as the env rendered it during the rollout.
        assert len(loaded[key].frames) == len(eps[key].frames)
        diff = np.abs(loaded[key].frames[5].astype(int) - eps[key].frames[5].astype(int)).mean()
        assert diff < 1.0
    assert cli_main(["view", str(run), "--out", str(tmp_path / "run.rrd")]) == 0
    contents = rrd_contents(tmp_path / "run.rrd")
    assert contents["eval/pid/camera/image"]["rows"] == eps["pid"].trace.num_steps


def test_trace_saves_and_loads(tmp_path, episodes):
    trace = episodes[0]["pid"].trace
    back = EpisodeTrace.load(trace.save(tmp_path / "t.npz"))
    np.testing.assert_array_equal(back.box_px, trace.box_px)
    assert back.width == trace.width and back.confidence is None


# -- the command line ----------------------------------------------------------------------------------


def test_cli_view_dataset(tmp_path, dataset, capsys):
    out = tmp_path / "cli.rrd"
    assert cli_main(["view", str(dataset), "--episode", "1", "--out", str(out)]) == 0
    assert "rerun " in capsys.readouterr().out
    assert rrd_contents(out)["camera/image"]["rows"] == 24


@pytest.mark.parametrize("argv, words", [
    (["--episode", "9"], "--episode"),
    (["--jpeg-quality", "0"], "--jpeg-quality"),
])
def test_cli_view_bad_flags_exit_2(tmp_path, dataset, capsys, argv, words):
    assert cli_main(["view", str(dataset), "--out", str(tmp_path / "x.rrd"), *argv]) == 2
    assert words in capsys.readouterr().err


def test_cli_view_not_a_folder_we_know(tmp_path, capsys):
    assert cli_main(["view", str(tmp_path)]) == 2
    assert "neither a dataset" in capsys.readouterr().err
    (tmp_path / "checkpoints").mkdir()
    assert cli_main(["view", str(tmp_path)]) == 2
    assert "no saved evaluation episodes" in capsys.readouterr().err


# -- lerobot's own viewer on a flightrl dataset --------------------------------------------------------


@pytest.mark.slow
def test_lerobot_dataset_viz_opens_flightrl_datasets(tmp_path, dataset):
    """`lerobot-dataset-viz --save 1` writes an .rrd of a flightrl dataset, offline."""
    exe = Path(sys.executable).parent / "lerobot-dataset-viz"
    if not exe.exists():
        pytest.skip("lerobot-dataset-viz is not installed in this environment")
    out_dir = tmp_path / "lerobot"
    env = {"HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "RERUN_ANALYTICS": "0",
           "PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin", "HOME": str(tmp_path)}
    result = subprocess.run([str(exe), "--repo-id", "local/ds", "--root", str(dataset), "--episode-index", "0",
                             "--save", "1", "--output-dir", str(out_dir), "--num-workers", "0"],
                            capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    rrds = list(out_dir.glob("*.rrd"))
    assert len(rrds) == 1
    contents = rrd_contents(rrds[0])
    assert contents["observation.images.gimbal"]["rows"] == 30
    assert contents["action"]["rows"] == 30
    shutil.rmtree(out_dir)


# -- what `flightrl train --rerun` calls ---------------------------------------------------------------


@pytest.mark.slow
def test_log_policy_episode_on_a_trained_run(tmp_path, dataset):
    """A (tiny) DDPG run flies beside the IBVS baseline; `flightrl view RUN_DIR` shows what was saved."""
    from flightrl.train.episodes import log_policy_episode

    run = tmp_path / "run"
    assert cli_main(["train", "--dataset", str(dataset), "--out", str(run), "--steps", "200", "--num-envs", "2",
                     "--eval-every", "0", "--eval-episodes", "1", "--no-progress"]) == 0
    # Nothing saved yet: view flies one whole evaluation episode on the run's dataset.
    assert cli_main(["view", str(run), "--out", str(tmp_path / "first.rrd")]) == 0
    first = rrd_contents(tmp_path / "first.rrd")
    assert first["eval/ddpg/gimbal/yaw"]["rows"] == first["eval/ibvs/gimbal/yaw"]["rows"] > 100
    out = log_policy_episode(run, dataset, tmp_path / "train.rrd", seed=3, max_steps=25)
    contents = rrd_contents(out)
    for key in ("ddpg", "ibvs"):
        assert contents[f"eval/{key}/camera/image"]["rows"] == 26  # reset + 25 steps, rendered
        assert contents[f"eval/{key}/reward"]["rows"] == 26
    assert cli_main(["view", str(run), "--out", str(tmp_path / "again.rrd")]) == 0
    again = rrd_contents(tmp_path / "again.rrd")
    assert again["eval/ddpg/gimbal/yaw"]["rows"] == 26  # the episodes saved last, re-rendered
    assert again["eval/ddpg/camera/image"]["rows"] == 26


# -- what viz depends on -------------------------------------------------------------------------------


def test_viz_imports_neither_training_nor_dataset_loading():
    """viz draws what it is given: it never flies a controller (flightrl.train) nor opens a dataset."""
    import ast

    import flightrl.viz

    for path in Path(flightrl.viz.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                assert not name.startswith(("flightrl.train", "flightrl.dataset.load", "flightrl.cli")), (path, name)


@pytest.mark.slow
def test_cli_view_dataset_needs_neither_lerobot_nor_torch(tmp_path, dataset):
    code = f"""
import sys
from flightrl.cli import main
assert main(["view", {str(dataset)!r}, "--out", {str(tmp_path / "v.rrd")!r}]) == 0
print("HEAVY", sorted(m for m in ("lerobot", "torch", "datasets", "gymnasium") if m in sys.modules))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "HEAVY []" in done.stdout
