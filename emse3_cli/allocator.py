"""Keep freed memory in the process instead of handing it back to the kernel between frames.

Every frame allocates and frees the same large buffers: an OpenCV image pyramid, the
goodFeaturesToTrack eigenvalue map (1241 x 376 float32, 1.9 MB), numpy temporaries over all
landmarks and hypotheses. glibc's malloc serves a block above its mmap threshold (128 kB at
first) with a fresh ``mmap`` and ``munmap``s it on free, and it trims the top of a heap back
to the kernel above its trim threshold, so the next frame touches new zero pages, each a minor
page fault. Measured on the 2-core machine of issue 11 (KITTI 06, 51 frames, ``emse3 run
--fast``, alternating runs): 146 000 page faults and 1.06 s of system time per command, against
13 900 and 0.42 s with the settings below (``scripts/bench_cli.py``, 5 paired rounds: 0.853x the
CPU per frame, 1.12x the frames per wall second; SIFT 0.915x and 1.11x); one
``cv2.cornerMinEigenVal`` of a KITTI image 14.6 -> 4.0 ms (2700 -> 180 faults a call).

:func:`retain_freed_memory` sets glibc's ``M_MMAP_THRESHOLD`` and ``M_TRIM_THRESHOLD`` to 1 GB
(blocks below that come from the heap, and a heap is not trimmed while less than that is free
at its top) and ``M_TOP_PAD`` to 64 MB (a heap grows in large steps; this also covers the
per-thread arenas of OpenCV's workers and the prefetch thread). The process's resident memory
then stays at its peak (~100 MB for ``emse3 run``) instead of falling between frames. The
results do not depend on it (the same bytes come out). The renderer's workers had the first
two settings of their own since the demo world (0.57 -> 0.46 s per rendered frame); every
command and worker process now takes them from here. Skipped where the C library has no
``mallopt`` (macOS, Windows) and when the user sets a ``MALLOC_*_`` tunable or
``GLIBC_TUNABLES`` in the environment (their choice stands).

:func:`limit_threads` is the other half of what a process does with its cores: the threads
one run may use (``--threads N``), OpenCV's pool and the BLAS pools (OpenBLAS of numpy, of
OpenCV and of scipy, through threadpoolctl) set to N for the run and set back after it; the
pass's own threads (prefetch, the left and right detection) are the pass's
(:func:`emse3_cli.pipeline.run_trackers`, ``threads``). N = 1 is a strictly single-threaded
run, what a pool of one worker per core wants of each task.
"""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager
from typing import Iterator

__all__ = ["retain_freed_memory", "configure_worker_process", "limit_threads", "BLAS_ENV"]

# glibc <malloc.h>
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
#: mallopt parameter -> value, bytes
SETTINGS = {_M_MMAP_THRESHOLD: 1 << 30, _M_TRIM_THRESHOLD: 1 << 30, _M_TOP_PAD: 64 << 20}
_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "GLIBC_TUNABLES")
_done: bool | None = None


def retain_freed_memory() -> bool:
    """Apply :data:`SETTINGS` once per process; True when glibc took all of them."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if not sys.platform.startswith("linux") or any(k in os.environ for k in _ENV):
        return _done
    try:
        import ctypes
        mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    except (ImportError, OSError):       # pragma: no cover - no C library to ask
        return _done
    if mallopt is None:                  # pragma: no cover - not glibc
        return _done
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = all(mallopt(k, v) == 1 for k, v in SETTINGS.items())
    return _done


def configure_worker_process() -> None:
    """A worker process of a pool with one worker per core (``batch``'s and ``run --chunks``'
    tasks, ``synth``'s Dask trials, the renderer's workers): OpenCV single-threaded, as the pool
    already uses the cores, and freed memory kept (:func:`retain_freed_memory`). Results do not
    depend on either."""
    import cv2
    cv2.setNumThreads(1)
    retain_freed_memory()


#: the environment variables the BLAS libraries read when they load (a process started later)
BLAS_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def limit_threads(n: int | None) -> Iterator[None]:
    """OpenCV (``cv2.setNumThreads``) and the BLAS libraries loaded in this process
    (threadpoolctl) at ``n`` threads inside the block, as they were after it; None changes
    nothing (the process's own settings: OpenCV's one thread per core, or the one thread
    :func:`configure_worker_process` gives a worker).

    threadpoolctl is a dependency; where it is missing, the BLAS libraries already loaded keep
    their threads and only the environment variables of :data:`BLAS_ENV` are set to ``n``
    inside the block (a process started in it, a Dask worker, loads its BLAS with ``n``
    threads). Results do not depend on ``n`` (tests/test_threads.py).
    """
    if n is None:
        yield
        return
    n = int(n)
    if n < 1:
        raise ValueError(f"limit_threads: {n} threads (give 1 or more)")
    import cv2
    before = cv2.getNumThreads()
    env = {k: os.environ.get(k) for k in BLAS_ENV}
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        threadpool_limits = None
    blas = None
    cv2.setNumThreads(n)
    try:
        if threadpool_limits is not None:
            blas = threadpool_limits(limits=n)
        else:
            os.environ.update({k: str(n) for k in BLAS_ENV})
        yield
    finally:
        if blas is not None:
            blas.restore_original_limits()
        for k, v in env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        cv2.setNumThreads(before)
