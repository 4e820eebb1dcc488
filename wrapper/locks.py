"""Claims on run directories and report folders, so that two processes never write one.

A run directory is wiped and refilled by whoever starts it (``runs.start_run_dir``):
a second ``lgh run``, sweep or compare of the same scene started while the first
still runs would delete the first's files under its engine.  Each writer therefore
holds an exclusive ``flock`` on a hidden file beside the folder (``.<name>.lock``;
beside, because the folder itself is removed and made anew) for as long as it
writes there.  The kernel drops the lock when its process ends, however it ends
(a killed run leaves nothing to clean up); the file stays, empty of meaning, and
names the last holder.
"""
from __future__ import annotations

import errno
import fcntl
import os
import socket
from contextlib import contextmanager
from pathlib import Path

from .errors import LghError
from .launch import now_iso


def lock_path(folder: Path) -> Path:
    folder = Path(folder).resolve()
    return folder.parent / f".{folder.name}.lock"


@contextmanager
def claimed(folder: Path, *, wait: bool = False, what: str = "this folder"):
    """Hold the claim on ``folder`` for the ``with`` block.

    With ``wait`` False a claim held by another process raises LghError naming the
    folder and the holder; with ``wait`` True it waits for the holder to finish.
    """
    path = lock_path(folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        if wait:
            fcntl.flock(fd, fcntl.LOCK_EX)
        elif (who := _held_by(fd, fcntl.LOCK_EX)) is not None:
            raise LghError(f"{folder}: {what} is being written by {who}; wait for it to "
                           "finish (it keeps its results), or use another --out")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {now_iso()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def holder(folder: Path) -> str | None:
    """The line of the process holding the claim on ``folder`` now, or None when none does
    (never claimed, or its holder ended: the kernel dropped the lock)."""
    try:
        fd = os.open(lock_path(folder), os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        return _held_by(fd, fcntl.LOCK_SH)  # a shared lock got here goes with the close
    finally:
        os.close(fd)


def _held_by(fd: int, mode: int) -> str | None:
    """Take ``mode`` on ``fd`` without waiting: None when taken, else the holder's line."""
    try:
        fcntl.flock(fd, mode | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise
        return os.pread(fd, 300, 0).decode(errors="replace").strip() or "another process"
    return None
