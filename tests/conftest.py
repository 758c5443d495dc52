"""Shared test fixtures: where the real flight data lives, and small helpers."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FLIGHTRL_SHARED_DATA", REPO.parent / "shared" / "data"))


def shared_file(relative: str) -> Path:
    """A file under ../shared/data, or skip the test with the reason."""
    path = SHARED_DATA / relative
    if not path.exists():
        pytest.skip(f"real flight data not found at {path} (set FLIGHTRL_SHARED_DATA to its folder)")
    return path


@pytest.fixture
def shared_data():
    return shared_file


@pytest.fixture(scope="session")
def env_dataset_dir(tmp_path_factory):
    """One small real dataset for all env test modules of the session (writing one takes seconds)."""
    from tests.factory import make_dataset

    root = tmp_path_factory.getbasetemp() / "env_dataset"
    make_dataset(root, episodes=(40,), width=96, height=64, fps=10)
    return root


@pytest.fixture(scope="module")
def env_flight(env_dataset_dir):
    """That dataset loaded (`FlightData`), once per test module."""
    from flightrl.dataset.load import load_flight

    return load_flight(env_dataset_dir)
