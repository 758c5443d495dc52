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
