"""The Dask cluster emse3 runs its parallel work on (``batch``, ``run --chunks``, ``synth``).

One entry point, :func:`dask_client`: a ``distributed.LocalCluster`` of ``workers`` single-
threaded worker processes on 127.0.0.1 by default, or an existing cluster by its scheduler
address (``--scheduler tcp://HOST:8786``; start one with ``dask scheduler`` and ``dask worker``,
README "On a cluster"). dask is imported here only, inside the function, so ``emse3 --help``
and the commands that do not use it never pay its import.

Workers of an existing cluster must run the same emse3 (``pip install -e .`` of this
repository) and see the inputs and the output folder at the same paths as this machine.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

from .errors import UserError, shown

__all__ = ["dask_client", "n_local_workers", "CONNECT_TIMEOUT_S"]

#: seconds to wait for a scheduler given by address, and for its first worker, before giving
#: up (``EMSE3_DASK_TIMEOUT_S`` overrides it)
CONNECT_TIMEOUT_S = 20.0


def _timeout_s() -> float:
    try:
        return max(0.5, float(os.environ.get("EMSE3_DASK_TIMEOUT_S", CONNECT_TIMEOUT_S)))
    except ValueError:
        return CONNECT_TIMEOUT_S


def n_local_workers(requested: int | None, default: int | None = None) -> int:
    """Worker processes of a LocalCluster: ``requested``, 0 for all cores, else ``default``
    (all cores when None)."""
    if requested is None:
        requested = default if default is not None else 0
    if requested > 0:
        return int(requested)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """A ``distributed.Client``: connected to ``scheduler`` (an address such as
    ``tcp://127.0.0.1:8786``), or to a new LocalCluster of ``workers`` processes (one thread
    each, no dashboard, on 127.0.0.1), closed again on exit.

    Raises
    ------
    UserError   the scheduler cannot be reached (one line naming the address), or it has no
        worker within :data:`CONNECT_TIMEOUT_S`.
    """
    import logging

    from distributed import Client, LocalCluster
    if scheduler is not None:
        timeout = _timeout_s()
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as e:
            raise UserError(f"--scheduler {shown(scheduler)}: cannot connect to a Dask scheduler "
                            f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}; "
                            "start one with `dask scheduler` and check the address)") from None
        try:
            try:
                client.wait_for_workers(1, timeout=timeout)
            except (TimeoutError, OSError):
                raise UserError(f"--scheduler {shown(scheduler)}: the scheduler has no worker "
                                f"after {timeout:g} s (start workers with `dask worker "
                                f"{shown(scheduler)}`)") from None
            yield client
        finally:
            client.close()
        return
    import dask
    n = n_local_workers(workers)
    # one thread per worker process: the work is CPU-bound numpy / OpenCV and the processes
    # already use the cores; the environment reaches the spawned workers
    from .interrupts import children_ignore_sigint
    before = dict(os.environ)
    try:
        # without Dask's MALLOC_TRIM_THRESHOLD_ and profiler for the workers (WORKER_CONFIG),
        # and the parent's environment as it was once they run
        with children_ignore_sigint(), dask.config.set(WORKER_CONFIG):
            # (a Ctrl-C reaches the process group: the parent decides)
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None,
                                   # no dashboard; the scheduler's small HTTP server (health,
                                   # metrics) on a free port, not 8787, which another cluster
                                   # may hold
                                   scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                   silence_logs=logging.ERROR)
    finally:
        _restore_environ(before)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()
        _restore_environ(before)      # a nanny that restarted a worker set them again


#: the Dask config of emse3's LocalClusters: a nanny sets ``distributed.nanny.pre-spawn-environ``
#: in its own process's environment before it starts a worker (so in the parent, for a
#: LocalCluster), by default ``MALLOC_TRIM_THRESHOLD_=65536`` among them. The workers would then
#: run with glibc trimming freed memory at once, and :func:`emse3_cli.allocator.retain_freed_memory`
#: leaves a process alone whose environment tunes malloc; every later process the parent starts
#: (the renderer's workers, for one) too: measured, a 60-frame render 26 s -> 95 s after one
#: chunked run in the same process. None unsets it (Dask's own rule); the thread counts stay.
_NANNY_ENV = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}

#: the Dask config of emse3's LocalCluster workers: :data:`_NANNY_ENV`, and no statistical
#: profiler. A Dask worker samples the stack of its running task every 10 ms and keeps each
#: second's call tree for ``distributed.admin.low-level-log-length`` (1000) cycles, so a worker
#: running emse3 tasks grows by ~0.2 MB per second of work for ~17 minutes: measured, peak RSS
#: per 6-frame --fast clip 106.9 -> 116.7 MB over 16 clips on one worker (+0.4 MB a clip),
#: against 104.3 -> 106.4 MB without it (the RSS between clips 95.6 -> 95.7 MB). Nothing of
#: emse3 reads the profile (no dashboard). Workers a user starts (``--scheduler``) take it from
#: their environment: ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False dask worker ...``.
WORKER_CONFIG = {**_NANNY_ENV, "distributed.worker.profile.enabled": False}


def _restore_environ(before: dict) -> None:
    """``os.environ`` back to ``before``: keys added since removed, changed ones reset."""
    for k in set(os.environ) - set(before):
        del os.environ[k]
    for k, v in before.items():
        if os.environ.get(k) != v:
            os.environ[k] = v
