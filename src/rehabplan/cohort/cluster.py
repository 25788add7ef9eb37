"""The Dask client of a cohort run: an existing scheduler's, or a local cluster's."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from rehabplan.errors import ConfigError, RehabPlanError

if TYPE_CHECKING:
    from distributed import Client


MALLOC_TRIM_THRESHOLD = 2**30
"""glibc's trim threshold in the local workers (bytes): memory is kept for reuse up to 1 GiB."""


@contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Client]:
    """A client of ``scheduler``, or of a new local cluster of ``workers`` processes."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise RehabPlanError("cohort runs need Dask: pip install 'rehabplan[cohort]'") from None
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="15s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"scheduler: cannot connect to {scheduler!r}: {exc}") from None
        with client:
            yield client
        return
    import dask

    # Two Dask defaults slow a design in a worker by about half (measured: 13.3 s against 9.8 s
    # in-process): the nanny's MALLOC_TRIM_THRESHOLD_=65536, which makes glibc return the
    # evaluation's large temporaries to the OS after every use, and the statistical profiler,
    # which samples every worker thread's stack every 10 ms.  Workers of an existing scheduler
    # should be started with the same two settings.
    local = {
        "distributed.worker.profile.enabled": False,
        "distributed.nanny.pre-spawn-environ": {
            "MALLOC_TRIM_THRESHOLD_": str(MALLOC_TRIM_THRESHOLD)
        },
    }
    with dask.config.set(local):
        with _sigint_ignored():
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
        with cluster, Client(cluster) as client:
            yield client


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while the local workers are spawned, so that they inherit the ignored
    signal: a Ctrl-C (sent to the whole process group) then reaches only this process, which
    shuts the cluster down, instead of killing every worker with a traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
