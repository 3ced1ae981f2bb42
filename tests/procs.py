"""Processes seen through Linux's /proc, for the tests that stop a command and check that none of
its children is left running."""
from pathlib import Path


def _state_and_parent(pid_dir: Path) -> tuple[str, int]:
    fields = (pid_dir / "stat").read_text().rsplit(")", 1)[1].split()
    return fields[0], int(fields[1])


def children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is pid."""
    kids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            state, ppid = _state_and_parent(d)
        except OSError:
            continue
        if ppid == pid and state not in "ZX":
            kids.append(int(d.name))
    return kids


def alive(pid: int) -> bool:
    """Whether pid runs (a zombie does not)."""
    try:
        return _state_and_parent(Path("/proc") / str(pid))[0] not in "ZX"
    except OSError:
        return False
