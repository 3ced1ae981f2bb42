"""benchmarks/generate_bench.py as a user runs it: bad input, and a tiny job end to end (untimed)."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def run(*args, timeout=60):
    return subprocess.run([sys.executable, str(REPO / "benchmarks" / "generate_bench.py"), *args],
                          capture_output=True, text=True, cwd=REPO, timeout=timeout)


@pytest.mark.parametrize("args, needle", [(["--rounds", "2"], "--rounds must be at least 5"),
                                          (["--baseline", "/nonexistent"], "--baseline")])
def test_bad_input_is_one_line_and_exit_2(args, needle):
    out = run(*args)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    line, = out.stderr.strip().splitlines()
    assert needle in line


def test_a_failing_generator_flag_is_one_line():
    out = run("--", "--noise", "nonsense")
    assert out.returncode != 0 and "Traceback" not in out.stderr, out.stderr
    line, = out.stderr.strip().splitlines()
    assert "failed" in line


@pytest.mark.slow
def test_a_tiny_job_alternated_with_itself_prints_the_ratio_and_the_factor_last():
    out = run("--baseline", str(REPO), "--", "--sequences", "1", "--frames", "1", "--workers", "1",
              "--points", "16", "--noise", "clean", "--motions", "idle", timeout=600)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len([x for x in lines if x.startswith("round ")]) == 10  # 5 rounds of each side
    assert lines[-2].startswith("baseline / this tree")
    assert re.fullmatch(r"real-time factor \(median over 5 rounds, whole command, target 10\): \d+\.\d\d", lines[-1])
