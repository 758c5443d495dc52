"""flightrl: real drone flight recordings into a reinforcement-learning workbench for gimbal tracking.

Pipeline, folder by folder: ``ingest`` (sources → sync → detect → write) turns a flight into a
LeRobot dataset (``dataset``: schema, validate, load); ``env`` replays it as a gymnasium
environment; ``agents`` (PID, DDPG) and ``train`` learn and compare controllers; ``viz`` shows
it all in rerun; ``cli`` is the ``flightrl`` command.

``import flightrl`` registers ``flightrl/GimbalTrack-v0`` with gymnasium without importing
gymnasium (and numpy with it, 0.2-0.3 s, most of what ``flightrl --help`` may take): if gymnasium
is loaded already the env is registered at once, otherwise right after gymnasium's own import
finishes, whenever some later code imports it.
"""

import sys

__version__ = "0.1.0"

ENV_ID = "flightrl/GimbalTrack-v0"


def _register_envs() -> None:
    """Register the replay environment with gymnasium (the env classes load on first make)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="flightrl.env.gimbal_env:GimbalTrackEnv",
            vector_entry_point="flightrl.env.vector_env:GimbalTrackVectorEnv",
        )


class _RegisterAfterGymnasium:
    """A one-shot ``sys.meta_path`` finder: lets gymnasium import as usual, then calls ``_register_envs``.

    It finds gymnasium's real spec with the other finders and wraps its loader's ``exec_module``;
    once gymnasium is executed the original loader is put back and the finder is gone.
    """

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        import importlib.util

        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _RegisteringLoader(spec.loader)
        return spec


class _RegisteringLoader:
    def __init__(self, loader):
        self.loader = loader

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module) -> None:
        module.__spec__.loader = module.__loader__ = self.loader
        self.loader.exec_module(module)
        _register_envs()

    def __getattr__(self, name):
        return getattr(self.loader, name)


if "gymnasium" in sys.modules:
    _register_envs()
elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterAfterGymnasium())
