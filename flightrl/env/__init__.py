"""flightrl.env: the replay environment for camera-gimbal target tracking (conventions: docs/DESIGN.md).

Pure, batched numpy models, one job each: ``camera`` (pinhole over a ground plane) and
``geometry`` (the same in component form), ``gimbal``, ``wind``, ``target``, ``detection``,
``rewards``, ``metrics``, ``observation``; ``sim`` composes them into one step; the gymnasium
shells are ``gimbal_env.GimbalTrackEnv`` and ``vector_env.GimbalTrackVectorEnv``;
``transitions.transitions_from_dataset`` turns recorded flights into RL transitions.
Heavy modules load on first use, so ``import flightrl.env`` stays cheap.
"""

from flightrl.env.config import EnvConfig, make_config
from flightrl.env.observation import OBS_NAMES, observation
from flightrl.env.rewards import REWARD_MODES, reward
from flightrl.env.target import PATHS
from flightrl.env.wind import WIND_MODES

__all__ = ["EnvConfig", "make_config", "OBS_NAMES", "observation", "REWARD_MODES", "reward", "PATHS", "WIND_MODES"]
