"""The workdir lock: one writing hstid process per workdir at a time.

An advisory lock (``fcntl.flock``) on ``WORKDIR/.hstid.lock``, taken by every command that
writes into a workdir and released when it ends (the operating system releases it when the
process dies, so a killed writer never leaves the workdir locked). The file holds the pid of
the process that holds the lock, so that a second writer can say whom it waits for. Readers
(``inspect``, ``compare``) take no lock: artifacts are replaced atomically.

The lock is a context manager of its own, taken around a command or a pipeline, never inside
a stage function, so the stages can run as tasks on a shared workdir under whatever lock
their scheduler holds. Within one process the lock is re-entrant. Where ``fcntl`` does not
exist (not POSIX) nothing is locked.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from ..errors import InputError

try:
    import fcntl
except ImportError:  # not POSIX: no advisory locks
    fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_NAME", "workdir_lock", "lock_holder"]

#: Name of the lock file in a workdir.
LOCK_NAME = ".hstid.lock"

_HELD: dict[str, list[int]] = {}  # lock file -> [file descriptor, depth] of this process
_HELD_LOCK = threading.Lock()


@contextlib.contextmanager
def workdir_lock(
    workdir: str | Path, *, wait: bool = True, on_wait: Callable[[str], None] | None = None
) -> Iterator[Path]:
    """Hold the lock of ``workdir`` (created if needed) for the ``with`` block; yields the lock file.

    Parameters
    ----------
    workdir : path
    wait : bool
        If another process holds the lock, wait for it (True) or raise :class:`InputError`
        at once (False).
    on_wait : callable, optional
        Called once with a one-line message before waiting (who holds the lock).
    """
    path = Path(workdir) / LOCK_NAME
    key = os.path.abspath(path)
    with _HELD_LOCK:
        held = _HELD.get(key)
        if held is not None:
            held[1] += 1
    if held is not None:
        try:
            yield path
        finally:
            _leave(key)
        return
    fd = _acquire(path, wait=wait, on_wait=on_wait)
    with _HELD_LOCK:
        _HELD[key] = [fd, 1]
    try:
        yield path
    finally:
        _leave(key)


def lock_holder(workdir: str | Path) -> int | None:
    """The pid recorded in the lock file of ``workdir`` (None if none is recorded)."""
    try:
        text = (Path(workdir) / LOCK_NAME).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _acquire(path: Path, *, wait: bool, on_wait: Callable[[str], None] | None) -> int:
    """Open and lock ``path``, write this pid into it; the open file descriptor."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        if fcntl is not None and not _try_lock(fd):
            holder = lock_holder(path.parent)
            who = f"pid {holder}" if holder is not None else "another hstid process"
            if not wait:
                raise InputError(
                    f"{path.parent}: {who} is writing into this workdir (it holds {path}); not waiting (--no-wait)"
                )
            if on_wait is not None:
                on_wait(f"waiting for {who}, which is writing into {path.parent} (it holds {path})")
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _leave(key: str) -> None:
    """One level of the lock ``key`` left; at the last, the pid is cleared and the lock released."""
    with _HELD_LOCK:
        held = _HELD[key]
        held[1] -= 1
        if held[1] > 0:
            return
        del _HELD[key]
    fd = held[0]
    try:
        os.ftruncate(fd, 0)
    finally:
        os.close(fd)  # closing the descriptor releases the flock
