"""Files that appear complete or not at all: write beside the target, then ``os.replace``.

Every writer here fills a temporary file in the target's own folder (a unique name, so two
writers of one path never share it; the same folder, so the rename stays on one file system and
is atomic), flushes and fsyncs it, and only then moves it over the target. A failure on the way
(a value JSON cannot hold, a full disk, an interrupt) removes the temporary file and leaves
whatever was at the target before untouched::

    write_json_atomic(run_dir / "config.json", cfg.to_dict())
    with atomic_path(out / "actor.onnx") as tmp:   # for writers that want a path of their own
        torch.onnx.export(actor, args, str(tmp))
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A fresh temporary path beside ``path`` to write to; moved onto ``path`` when the block ends.

    The file at the temporary path is fsynced before the move. When the block raises, the
    temporary file is removed and ``path`` is left as it was. The parent folder must exist.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    # O_EXCL: the name is this writer's alone; 0o666 less the umask, as open() would make the file
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        with open(tmp, "rb+") as f:  # what the writer wrote, on disk before the rename
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", **open_kwargs: Any) -> Iterator[IO]:
    """``open(path, mode)`` that writes a temporary file, moved onto ``path`` only on success."""
    if not mode.startswith("w"):
        raise ValueError(f"atomic_open writes a new file; mode {mode!r} does not")
    with atomic_path(path) as tmp, open(tmp, mode, **open_kwargs) as f:
        yield f
        f.flush()


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)
    return Path(path)


def write_json_atomic(path: str | os.PathLike, data: Any, indent: int | None = 1,
                      **dumps_kwargs: Any) -> Path:
    """Write ``data`` as JSON to ``path`` atomically; returns ``path``.

    The text is made before anything is written, so a value JSON cannot hold raises with no
    file touched. ``dumps_kwargs`` go to ``json.dumps`` (``sort_keys``, ``default``, ...).
    """
    return write_text_atomic(path, json.dumps(data, indent=indent, **dumps_kwargs))
