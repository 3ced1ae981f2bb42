"""A stopped study stops its children: trainings and generators run as subprocesses, and SIGTERM
(a batch scheduler's stop) reaches the study alone, where they went on as orphans."""
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from procs import alive, children
from studies import common

ROOT = Path(__file__).resolve().parents[2]


def _child(ready: Path, got_term: Path, ignore_term=False) -> list[str]:
    """A child that says it is ready, then sleeps; on SIGTERM it notes it and exits 143."""
    handler = "signal.SIG_IGN" if ignore_term else "stop"
    return [sys.executable, "-c",
            "import pathlib, signal, sys, time\n"
            f"def stop(*a):\n    pathlib.Path({str(got_term)!r}).write_text('x')\n    sys.exit(143)\n"
            f"signal.signal(signal.SIGTERM, {handler})\n"
            f"pathlib.Path({str(ready)!r}).write_text('x')\ntime.sleep(60)\n"]


def _run_in_thread(argv):
    done = []
    thread = threading.Thread(target=lambda: done.append(common.run_child(argv)))
    thread.start()
    return thread, done


def _wait_for(path: Path, seconds=30.0):
    deadline = time.monotonic() + seconds
    while not path.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert path.exists()


def _interrupted(tmp_path, grace_s, ignore_term=False):
    """A child run in a thread, interrupted once it is ready: (its CompletedProcess, whether it
    saw SIGTERM, the seconds the stop took)."""
    ready, got_term = tmp_path / "ready", tmp_path / "term"
    thread, done = _run_in_thread(_child(ready, got_term, ignore_term))
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        with common.stopping_children(grace_s=grace_s):
            _wait_for(ready)
            raise KeyboardInterrupt
    thread.join(30)
    return done[0], got_term.exists(), time.monotonic() - t0


def test_an_interrupt_stops_the_live_children_and_starts_no_new_one(tmp_path):
    finished, saw_term, seconds = _interrupted(tmp_path, grace_s=30)
    assert saw_term and finished.returncode == 143
    assert seconds < 20  # not the child's 60 s
    with pytest.raises(KeyboardInterrupt):  # the pool's queued work starts nothing after a stop
        common.run_child([sys.executable, "-c", "pass"])
    with common.stopping_children():  # a new scope starts afresh
        assert common.run_child([sys.executable, "-c", "print(1)"]).stdout == "1\n"


def test_a_child_that_ignores_sigterm_is_killed_after_the_grace(tmp_path):
    finished, saw_term, seconds = _interrupted(tmp_path, grace_s=0.5, ignore_term=True)
    assert finished.returncode == -signal.SIGKILL and not saw_term
    assert seconds < 20


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigterm_to_the_benchmark_stops_its_generators_in_one_line(tmp_path):
    """The benchmark's first step makes its data in `simlidar.generate` children; SIGTERM to the
    benchmark alone stops them (their parts kept for the next run) and the benchmark says so."""
    proc = subprocess.Popen([sys.executable, "studies/benchmark.py", "--mode", "quick", "--work", str(tmp_path / "w"),
                             "--out", str(tmp_path / "o")], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    kids = []
    while time.monotonic() < deadline and not kids:
        kids = children(proc.pid)
        time.sleep(0.05)
    assert kids, "the benchmark should be making its data"
    time.sleep(1.0)  # the generators under way
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 143, err
    assert "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == (
        "terminated (SIGTERM): run the same command again to continue (finished runs are kept, a stopped "
        "training resumes)")
    assert not any(alive(k) for k in kids), "a generator outlived the benchmark"
