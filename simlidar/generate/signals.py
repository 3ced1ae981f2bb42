"""How a generator run and its worker processes end when they are told to stop.

- The parent treats SIGTERM (a batch scheduler's stop, ``kill``, ``timeout``) as it treats
  Ctrl-C: the finished sequences stay for ``--resume``, one line says so, the exit status is
  128 + 15. Before, SIGTERM ended it silently with each worker printing a traceback.
- A worker leaves both to its parent, which stops the pool, and dies with it: a parent killed
  outright (SIGKILL, the OOM killer) used to leave its workers finishing their sequence and
  then printing a ``BrokenPipeError`` traceback each, when they sent it to the closed pipe.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading

# prctl(2): ask the kernel for a signal when the parent (the thread that forked us) dies.
_PR_SET_PDEATHSIG = 1


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C's KeyboardInterrupt would be, so the same clean-up runs."""


@contextlib.contextmanager
def sigterm_as_interrupt():
    """Within this scope SIGTERM raises ``Terminated``; the previous handler comes back after.

    Only the main thread may set handlers: elsewhere (a caller's thread) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def worker_signals(parent_pid: int | None) -> None:
    """Set a pool worker's signals (in the worker process, whose global state they are).

    SIGINT is ignored: Ctrl-C reaches the whole process group, and the parent's interrupt
    stops the pool. SIGTERM takes its default action again (a forked worker inherits the
    parent's ``sigterm_as_interrupt`` handler; the pool's terminate sends SIGTERM). On Linux
    the worker is killed with its parent. parent_pid : the parent's pid as the parent saw it
    (None: not checked), so a parent that died before the request took hold is noticed too.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)
