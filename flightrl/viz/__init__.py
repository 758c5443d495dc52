"""flightrl.viz: rerun recordings of dataset episodes and of evaluation episodes.

``trace``: EpisodeTrace, one episode as plain arrays (from a dataset or from env infos);
``log``: one small logging function per kind of thing (image, box, gimbal, errors, ground);
``blueprint``: the default layout; ``record``: whole ``.rrd`` files and the functions the
training and evaluation code call (``log_episode``, ``record_eval_episodes``,
``save_eval_episodes``, ``rollout``). Every function takes what it draws, loaded: a
``FlightData``, traces, frames. Flying a run's controller for the viewer
(``flightrl train --rerun FILE.rrd``, ``flightrl view RUN_DIR`` of a run without saved
episodes) is ``flightrl.train.episodes.log_policy_episode``.
"""

from flightrl.viz.record import (
    EvalEpisode,
    load_eval_episodes,
    log_episode,
    new_recording,
    record_dataset_episode,
    record_eval_episodes,
    rollout,
    save_eval_episodes,
)
from flightrl.viz.trace import EpisodeTrace, trace_from_flight, trace_from_infos

__all__ = ["EpisodeTrace", "EvalEpisode", "load_eval_episodes", "log_episode", "new_recording",
           "record_dataset_episode", "record_eval_episodes", "rollout", "save_eval_episodes", "trace_from_flight",
           "trace_from_infos"]
