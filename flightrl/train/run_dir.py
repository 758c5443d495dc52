"""The run folder ``flightrl train --out RUN_DIR`` writes: every file name of a run, in one place.

::

    RUN_DIR/config.json                           the whole TrainConfig (`flightrl.train.config`)
            metrics.csv                           one row per log point and per validation
            tensorboard/                          the same scalars, when TensorBoard is installed
            pid.json                              a PID run's tuned gains (``--controller pid``)
            checkpoints/step-<n>/model.safetensors   networks, optimizer moments, torch RNG states
                                 state.json          configs, counters, RNG states, shapes
                                 buffer-<name>.npz   each replay buffer (with its sampling RNG)
            checkpoints/latest                    "step-<n>": the newest complete checkpoint
            best/model.safetensors, state.json    the agent of the lowest validation error so far
            eval/episodes/<controller>.npz, index.json   evaluation episodes ``flightrl view RUN_DIR`` shows

How each is written lives beside its writer (`flightrl.train.checkpoint` for checkpoints and
``best/``, `flightrl.train.train` for metrics); this module only names them and reads the config.
Light (no torch): the CLI and the viewer import it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flightrl.errors import CheckpointError

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
TENSORBOARD_DIR = "tensorboard"
PID_FILE = "pid.json"
CHECKPOINTS_DIR = "checkpoints"
LATEST_FILE = "latest"
BEST_DIR = "best"
MODEL_FILE = "model.safetensors"
STATE_FILE = "state.json"
EPISODES_DIR = Path("eval") / "episodes"
EPISODES_INDEX = "index.json"
POLICY_CHOICES = (BEST_DIR, LATEST_FILE)
"""which saved policy eval, export and view take: best/ (the default) or the latest checkpoint"""


def config_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / CONFIG_FILE


def metrics_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / METRICS_FILE


def pid_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / PID_FILE


def checkpoints_dir(run_dir: str | Path) -> Path:
    return Path(run_dir) / CHECKPOINTS_DIR


def best_dir(run_dir: str | Path) -> Path:
    return Path(run_dir) / BEST_DIR


def episodes_dir(run_dir: str | Path) -> Path:
    return Path(run_dir) / EPISODES_DIR


def buffer_file(name: str) -> str:
    """The file of replay buffer ``name`` inside a checkpoint folder."""
    return f"buffer-{name}.npz"


def is_run(path: str | Path) -> bool:
    """Does ``path`` look like a run folder (a config, checkpoints or saved evaluation episodes)?"""
    path = Path(path)
    return config_path(path).is_file() or checkpoints_dir(path).is_dir() or episodes_dir(path).is_dir()


def read_config(run_dir: str | Path) -> dict[str, Any]:
    """RUN_DIR/config.json as a dict, in this version's layout (a version-1 config is upgraded).

    CheckpointError when the folder or the file is missing or the file is not JSON.
    """
    from flightrl.train.config import upgrade

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError("run folder not found", where=run_dir, fix="pass the --out folder of `flightrl train`")
    path = config_path(run_dir)
    if not path.is_file():
        raise CheckpointError("no config.json in this folder, so it is not a `flightrl train` run", where=run_dir,
                              fix="pass the --out folder of `flightrl train`")
    try:
        data = json.loads(path.read_text())
    except ValueError as err:
        raise CheckpointError(f"config.json is not valid JSON: {err}", where=path, fix="train the run again") from err
    return upgrade(data)


def latest_checkpoint(run_dir: str | Path) -> Path:
    """The folder ``checkpoints/latest`` names; CheckpointError when the run folder or checkpoint is missing."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError("run folder not found", where=run_dir,
                              fix="pass the --out folder of a `flightrl train` run")
    pointer = checkpoints_dir(run_dir) / LATEST_FILE
    if not pointer.is_file():
        raise CheckpointError("no checkpoint in this run folder", where=run_dir,
                              fix="train first (`flightrl train ... --out RUN_DIR`), or pick another folder")
    path = checkpoints_dir(run_dir) / pointer.read_text().strip()
    if not (path / STATE_FILE).is_file() or not (path / MODEL_FILE).is_file():
        raise CheckpointError("the latest checkpoint is incomplete or was deleted", where=path,
                              fix="delete checkpoints/latest to start over, or restore the folder")
    return path


def complete_best(run_dir: str | Path) -> Path | None:
    """best/, or best.old/ when a crash came between its two renames (`save_policy`); None when neither exists."""
    for path in (best_dir(run_dir), Path(run_dir) / f"{BEST_DIR}.old"):
        if path.exists():
            return path
    return None


def policy_folder(run_dir: str | Path, which: str = BEST_DIR) -> tuple[Path, str]:
    """The folder of the saved policy ``which`` names and what it is: best/ ("best"), or the latest checkpoint
    ("latest"), which ``best`` falls back to for a run without best/ (older runs, one killed before its first
    validation)."""
    if which not in POLICY_CHOICES:
        raise CheckpointError(f"unknown checkpoint {which!r}", where="--checkpoint",
                              fix=f"choose one of: {', '.join(POLICY_CHOICES)}")
    path = complete_best(run_dir) if which == BEST_DIR else None
    return (path, BEST_DIR) if path is not None else (latest_checkpoint(run_dir), LATEST_FILE)
