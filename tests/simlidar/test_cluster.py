"""--cluster: the spec, bad input, and a run on a local Dask cluster of 2 workers that equals
a local run of the same seed even when a worker is killed in the middle of a task."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from simlidar.cluster import parse_cluster

ENV = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
OPTIONS = ["--sequences", "3", "--frames", "4", "--points", "64", "--motions", "walk", "--seed", "3", "--quiet"]


def test_parse_cluster():
    assert parse_cluster("dask") == ("dask", None)
    assert parse_cluster("dask:tcp://10.0.0.5:8786") == ("dask", "tcp://10.0.0.5:8786")
    with pytest.raises(ValueError, match="Ray is not supported"):
        parse_cluster("ray:10.0.0.5:6379")
    with pytest.raises(ValueError, match="empty address"):
        parse_cluster("dask:")


def test_bad_cluster_is_one_line_and_writes_nothing(tmp_path):
    r = subprocess.run([sys.executable, "-m", "simlidar.generate", *OPTIONS, "--cluster", "spark",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, env=ENV, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--cluster is 'spark'" in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_cluster_run_equals_a_local_run_and_survives_a_killed_worker(tmp_path):
    distributed = pytest.importorskip("distributed", reason="Dask distributed is the optional 'cluster' extra")
    from simlidar.dataset import open_dataset
    # The local reference runs as a user runs it, in a fresh process: made inside the pytest process
    # after the rest of the suite, its pose once differed from a fresh process's in the last bit.
    local = subprocess.run([sys.executable, "-m", "simlidar.generate", *OPTIONS, "--out", str(tmp_path / "local")],
                           env=ENV, capture_output=True, text=True, timeout=400)
    assert local.returncode == 0, local.stderr

    import logging
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=logging.ERROR) as cluster, distributed.Client(cluster) as client:
        proc = subprocess.Popen([sys.executable, "-m", "simlidar.generate", *OPTIONS, "--out", str(tmp_path / "dask"),
                                 "--cluster", f"dask:{cluster.scheduler_address}"], env=ENV,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        killed = None
        deadline = time.monotonic() + 240
        while killed is None and time.monotonic() < deadline and proc.poll() is None:
            busy = [w for w, keys in client.processing().items() if keys]
            if busy:
                time.sleep(1.0)  # into the task: the worker is building or casting
                pids = client.run(os.getpid, workers=busy[:1])
                if pids and proc.poll() is None:
                    killed = next(iter(pids.values()))
                    os.kill(killed, signal.SIGKILL)
            else:
                time.sleep(0.2)
        out, err = proc.communicate(timeout=400)
    assert killed is not None, "a worker was killed while the run went on"
    assert proc.returncode == 0, err
    assert "sequences 3" in out
    with open_dataset(tmp_path / "local" / "dataset.h5") as a, open_dataset(tmp_path / "dask" / "dataset.h5") as b:
        assert a.keys() == b.keys()
        for key in a.keys():
            np.testing.assert_array_equal(a.array(key), b.array(key), err_msg=key)
        assert a.config == b.config and a.seed == b.seed and a.attrs["config_hash"] == b.attrs["config_hash"]
        assert [s.index for s in a.sequences] == [s.index for s in b.sequences] == [0, 1, 2]
