"""flightrl.fileio: a file appears complete or not at all, and no temporary file stays behind."""

from __future__ import annotations

import json
import os

import pytest

from flightrl.fileio import atomic_open, atomic_path, write_json_atomic, write_text_atomic


def test_json_is_written_and_replaces_the_old_file(tmp_path):
    path = tmp_path / "config.json"
    path.write_text("old")
    assert write_json_atomic(path, {"a": [1, 2], "b": "ü"}) == path
    assert json.loads(path.read_text()) == {"a": [1, 2], "b": "ü"}
    assert path.read_text() == json.dumps({"a": [1, 2], "b": "ü"}, indent=1)
    assert os.listdir(tmp_path) == ["config.json"]


def test_a_failing_serialisation_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "config.json"
    write_json_atomic(path, {"kept": True})
    with pytest.raises(TypeError):
        write_json_atomic(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"kept": True}
    assert os.listdir(tmp_path) == ["config.json"]


def test_a_writer_failing_halfway_leaves_nothing_new(tmp_path):
    path = tmp_path / "model.bin"
    with pytest.raises(RuntimeError), atomic_open(path, "wb") as f:
        f.write(b"half a model")
        raise RuntimeError("disk full")
    assert os.listdir(tmp_path) == []
    with pytest.raises(KeyboardInterrupt), atomic_path(path) as tmp:
        tmp.write_bytes(b"partial")
        raise KeyboardInterrupt
    assert os.listdir(tmp_path) == []


def test_the_temporary_is_unique_beside_the_target_and_gets_the_usual_permissions(tmp_path):
    path = tmp_path / "out.txt"
    with atomic_path(path) as first, atomic_path(path) as second:
        assert first != second and first.parent == second.parent == tmp_path
        assert not path.exists()  # nothing at the target until the block ends
        second.write_text("second")
        first.write_text("first")
    assert path.read_text() == "first"  # the last to finish wins, each one whole
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    assert write_text_atomic(path, "text") == path and path.read_text() == "text"
    assert os.listdir(tmp_path) == ["out.txt"]


def test_atomic_open_refuses_modes_that_read_or_append(tmp_path):
    with pytest.raises(ValueError), atomic_open(tmp_path / "x", "a"):
        pass
