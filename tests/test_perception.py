"""Perception in the loop (`flightrl eval --perception`): the controller flies on what a detector finds in
the rendered camera view; the world and the metrics stay the env's."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flightrl.cli import main
from flightrl.env import camera
from flightrl.env.config import EnvConfig
from flightrl.env.gimbal_env import GimbalTrackEnv
from flightrl.env.vector_env import GimbalTrackVectorEnv
from flightrl.ingest.detect import make_detector
from flightrl.ingest.records import Box
from flightrl.train import controllers as ctl
from flightrl.train import evaluate as ev
from flightrl.train.perception import BOX_COLUMNS, VISIBLE_COLUMN, Perception

FEATURES = [*BOX_COLUMNS, VISIBLE_COLUMN]  # err_x, err_y, box_w, box_h, visible


class Recorded(Perception):
    """Perception that keeps, per step, the env's observation and the perceived one (T, N, 11)."""

    def reset(self, mask=None):
        if mask is None:
            self.env_obs, self.perceived = [], []
        super().reset(mask)

    def observe(self, envs, obs):
        out = super().observe(envs, obs)
        self.env_obs.append(np.array(obs))
        self.perceived.append(out)
        return out


class TruthDetector:
    """Perfect information: the true projected target of each env's frame (its pose from ``render_state``),
    the footprint's corners projected here with ``camera.project``, independently of the env's inline maths.
    ``blind`` maps an env to the steps on which it sees nothing."""

    name = "truth"
    settings: dict = {}

    def __init__(self, blind: dict[int, range] | None = None):
        self.envs: GimbalTrackVectorEnv | None = None
        self.blind, self.calls = blind or {}, 0

    def detect(self, images):
        out = []
        for i, image in enumerate(images):
            s = self.envs.render_state(i)
            h, w = image.shape[:2]
            f = camera.focal_px(w, self.envs.config.hfov_deg)
            half = s.target_size_m / 2
            x, y = s.target_xy
            points = np.array([[x, y, 0], [x - half, y - half, 0], [x + half, y - half, 0], [x + half, y + half, 0],
                               [x - half, y + half, 0]])
            u, v, front = camera.project(points, s.cam_pos, s.yaw_deg, s.pitch_deg, f, w, h)
            seen = front.all() and 0 <= u[0] < w and 0 <= v[0] < h and self.calls not in self.blind.get(i, ())
            out.append([Box(u[0], v[0], np.ptp(u[1:]), np.ptp(v[1:]), 0.9, "pad")] if seen else [])
        self.calls += 1
        return out


class TruthPerception(Recorded):
    """Recorded perception whose truth detector reads the rollout's own envs."""

    def observe(self, envs, obs):
        self.detector.envs = envs
        return super().observe(envs, obs)


def truth_rollout(flight, blind=None, *, episodes=3, steps=25):
    """A rollout with the truth detector on noise-free emulated detection: (env obs, perceived obs), (T, N, 11)."""
    cfg = ev.eval_env_config(flight, EnvConfig(), wind="continuous", path="random", episode_steps=steps,
                             detection_noise=False)
    perception = TruthPerception(TruthDetector(blind), flight, cfg)
    ev.rollout(flight, cfg, ctl.make_controller("ibvs", cfg, episodes), episodes=episodes, seed=3,
               perception=perception)
    return np.array(perception.env_obs), np.array(perception.perceived)


def test_vector_render_state_is_the_single_envs(env_flight):
    """Env i of the vector env renders the frame a single env seeded s + i renders, step for step."""
    cfg = EnvConfig(path="random", wind="mixed", episode_steps=10)
    envs = GimbalTrackVectorEnv(2, env_flight, config=cfg)
    singles = [GimbalTrackEnv(env_flight, config=cfg) for _ in range(2)]
    envs.reset(seed=4)
    for i, env in enumerate(singles):
        env.reset(seed=4 + i)
    for _ in range(4):
        for i, env in enumerate(singles):
            a, b = envs.render_state(i), env.render_state()
            assert np.allclose(a.cam_pos, b.cam_pos) and np.allclose(a.target_xy, b.target_xy)
            assert (a.yaw_deg, a.pitch_deg, a.target_size_m) == pytest.approx((b.yaw_deg, b.pitch_deg, b.target_size_m))
        action = np.array([[0.3, -0.2], [-0.5, 0.1]])
        envs.step(action)
        for i, env in enumerate(singles):
            env.step(action[i])


def test_perfect_detector_perceives_the_envs_noise_free_box_features(env_flight):
    env_obs, perceived = truth_rollout(env_flight)
    assert env_obs[..., VISIBLE_COLUMN].mean() > 0.5  # the target was in view for most of it
    np.testing.assert_allclose(perceived[..., FEATURES], env_obs[..., FEATURES], atol=1e-5)
    rest = [c for c in range(env_obs.shape[-1]) if c not in FEATURES]
    assert np.array_equal(perceived[..., rest], env_obs[..., rest])  # the rest is the env's


def test_lost_target_holds_the_last_perceived_features(env_flight):
    """Blind for env 0 on steps 5-9, env 1 on steps 0-2: visible 0, box features held (0 before the first
    sight), then the tracker takes the target up again."""
    env_obs, perceived = truth_rollout(env_flight, blind={0: range(5, 10), 1: range(0, 3)})
    assert env_obs[:12, :2, VISIBLE_COLUMN].all()  # the env saw the target throughout those steps
    assert not perceived[5:10, 0, VISIBLE_COLUMN].any()
    assert np.array_equal(perceived[5:10, 0, BOX_COLUMNS], np.repeat(perceived[4:5, 0, BOX_COLUMNS], 5, axis=0))
    assert not np.allclose(env_obs[9, 0, BOX_COLUMNS], env_obs[4, 0, BOX_COLUMNS])  # the truth did move
    assert not perceived[0:3, 1, VISIBLE_COLUMN].any() and not perceived[0:3, 1, BOX_COLUMNS].any()
    np.testing.assert_allclose(perceived[10:, 0, FEATURES], env_obs[10:, 0, FEATURES], atol=1e-5)
    np.testing.assert_allclose(perceived[3:, 1, FEATURES], env_obs[3:, 1, FEATURES], atol=1e-5)
    np.testing.assert_allclose(perceived[:, 2, FEATURES], env_obs[:, 2, FEATURES], atol=1e-5)  # never blind


@pytest.fixture(scope="module")
def sample_dataset(tmp_path_factory):
    """The embedded sample flight (a short one), ingested with its logged boxes: a real pad the pad detector finds."""
    from flightrl.ingest.pipeline import ingest
    from flightrl.sample_flight import sample_flight_path

    tmp = tmp_path_factory.mktemp("perception")
    bag = sample_flight_path(tmp / "cache", seconds=4, fps=10)
    ingest(bag, tmp / "dataset", detector="log", progress=False)
    return tmp / "dataset"


@pytest.mark.slow
def test_pad_detector_in_the_loop_sees_the_rendered_pad_where_the_env_puts_it(sample_dataset):
    from flightrl.dataset.load import load_flight

    flight = load_flight(sample_dataset)
    cfg = ev.eval_env_config(flight, EnvConfig(), wind="continuous", path="random", episode_steps=30,
                             detection_noise=False)
    perception = Recorded(make_detector("pad", pad_every_frame=True), flight, cfg)
    ev.rollout(flight, cfg, ctl.make_controller("ibvs", cfg, 3), episodes=3, seed=0, perception=perception)
    env_obs, perceived = np.array(perception.env_obs), np.array(perception.perceived)
    in_view = env_obs[..., VISIBLE_COLUMN] > 0
    seen = perceived[..., VISIBLE_COLUMN] > 0
    assert in_view.mean() > 0.9 and seen[in_view].mean() > 0.9, f"pad found in {seen[in_view].mean():.0%} of frames"
    both = in_view & seen
    error = np.abs(perceived[..., BOX_COLUMNS[:2]] - env_obs[..., BOX_COLUMNS[:2]])[both]
    assert np.percentile(error, 95) < 0.02  # the centre within 1 % of the image
    assert perception.timings()["frames"] == 3 * 31


@pytest.mark.slow
def test_cli_eval_with_pad_perception_reports_both_on_the_same_seeds(sample_dataset, tmp_path, capsys):
    out = tmp_path / "perc.json"
    assert main(["eval", "--controller", "ibvs", "--perception", "pad", "--dataset", str(sample_dataset),
                 "--episodes", "2", "--episode-steps", "12", "--seed", "7", "--json", str(out), "--no-progress"]) == 0
    rows = json.loads(out.read_text())
    assert [r["detection"] for r in rows] == ["emulated", "perception: pad"]
    emulated, perceived = rows
    for key in ("controller", "wind", "path", "seed", "episodes", "steps"):
        assert emulated[key] == perceived[key]
    assert perceived["perception_frames"] == 2 * 13 and perceived["perception_fps"] > 0
    assert "perception_fps" not in emulated
    printed = capsys.readouterr().out
    assert "ibvs  [perception: pad]" in printed and "ibvs  [emulated]" in printed and "frames/s" in printed


def test_cli_yolo_perception_without_weights_is_a_one_line_error(env_dataset_dir, capsys):
    assert main(["eval", "--controller", "ibvs", "--perception", "yolo", "--dataset", str(env_dataset_dir)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--weights" in err
