"""Generation on a cluster: ``python -m simlidar.generate ... --cluster dask[:ADDRESS]``.

Each sequence is one task of a Dask distributed cluster: the worker builds (once, then keeps)
the configuration's ``Generator`` and returns the sequence's frames; this process writes each
returned sequence as its part file (atomically, as a local run does, ``DatasetWriter``) and
merges the parts at the end (``DatasetWriter.finalize``). Sequence k draws everything from the
seed (run seed, k), so the file equals a local run's of the same options, byte for byte in its
arrays, whichever worker ran what. A worker that dies mid-task (killed, out of memory, its
machine gone) loses only its running task: the scheduler runs it again on another worker
(Dask's ``distributed.scheduler.allowed-failures``, 3 by default), and a task that raises is
retried twice (``retries``); the retry makes the same sequence again.

``--cluster dask`` starts a local cluster of ``--workers`` processes (one thread each);
``--cluster dask:tcp://HOST:8786`` connects to a running scheduler (``dask scheduler`` on one
machine, ``dask worker tcp://HOST:8786 --nthreads 1`` on each of the others; every worker
needs this package installed, and the same scene and sensor files where those are paths).
The results travel back over the network, so no shared file system is needed; only this
process writes files.

Why Dask distributed and not Ray: it installs from PyPI as pure Python (dask + distributed,
about 2.5 MB of wheels and 25 MB installed, against Ray's 81 MB wheel), starts a local
cluster in a couple of seconds (a test runs one), and reschedules a dead worker's tasks by
itself. Needs the optional ``cluster`` extra (``pip install -e ".[cluster]"``).
"""
from __future__ import annotations

from typing import Iterator

ENGINES = ("dask",)
# Retries of a task that raised (a worker's death is handled by the scheduler, not by these).
TASK_RETRIES = 2


def parse_cluster(text: str) -> tuple[str, str | None]:
    """``"dask"`` -> ("dask", None); ``"dask:tcp://host:8786"`` -> ("dask", "tcp://host:8786")."""
    engine, _, address = str(text).partition(":")
    if engine not in ENGINES:
        hint = " (Ray is not supported: this project runs on Dask distributed)" if engine == "ray" else ""
        raise ValueError(f"--cluster is {text!r}, expected dask or dask:ADDRESS (e.g. dask:tcp://host:8786){hint}")
    if _ and not address:
        raise ValueError(f"--cluster is {text!r}: an empty address after 'dask:'")
    return engine, address or None


class Cluster:
    """A connection to a Dask cluster (started here when no address is given); a context manager.

    spec : the ``--cluster`` text; workers : processes of a local cluster.
    """

    def __init__(self, spec: str, workers: int = 2):
        _, address = parse_cluster(spec)
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ValueError("--cluster needs Dask distributed: pip install -e \".[cluster]\"") from None
        self.local = None
        try:
            if address is None:
                import logging
                # silence_logs: the nanny's shutdown chatter is no news to a user of --cluster dask.
                self.local = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                          dashboard_address=None, silence_logs=logging.ERROR)
                address = self.local.scheduler_address
            self.client = Client(address, timeout=20)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise ValueError(f"--cluster {spec}: cannot reach the scheduler ({' '.join(str(exc).split())})") from None
        self.address = address

    def map_sequences(self, task, config, indices) -> Iterator[tuple]:
        """Yield ``task((config, index, 1))`` for each sequence index, as tasks finish: the generator's
        per-sequence worker, passed in so that this module needs nothing of the generator's."""
        from distributed import as_completed

        tag = abs(hash(repr(config.to_dict()))) % 10**8
        futures = [self.client.submit(task, (config, k, 1), key=f"simlidar-sequence-{tag}-{k}", pure=False,
                                      retries=TASK_RETRIES) for k in indices]
        for fut in as_completed(futures):
            yield fut.result()
            fut.release()

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self.local is not None:
            self.local.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
