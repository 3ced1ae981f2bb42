"""simlidar.lockfile: what a forked child inherits of its parent's lock."""
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from simlidar.atomic import pid_alive
from simlidar.lockfile import OutputLock

REPO = Path(__file__).resolve().parents[2]

_FORK_THEN_DIE = """
import os, signal, sys, time
from simlidar.lockfile import OutputLock
OutputLock(sys.argv[1]).acquire()
ready_r, ready_w = os.pipe()
child = os.fork()
if child == 0:
    os.write(ready_w, b"1")  # past the fork handlers: the child has closed what it will close
    time.sleep(60)  # a worker still making its sequence
    os._exit(0)
os.read(ready_r, 1)
print(child, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_does_not_keep_its_killed_parents_lock(tmp_path):
    # a flock lasts while any inherited copy is open: the generator's forked workers once kept a
    # killed run's lock until they finished, so --resume was refused naming the dead parent
    out = tmp_path / "dataset.h5"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    with subprocess.Popen([sys.executable, "-c", _FORK_THEN_DIE, str(out)], env=env, stdout=subprocess.PIPE,
                          text=True) as proc:
        child = int(proc.stdout.readline())
        proc.wait(timeout=60)
    try:
        assert proc.returncode == -signal.SIGKILL and pid_alive(child)
        with OutputLock(out) as lock:
            assert lock.took_over == proc.pid
    finally:
        os.kill(child, signal.SIGKILL)
