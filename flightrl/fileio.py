"""Files that appear complete or not at all: write beside the target, then ``os.replace``.

Every writer here fills a temporary file in the target's own folder (a unique name, so two
writers of one path never share it; the same folder, so the rename stays on one file system and
is atomic), flushes and fsyncs it, and only then moves it over the target. A failure on the way
(a value JSON cannot hold, a full disk, an interrupt) removes the temporary file and leaves
whatever was at the target before untouched::

    write_json_atomic(run_dir / "config.json", cfg.to_dict())
    with atomic_path(out / "actor.onnx") as tmp:   # for writers that want a path of their own
        torch.onnx.export(actor, args, str(tmp))

Output folders (a dataset, a run, a reproduction) are claimed with `OutLock` (one writer per
``--out``, released by the kernel when its process dies), checked with `check_out_path`, built
in a hidden ``.NAME.partial-*`` folder beside them (`partial_path`, names cut to fit NAME_MAX)
and moved in with `move_folder_into_place`; `remove_stale` clears what a killed writer left.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import hashlib
import json
import os
import re
import shutil
import sys
import time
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


# ---- output folders: one writer at a time, hidden names that fit, no litter -----------------------

NAME_MAX = 255
"""Longest file name (bytes) Linux file systems take; a hidden name beside ``--out`` must fit too."""
_TAG_ROOM = 24
"""Bytes kept free in a hidden name for its tag (``partial-0123abcd``, ``lock``)."""
_PARTIAL = re.compile(r"partial-[0-9a-f]{8}")
_OLD = re.compile(r"old-[0-9a-f]{8}")


def hidden_prefix(path: str | os.PathLike) -> str:
    """``.NAME.``: how the hidden files and folders beside ``path`` begin, short enough for NAME_MAX.

    A name too long to carry a tag (a legal 250-byte ``--out``) is cut and given an 8-digit hash
    of the whole name, so two long names that share their first 220 bytes still differ here.
    """
    name = Path(path).name
    room = NAME_MAX - 2 - _TAG_ROOM
    if len(name.encode("utf-8", "surrogateescape")) <= room:
        return f".{name}."
    digest = hashlib.sha256(name.encode("utf-8", "surrogateescape")).hexdigest()[:8]
    cut = name
    while len(cut.encode("utf-8", "surrogateescape")) > room - 9:
        cut = cut[:-1]
    return f".{cut}~{digest}."


def partial_path(path: str | os.PathLike) -> Path:
    """A fresh hidden folder name beside ``path`` to build it in (``.NAME.partial-<8 hex>``)."""
    path = Path(path)
    return path.parent / f"{hidden_prefix(path)}partial-{uuid.uuid4().hex[:8]}"


def old_path(path: str | os.PathLike) -> Path:
    """A fresh hidden name beside ``path`` for the content it replaces (``.NAME.old-<8 hex>``)."""
    path = Path(path)
    return path.parent / f"{hidden_prefix(path)}old-{uuid.uuid4().hex[:8]}"


def _hidden_beside(path: Path, tag: re.Pattern) -> list[Path]:
    prefix = hidden_prefix(path)
    try:
        names = os.listdir(path.parent)
    except OSError:
        return []
    return sorted(path.parent / n for n in names if n.startswith(prefix) and tag.fullmatch(n[len(prefix):]))


def remove_stale(path: str | os.PathLike, *, say: bool = True) -> list[str]:
    """Clear what killed writers of ``path`` left beside it; call it holding ``path``'s `OutLock`.

    Hidden ``.NAME.partial-*`` folders are made only by the lock's holder, so while the caller
    holds it every one of them is a dead process's. A ``.NAME.old-*`` folder is what a replace
    moved aside: when ``path`` itself is missing (a crash between the two renames of the fallback
    in `move_folder_into_place`) the newest is moved back, else it is removed. Returns what was
    done, one phrase per folder; with ``say`` it is also printed on stderr as one note.
    """
    path = Path(path)
    done = []
    olds = _hidden_beside(path, _OLD)
    if olds and not os.path.lexists(path):
        newest = max(olds, key=lambda p: p.stat().st_mtime)
        os.rename(newest, path)
        olds.remove(newest)
        done.append(f"restored {path.name} from {newest.name}")
    for stale in _hidden_beside(path, _PARTIAL) + olds:
        shutil.rmtree(stale, ignore_errors=True)
        if not os.path.lexists(stale):
            done.append(f"removed {stale.name}")
    if done and say:
        print(f"note: {path.parent}: {'; '.join(done)} (left by a writer of {path.name} that was killed)",
              file=sys.stderr)
    return done


_libc = None


def _renameat2(src: Path, dst: Path, flags: int) -> bool:
    """Linux ``renameat2``; False where the system or file system lacks it (the caller falls back)."""
    global _libc
    if not sys.platform.startswith("linux"):
        return False
    if _libc is None:
        import ctypes

        _libc = ctypes.CDLL(None, use_errno=True)
    func = getattr(_libc, "renameat2", None)
    if func is None:
        return False
    at_fdcwd = -100
    if func(at_fdcwd, os.fsencode(src), at_fdcwd, os.fsencode(dst), flags) == 0:
        return True
    import ctypes

    errno_ = ctypes.get_errno()
    if errno_ in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(errno_, os.strerror(errno_), str(dst))


RENAME_NOREPLACE, RENAME_EXCHANGE = 1, 2


def move_folder_into_place(tmp: str | os.PathLike, path: str | os.PathLike, *, replace: bool) -> None:
    """Move the complete folder ``tmp`` to ``path`` in one step; ``path`` must not exist unless ``replace``.

    Without ``replace``, an existing ``path`` (even an empty folder, which a plain rename would
    silently take over) raises FileExistsError. With it, the two are swapped in one atomic
    exchange and the old content, now at ``tmp``, is deleted; where the system cannot exchange,
    the old folder steps aside as ``.NAME.old-*`` first (`remove_stale` restores it after a crash
    between the two renames).
    """
    tmp, path = Path(tmp), Path(path)
    if not os.path.lexists(path):
        if not _renameat2(tmp, path, RENAME_NOREPLACE):
            if os.path.lexists(path):
                raise FileExistsError(errno.EEXIST, "exists", str(path))
            os.rename(tmp, path)
        return
    if not replace:
        raise FileExistsError(errno.EEXIST, "exists", str(path))
    if _renameat2(tmp, path, RENAME_EXCHANGE):
        shutil.rmtree(tmp, ignore_errors=True)  # the old content
        return
    old = old_path(path)
    os.rename(path, old)
    os.rename(tmp, path)
    shutil.rmtree(old, ignore_errors=True)


class OutLock:
    """An exclusive claim on an output path (``--out``) for as long as one process writes it.

    The lock is ``flock`` on the hidden file ``.NAME.lock`` beside ``path``: the kernel drops it
    when its process ends, however it ends, so a ``kill -9`` never leaves a stale blocker; the
    file itself is removed on release, and one left by a killed process is simply taken over.
    A second writer gets a ``FlightrlError`` at once (exit 2), naming the holder's pid. Taking the
    lock also proves the parent folder writable before any work is done::

        with OutLock(out):
            ...  # check, build beside, move into place
    """

    def __init__(self, path: str | os.PathLike, *, flag: str = "--out", wait: float = 0.0):
        self.path = Path(path)
        self.flag = flag
        self.wait = wait
        """seconds to wait for a busy lock before giving up (0: fail at once)"""
        self.lock_path = self.path.parent / f"{hidden_prefix(self.path)}lock"
        self.fd: int | None = None

    def _open(self) -> int:
        from flightrl.errors import FlightrlError

        try:
            return os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as err:
            raise FlightrlError(f"cannot write in {self.path.parent} ({err.strerror})", where=self.path,
                                fix=f"choose a {self.flag} in a folder you can write to") from err

    def _holder(self, fd: int) -> str:
        try:
            pid = os.pread(fd, 32, 0).decode().strip()
        except (OSError, UnicodeDecodeError):
            pid = ""
        return f" (pid {pid})" if pid.isdigit() else ""

    def acquire(self) -> OutLock:
        from flightrl.errors import FlightrlError

        deadline = time.monotonic() + self.wait
        while True:
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = self._holder(fd)
                os.close(fd)
                if time.monotonic() < deadline:
                    time.sleep(0.2)
                    continue
                raise FlightrlError(f"another flightrl process{holder} is writing it now", where=self.path,
                                    fix=f"wait until it has finished, or choose another {self.flag}") from None
            # The file locked must still be the one at the path: a releasing holder unlinks it.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.lock_path))
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, str(os.getpid()).encode(), 0)
                self.fd = fd
                return self
            os.close(fd)

    def release(self) -> None:
        if self.fd is None:
            return
        self.lock_path.unlink(missing_ok=True)  # while still holding it: see acquire
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> OutLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def holding_out_lock(func):
    """Decorate ``func(cfg, ...)`` to run holding ``cfg.out``'s `OutLock` (``cfg.out`` checked with
    `check_out_path` first): a second process writing the same ``--out`` fails at once, exit 2."""

    @functools.wraps(func)
    def wrapper(cfg, *args, **kwargs):
        with OutLock(check_out_path(cfg.out)):
            return func(cfg, *args, **kwargs)

    return wrapper


def check_out_path(path: str | os.PathLike, *, flag: str = "--out") -> Path:
    """Refuse an output path that cannot be made, in one line each, before any work; returns it resolved.

    A name longer than NAME_MAX, a parent that is a file (``afile/ds``), a parent that cannot be
    created: each is a ``FlightrlError``. The parent folders are created here.
    """
    from flightrl.errors import FlightrlError

    path = Path(path).resolve()
    if len(path.name.encode("utf-8", "surrogateescape")) > NAME_MAX:
        raise FlightrlError(f"the folder name is {len(path.name.encode())} bytes long; file systems take "
                            f"at most {NAME_MAX}", where=f"{flag} {path.name[:40]}…", fix="choose a shorter name")
    for parent in reversed(path.parents):
        if os.path.lexists(parent) and not parent.is_dir():
            raise FlightrlError(f"{parent} is a file, not a folder", where=path,
                                fix=f"choose a {flag} whose parent folders are folders")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FlightrlError(f"cannot create {path.parent} ({err.strerror})", where=path,
                            fix=f"choose a {flag} in a folder you can write to") from err
    return path
