"""flightrl: real drone flight recordings into a reinforcement-learning workbench for gimbal tracking.

Pipeline, folder by folder: ``ingest`` (sources → sync → detect → write) turns a flight into a
LeRobot dataset (``dataset``: schema, validate, load); ``env`` replays it as a gymnasium
environment; ``agents`` (PID, DDPG) and ``train`` learn and compare controllers; ``viz`` shows
it all in rerun; ``cli`` is the ``flightrl`` command.
"""

__version__ = "0.1.0"

ENV_ID = "flightrl/GimbalTrack-v0"


def _register_envs() -> None:
    """Register the replay environment with gymnasium (cheap: the class loads on first make)."""
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="flightrl.env.gimbal_env:GimbalTrackEnv",
            vector_entry_point="flightrl.env.vector_env:GimbalTrackVectorEnv",
        )


_register_envs()
