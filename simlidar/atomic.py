"""Atomic file writes: nothing half-written ever carries the final name.

Every writer of the project (datasets and their parts, checkpoints, inference results, sensor
files, previews, exports, the body cache, the studies) goes through ``atomic_path``:

>>> with atomic_path("out/result.npz") as tmp:     # out/.result.npz.tmp-<pid>.npz
...     np.savez(tmp, a=a)
# now out/result.npz is complete, durable (file and folder fsynced) and has the mode a plain
# open() would have given it (0666 less the umask, or the mode of the file it replaces)

The temporary is named ``.<name>.tmp-<pid><suffix>`` beside the final file: the pid says
which process owns it, so ``sweep_temporaries(folder)`` can delete the ones whose process is
gone (a kill between create and rename) without touching a live writer's. ``atomic_path``
sweeps its own name's stale temporaries before it starts; a command that writes into a
folder it owns (a training run, a generate output) calls ``sweep_temporaries`` on it once.
"""
from __future__ import annotations

import contextlib
import errno
import os
import re
from pathlib import Path
from typing import Iterator

TEMP_TAG = ".tmp-"
# ".<name>.tmp-<pid>[<suffix>]"; the leading dot and the suffix are optional so that the
# temporaries of earlier versions (".d.h5.tmp-PID", "seq-00000001.h5.tmp-PID") are swept too.
_TEMP_RE = re.compile(r"^\.?(?P<name>.+)\.tmp-(?P<pid>\d+)(?:\.[^.]*)?$")


def temporary_path(path: str | os.PathLike, pid: int | None = None) -> Path:
    """The temporary ``atomic_path`` writes for ``path``: ``<dir>/.<name>.tmp-<pid><suffix>``
    (the suffix kept so writers that infer a format from the name write the right one)."""
    path = Path(path)
    pid = os.getpid() if pid is None else int(pid)
    return path.with_name(f".{path.name}{TEMP_TAG}{pid}{path.suffix}")


def temporary_owner(path: str | os.PathLike) -> tuple[str, int] | None:
    """(final name, owner pid) of a temporary's file name, or None when it is not one."""
    m = _TEMP_RE.match(Path(path).name)
    return (m["name"], int(m["pid"])) if m else None


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (one of another user counts as alive)."""
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def sweep_temporaries(folder: str | os.PathLike, name: str | None = None) -> list[Path]:
    """Delete the temporaries in ``folder`` (of final file ``name`` only, when given) whose
    owner process is gone; returns what was deleted. A missing folder deletes nothing."""
    folder = Path(folder)
    removed = []
    try:
        entries = list(os.scandir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for entry in entries:
        if TEMP_TAG not in entry.name:
            continue
        owner = temporary_owner(entry.name)
        if owner is None or (name is not None and owner[0] != name) or pid_alive(owner[1]):
            continue
        try:
            if entry.is_dir(follow_symlinks=False):
                continue  # a writer's temporaries are files; leave folders to their owners
            os.unlink(entry.path)
            removed.append(Path(entry.path))
        except FileNotFoundError:
            pass
    return removed


def fsync_folder(folder: str | os.PathLike) -> None:
    """Make a rename inside ``folder`` durable (a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _create_like_open(tmp: Path, final: Path) -> None:
    """Create ``tmp`` empty with the mode ``open(final, "w")`` would leave ``final`` with."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)  # a dead namesake's leftover (pid reuse) keeps no mode of its own
    # 0o666 through the kernel applies the umask, exactly as open() does, without changing it
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        try:
            mode = os.stat(final).st_mode & 0o7777  # open() of an existing file keeps its mode
        except FileNotFoundError:
            mode = None
        if mode is not None:
            os.fchmod(fd, mode)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, sweep: bool = True, durable: bool = True) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; when the block ends without error it is
    fsynced and renamed onto ``path`` (and the folder fsynced); when it fails it is removed.

    The temporary exists (empty) when the block starts, with the mode a plain ``open`` would
    give ``path``; writers may truncate or replace it. ``sweep`` first deletes stale
    temporaries of ``path`` left by dead processes (``sweep_temporaries``). ``durable=False``
    skips the two fsyncs (still atomic, but a power cut may lose the file): for bulk derived
    files such as thousands of per-frame exports, where the fsyncs cost ~16 ms a file on this
    project's VM disks against ~2 ms for the rest of the write.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if sweep:
        sweep_temporaries(path.parent, path.name)
    tmp = temporary_path(path)
    _create_like_open(tmp, path)
    try:
        yield tmp
        if durable:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, path)
        if durable:
            fsync_folder(path.parent)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
