"""An exclusive lock on an output file, so two runs never write the same one at once.

``<dir>/.<name>.lock`` holds the owner's pid. The lock itself is a ``flock`` on that file, which
the kernel drops when the owner dies however it dies (SIGKILL included), so a lock file left by
a dead process is simply taken over, with a message naming the dead pid. A live owner makes
``OutputLock`` raise ``LockedError`` naming its pid.

>>> with OutputLock("data/street/dataset.h5"):
...     ...   # the only writer of data/street/dataset.h5
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from simlidar.atomic import pid_alive


# Lock descriptors this process holds. A forked child (the generator's workers) inherits them,
# and a flock lasts while any copy is open: a child's copy would keep the lock after its parent
# was killed, for as long as the child runs. So the child closes its copies; the parent's own
# stays the only holder. (A child never releases a lock it did not take.)
_HELD: set[int] = set()


def _close_held_in_child() -> None:
    for fd in _HELD:
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_held_in_child)


class LockedError(ValueError):
    """Another live process holds the lock; the message names it and the file."""


def lock_path(path: str | os.PathLike) -> Path:
    """The lock file of output ``path``: ``<dir>/.<name>.lock``."""
    path = Path(path)
    return path.with_name(f".{path.name}.lock")


class OutputLock:
    """Exclusive, non-blocking lock on output ``path`` for the life of a ``with`` block (or
    ``acquire()``/``release()``). ``what`` names the thing being written in the messages."""

    def __init__(self, path: str | os.PathLike, what: str = "the output"):
        self.path = Path(path)
        self.file = lock_path(self.path)
        self.what = what
        self._fd: int | None = None
        self.took_over: int | None = None  # pid of the dead owner whose lock was taken over

    def acquire(self) -> "OutputLock":
        import fcntl
        while True:
            fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = _read_pid(fd)
                os.close(fd)
                who = f"process {owner}" if owner else "another process"
                raise LockedError(f"{self.path}: {who} is writing it now (lock {self.file}); wait "
                                  f"for it to finish, or write to another --out") from None
            # The previous owner may have removed the file between our open and flock: then we
            # locked an orphan inode and must try again on the file that now has the name.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        previous = _read_pid(fd)
        if previous and previous != os.getpid() and not pid_alive(previous):
            self.took_over = previous
            print(f"simlidar: taking over the stale lock {self.file} of process {previous}, which "
                  "is no longer running", file=sys.stderr)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        _HELD.add(fd)
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        # unlink before unlocking: a waiter that opened the old inode sees it is gone and retries
        try:
            os.unlink(self.file)
        except FileNotFoundError:
            pass
        _HELD.discard(self._fd)
        os.close(self._fd)  # closing drops the flock
        self._fd = None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> bool:
        self.release()
        return False


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode().strip()
        return int(text) if text else None
    except (OSError, ValueError, UnicodeDecodeError):
        return None
