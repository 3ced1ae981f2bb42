"""The shared front of bmlicap's commands: bad input is one line on stderr and exit 2.

What becomes one line (``error: ...``, exit 2): a ValueError (bad data, config, checkpoint or
option; the project's own errors, ``DatasetFormatError``, ``DatasetError``, ``BodyModelError``,
``PointCloudFormatError`` and :class:`RunError`, all derive from it), and an OSError that says
which file or folder could not be read or written (permission, no such folder, a file where a
folder belongs, a full disk). Ctrl-C is one line too, with exit 130. Anything else is a bug and
keeps its traceback.
"""
from __future__ import annotations

import argparse
import errno
import os
import pathlib
import sys
import tempfile
from typing import Callable

__all__ = ["RunError", "run_command", "check_out_dir", "sweep_temporaries", "positive", "non_negative"]

# OSErrors about the user's files and folders rather than about the code.
_USER_ERRNOS = {errno.EACCES, errno.EPERM, errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EEXIST,
                errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.ENAMETOOLONG, errno.ELOOP}


class RunError(ValueError):
    """A run that started but cannot go on (e.g. its loss became non-finite); the message says
    what happened and what was kept."""


def _os_line(e: OSError) -> str:
    where = e.filename if e.filename is not None else ""
    what = e.strerror or str(e)
    if e.errno == errno.ENOSPC:
        what = "no space left on device"
    return f"{where}: {what}" if where else what


def run_command(parser: argparse.ArgumentParser, run: Callable, argv=None) -> int:
    """Parse ``argv`` and call ``run(args)``; the errors the module docstring lists become one
    line on stderr and exit code 2 (130 for Ctrl-C)."""
    args = parser.parse_args(argv)
    try:
        run(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.errno not in _USER_ERRNOS:
            raise
        print(f"error: {_os_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


def check_out_dir(path, flag: str = "--out") -> pathlib.Path:
    """Refuse (ValueError, one line) an output folder that cannot be made or written, without
    creating anything that stays: ``path`` must be a folder or not exist, and its nearest
    existing ancestor a folder this process can create a file in (an unnamed temporary file
    is made and closed there to find out)."""
    p = pathlib.Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p}: is a file, expected a folder")
    anc = p
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"{flag} {p}: {anc} is a file, so the folder cannot be made")
    # a real probe, not os.access: root passes os.access on read-only and pseudo file systems
    try:
        with tempfile.TemporaryFile(dir=anc):
            pass
    except OSError as e:
        raise ValueError(f"{flag} {p}: cannot write in {anc} ({e.strerror or e})") from None
    return p


def _local_sweep_stale(folder) -> list[pathlib.Path]:
    """Remove ``.NAME.tmp-PID*`` files in ``folder`` whose writer ``PID`` is no longer alive."""
    import re

    folder = pathlib.Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for f in folder.iterdir():
        m = re.match(r"^\..+\.tmp-(\d+)", f.name)
        if not m or not f.is_file():
            continue
        pid = int(m.group(1))
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
            continue  # its writer is still running
        except ProcessLookupError:
            pass
        except PermissionError:
            continue  # alive, someone else's
        try:
            f.unlink()
            removed.append(f)
        except FileNotFoundError:
            pass
    return removed


def sweep_temporaries(folder) -> list:
    """Remove temporaries that killed writers left in ``folder``: simlidar.atomic's sweep (named
    ``sweep_temporaries`` on the 9a branch, ``sweep_stale`` in the brief), else a local
    stand-in until that lands; after the merge the stand-in can go."""
    from simlidar import atomic
    sweep = getattr(atomic, "sweep_temporaries", None) or getattr(atomic, "sweep_stale", None) or _local_sweep_stale
    removed = sweep(folder)
    return list(removed) if isinstance(removed, (list, tuple, set)) else []


def positive(flag: str, value, integer: bool = False):
    """``value`` when it is a finite number > 0 (None passes), else ValueError naming ``flag``."""
    import math
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{flag} is {value}, expected a {'whole number >= 1' if integer else 'number > 0'}")
    return value


def non_negative(flag: str, value):
    """``value`` when it is a finite number >= 0 (None passes), else ValueError naming ``flag``."""
    import math
    if value is None:
        return None
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{flag} is {value}, expected a number >= 0")
    return value
