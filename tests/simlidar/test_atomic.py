"""Atomic writes: the final name holds a complete file or the old one, never a partial one."""
import pytest

from simlidar.atomic import atomic_path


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
