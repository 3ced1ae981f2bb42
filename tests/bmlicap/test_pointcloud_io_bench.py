"""benchmarks/pointcloud_io_bench.py as a user runs it: one short case end to end, its bad input."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def run(*args):
    return subprocess.run([sys.executable, str(REPO / "benchmarks" / "pointcloud_io_bench.py"), *args],
                          capture_output=True, text=True, cwd=REPO, timeout=120)


def test_one_case_prints_its_ratio_last(tmp_path):
    out = run("--only", "pcd-read crop 256 binary", "--rounds", "5", "--dir", str(tmp_path))
    assert out.returncode == 0, out.stderr
    last = out.stdout.strip().splitlines()[-1].split()
    assert last[:4] == ["pcd-read", "crop", "256", "binary"] and float(last[4]) > 0
    assert not list(tmp_path.iterdir())  # its files went with its temporary folder


def test_bad_input_is_one_line_and_exit_2(tmp_path):
    for args, words in ((("--rounds", "2"), "--rounds must be at least 5"),
                        (("--dir", str(tmp_path / "nope")), "is not a folder"),
                        (("--only", "xyz-read"), "no case name holds 'xyz-read'")):
        out = run(*args)
        assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
        assert words in out.stderr.strip().splitlines()[-1]
