"""Atomic writes: the final name holds a complete file or the old one, never a partial one."""
import os
import subprocess
import sys

import pytest

from simlidar.atomic import atomic_path, sweep_temporaries, temporary_owner


def test_success_renames_and_keeps_the_suffix(tmp_path):
    out = tmp_path / "sub" / "a.png"
    with atomic_path(out) as tmp:
        assert tmp.suffix == ".png" and tmp.parent == out.parent and tmp != out
        tmp.write_bytes(b"new")
    assert out.read_bytes() == b"new"
    assert sorted(p.name for p in out.parent.iterdir()) == ["a.png"]


def test_failure_leaves_the_old_file_and_no_temporary(tmp_path):
    out = tmp_path / "a.txt"
    out.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(out) as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer died")
    assert out.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def _plain_open_mode(folder, name="plain"):
    p = folder / name
    with open(p, "w"):
        pass
    return p.stat().st_mode & 0o7777


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_mode_is_that_of_a_plain_open(tmp_path, umask):
    old = os.umask(umask)
    try:
        with atomic_path(tmp_path / "a.bin") as tmp:
            tmp.write_bytes(b"x")
        want = _plain_open_mode(tmp_path)
    finally:
        os.umask(old)
    assert want == 0o666 & ~umask
    assert (tmp_path / "a.bin").stat().st_mode & 0o7777 == want


def test_replacing_a_file_keeps_its_mode_as_open_would(tmp_path):
    out = tmp_path / "a.txt"
    out.write_text("old")
    out.chmod(0o640)
    with atomic_path(out) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new" and out.stat().st_mode & 0o7777 == 0o640


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_temporaries_are_pid_tagged_and_stale_ones_are_swept(tmp_path):
    out = tmp_path / "best.pt"
    with atomic_path(out) as tmp:
        assert tmp.name == f".best.pt.tmp-{os.getpid()}.pt"
        assert temporary_owner(tmp) == ("best.pt", os.getpid())
        tmp.write_bytes(b"x")
    dead = _dead_pid()
    stale = [tmp_path / f".best.pt.tmp-{dead}", tmp_path / f".best.pt.tmp-{dead}.pt",
             tmp_path / f".other.h5.tmp-{dead}.h5"]
    live = tmp_path / f".best.pt.tmp-{os.getppid()}.pt"  # a live writer's: kept
    for p in stale + [live]:
        p.write_bytes(b"")
    assert sorted(sweep_temporaries(tmp_path, "best.pt")) == sorted(stale[:2])
    assert sweep_temporaries(tmp_path) == [stale[2]]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["best.pt", live.name])
    # atomic_path sweeps its own name's stale temporaries itself
    (tmp_path / f".best.pt.tmp-{dead}.pt").write_bytes(b"")
    with atomic_path(out) as tmp:
        tmp.write_bytes(b"y")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["best.pt", live.name])


def test_file_and_folder_are_fsynced_before_and_after_the_rename(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (calls.append(("fsync", os.path.isdir(f"/proc/self/fd/{fd}"))),
                                                 real_fsync(fd)))
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append(("replace", None)), real_replace(a, b)))
    with atomic_path(tmp_path / "a.txt") as tmp:
        tmp.write_text("x")
    assert calls == [("fsync", False), ("replace", None), ("fsync", True)]
    calls.clear()
    with atomic_path(tmp_path / "b.txt", durable=False) as tmp:
        tmp.write_text("x")
    assert calls == [("replace", None)] and (tmp_path / "b.txt").read_text() == "x"
