"""The Dask side: an embedded ``LocalCluster`` or a connection to an existing scheduler.

Workers run one task at a time (one thread each) and their numeric libraries one thread each, so N
workers on N cores do not oversubscribe. The numba kernels are compiled with ``cache=True``: each worker
loads them from the on-disk cache instead of compiling.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["WORKER_ENV", "OneThreadPerWorker", "study_client", "default_workers", "check_workers"]

#: Thread counts of the numeric libraries on every worker (set before they are imported).
WORKER_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}
#: A task whose worker died is rerun once; a second death marks it failed (``KilledWorker``).
ALLOWED_FAILURES = 1
#: How long the embedded cluster waits for a dead worker's nanny to bring it back before giving up on
#: that worker (Dask's default, 15 s, is shorter than a restart on a busy machine).
LOST_WORKER_TIMEOUT = "300s"
_TIMEOUT_S = 60.0


def default_workers() -> int:
    """The CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover - distributed is a dependency
    _WorkerPlugin = object


class OneThreadPerWorker(_WorkerPlugin):
    """Sets :data:`WORKER_ENV` in a worker process (for workers started with ``dask worker``, whose
    environment the study does not control; numeric libraries imported later by the tasks see it)."""

    name = "graphmocap-one-thread"

    def setup(self, worker) -> None:
        os.environ.update(WORKER_ENV)


def _worker_check(paths: list[str]) -> dict:
    import graphmocap

    return {"graphmocap": graphmocap.__version__, "missing": [p for p in paths if not os.path.isdir(p)]}


def check_workers(client, paths: list[str]) -> None:
    """Every worker must run this graphmocap version and see ``paths`` (study and results folders).

    Raises
    ------
    RuntimeError
        Naming the first worker that does not.
    """
    import graphmocap

    for addr, rep in sorted(client.run(_worker_check, paths).items()):
        if rep["graphmocap"] != graphmocap.__version__:
            raise RuntimeError(
                f"worker {addr} runs graphmocap {rep['graphmocap']}, this client {graphmocap.__version__}: "
                "install the same version on every machine"
            )
        if rep["missing"]:
            raise RuntimeError(
                f"worker {addr} cannot see {rep['missing'][0]}: the study and results folders must be on a file "
                "system every worker mounts at the same path"
            )


@contextmanager
def study_client(
    workers: int | None = None,
    scheduler: str | None = None,
    dashboard: str | None = None,
    timeout_s: float = _TIMEOUT_S,
) -> Iterator:
    """A ``distributed.Client``: on an embedded ``LocalCluster`` (``workers`` processes, bound to
    127.0.0.1, no dashboard unless ``dashboard`` gives ``HOST:PORT``), or on the scheduler at
    ``scheduler`` (``tcp://HOST:PORT``), waiting up to ``timeout_s`` for its first worker.

    Everything started here is shut down on exit.
    """
    import dask
    from distributed import Client

    if scheduler is not None:
        client = Client(scheduler, timeout=timeout_s)
        try:
            try:
                client.wait_for_workers(1, timeout=timeout_s)
            except TimeoutError:
                raise RuntimeError(f"no worker connected to the scheduler {scheduler} within {timeout_s:g} s") from None
            client.register_plugin(OneThreadPerWorker(), name=OneThreadPerWorker.name)
            yield client
        finally:
            client.close(timeout=timeout_s)
        return
    n = int(workers or default_workers())
    if n < 1:
        raise ValueError(f"--workers must be at least 1, got {n}")
    with dask.config.set({"distributed.deploy.lost-worker-timeout": LOST_WORKER_TIMEOUT}):  # read while running
        yield from _local(n, dashboard, timeout_s)


def _local(n: int, dashboard: str | None, timeout_s: float) -> Iterator:
    from distributed import Client, LocalCluster

    cluster = LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=dashboard,
        silence_logs=logging.ERROR,
        env=dict(WORKER_ENV),
        scheduler_kwargs={"allowed_failures": ALLOWED_FAILURES},
        timeout=timeout_s,
    )
    try:
        client = Client(cluster, timeout=timeout_s)
        try:
            yield client
        finally:
            client.close(timeout=timeout_s)
    finally:
        cluster.close(timeout=timeout_s)
