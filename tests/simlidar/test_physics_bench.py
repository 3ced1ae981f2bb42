"""benchmarks/physics_bench.py as a user runs it: its bad input (the run itself takes minutes)."""
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def run(*args):
    return subprocess.run([sys.executable, str(REPO / "benchmarks" / "physics_bench.py"), *args],
                          capture_output=True, text=True, cwd=REPO, timeout=60)


def test_a_baseline_that_is_no_checkout_is_one_line_and_exit_2(tmp_path):
    out = run("--baseline", str(tmp_path))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    line, = out.stderr.strip().splitlines()
    assert "--baseline" in line and "simlidar/capture.py" in line


def test_too_few_rounds_is_refused():
    out = run("--baseline", str(REPO), "--rounds", "2")
    assert out.returncode == 2 and "--rounds must be at least 5" in out.stderr
