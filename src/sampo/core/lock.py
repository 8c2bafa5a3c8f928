"""One writer per directory: an exclusive lock on a run or dataset directory.

Every sampo entry point that writes a run or dataset directory (``collect_pusht``,
``train_tokenizer``, ``encode_dataset``, ``train_world_model``, ``evaluate``, ``quickstart``)
holds ``DIR/.lock`` while it works::

    with run_lock(out, what="sampo train"):
        ...

The lock is ``fcntl.flock`` on ``DIR/.lock``, which holds the holder's PID, command and start
time. A second writer fails at once with :class:`DirectoryLockedError`, a one-line message
naming the holder's PID. The kernel drops the lock when its process ends, however it ends, so a
lock file left by a crashed run is stale: the next writer takes it over (with a warning naming the
dead PID). On a normal exit the lock file is removed, and so is a directory that the lock created
and nothing else filled. The lock is re-entrant within a process (``quickstart`` holds its
directory while its stages lock theirs); under a distributed launch (``RANK`` set) only global
rank 0 takes it, since only rank 0 writes.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import inspect
import json
import os
import socket
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

LOCK_FILE = ".lock"

F = TypeVar("F", bound=Callable[..., Any])

# realpath of a directory this process holds -> [fd, depth]
_held: dict[str, list[int]] = {}


class DirectoryLockedError(RuntimeError):
    """Another process is writing the directory; the message names its PID."""


def _main_process() -> bool:
    return int(os.environ.get("RANK", "0") or 0) == 0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _read_holder(fd: int) -> dict[str, Any]:
    try:
        raw = os.pread(fd, 4096, 0)
        info = json.loads(raw.decode("utf-8")) if raw.strip() else {}
    except (OSError, ValueError):
        return {"pid": None}
    return info if isinstance(info, dict) else {"pid": None}


def _describe(info: dict[str, Any]) -> str:
    pid = info.get("pid")
    what = info.get("what") or "another process"
    since = info.get("started")
    when = time.strftime(" since %Y-%m-%d %H:%M:%S", time.localtime(since)) if since else ""
    host = info.get("host")
    where = f" on {host}" if host and host != socket.gethostname() else ""
    return f"{what} (PID {pid}{where}{when})"


def _write_holder(fd: int, what: str) -> None:
    info = {
        "pid": os.getpid(),
        "what": what,
        "command": " ".join(sys.argv),
        "host": socket.gethostname(),
        "started": round(time.time(), 1),
    }
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode("utf-8"), 0)


def _flock_unsupported(exc: OSError) -> bool:
    return exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL)


def _acquire(directory: Path, what: str) -> int:
    """Lock ``directory/.lock``; returns its descriptor. Raises DirectoryLockedError if held."""
    path = directory / LOCK_FILE
    for _ in range(20):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise DirectoryLockedError(
                f"{directory}: in use by {_describe(holder)}; wait for it to finish, stop it, "
                "or choose another directory"
            ) from None
        except OSError as exc:
            if not _flock_unsupported(exc):
                os.close(fd)
                raise
            # a file system without flock: fall back to the PID the lock file names
            holder = _read_holder(fd)
            pid = holder.get("pid")
            same_host = holder.get("host") in (None, socket.gethostname())
            if isinstance(pid, int) and pid != os.getpid() and (not same_host or _pid_alive(pid)):
                os.close(fd)
                raise DirectoryLockedError(
                    f"{directory}: in use by {_describe(holder)} (no flock on this file "
                    "system; delete the .lock file if that process is gone)"
                ) from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # its holder removed it while releasing: lock the new one
            os.close(fd)
            continue
        stale = _read_holder(fd)
        if stale.get("pid") not in (None, os.getpid()):
            warnings.warn(
                f"{directory}: took over the stale lock of {_describe(stale)}, which ended "
                "without releasing it (a crash?)",
                RuntimeWarning,
                stacklevel=4,
            )
        _write_holder(fd, what)
        return fd
    raise DirectoryLockedError(f"{path}: could not be locked (it keeps being replaced)")


def _release(directory: Path, fd: int, created: bool) -> None:
    try:
        os.unlink(directory / LOCK_FILE)  # before unlocking: see the inode check in _acquire
    except FileNotFoundError:
        pass
    finally:
        os.close(fd)  # drops the flock
    if created:
        with contextlib.suppress(OSError):
            directory.rmdir()  # only if nothing but the lock was ever put there


def prepare_dir(directory: str | Path) -> Path:
    """``directory`` as a Path, refused with a one-line error when it names a file."""
    path = Path(directory)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{path}: exists and is not a directory")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise NotADirectoryError(f"{parent}: exists and is not a directory (in {path})")
    return path


@contextmanager
def run_lock(
    directory: str | Path, what: str = "sampo", enabled: bool | None = None
) -> Iterator[Path]:
    """Hold the exclusive lock of ``directory`` (created if missing) for the ``with`` block.

    ``what`` names the holder in the error another writer gets. ``enabled=None``: lock on the
    main process of a distributed launch only. Raises :class:`DirectoryLockedError` when another
    process holds it, :class:`NotADirectoryError` when ``directory`` is a file.
    """
    path = prepare_dir(directory)
    if enabled is None:
        enabled = _main_process()
    if not enabled:
        yield path
        return
    created = not path.exists()
    path.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(path)
    if key in _held:
        _held[key][1] += 1
        try:
            yield path
        finally:
            _held[key][1] -= 1
        return
    fd = _acquire(path, what)
    _held[key] = [fd, 1]
    try:
        yield path
    finally:
        del _held[key]
        _release(path, fd, created)


def locks_dir(
    param: str, what: str, check: Callable[[Path], None] | None = None
) -> Callable[[F], F]:
    """Decorator: run the function under :func:`run_lock` of its argument ``param`` (skipped
    when that argument is None); ``check(dir)`` runs first, under the lock."""

    def wrap(fn: F) -> F:
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def inner(*args: Any, **kwargs: Any) -> Any:
            bound = sig.bind(*args, **kwargs)
            bound.apply_defaults()  # e.g. quickstart(out="runs/quickstart")
            directory = bound.arguments.get(param)
            if directory is None:
                return fn(*args, **kwargs)
            with run_lock(directory, what) as path:
                if check is not None:
                    check(path)
                return fn(*args, **kwargs)

        return inner  # type: ignore[return-value]

    return wrap


def dir_entries(directory: str | Path) -> list[Path]:
    """The entries of ``directory`` other than its lock file (empty when it does not exist)."""
    path = Path(directory)
    if not path.is_dir():
        return []
    return [p for p in path.iterdir() if p.name != LOCK_FILE]
