"""allocator.retain_freed_memory: freed large blocks are reused, not faulted in again.

Each check runs in a fresh interpreter (the settings are per process, and the test process's
own allocator must not change under the other tests). The property: a 40 MB buffer, above
glibc's largest dynamic mmap threshold (32 MB), is a fresh mmap on every allocation by default,
so writing it faults its pages in each time (at least 20: 2 MB pages where the kernel gives
transparent huge pages, 10 240 of 4 kB where not; 531 here); with the settings the second and
later allocations reuse the heap's pages and fault (almost) nothing.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from emse3_cli import allocator

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")

_PROBE = r"""
import json, resource, sys
import numpy as np
from emse3_cli.allocator import retain_freed_memory
def faults(n=6, size=40 << 20):
    out = []
    for _ in range(n):
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        a = np.empty(size, np.uint8)
        a[::4096] = 1                 # touch every page
        del a
        out.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
    return out
before = faults()
applied = retain_freed_memory()
print(json.dumps({"applied": applied, "again": retain_freed_memory(), "before": before,
                  "after": faults()}))
"""


def _probe(env_extra: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    env.update(env_extra or {})
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout)


def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    r = _probe()
    if not r["applied"]:
        pytest.skip("this C library has no glibc mallopt")
    assert r["again"] is True                       # once per process, the same answer
    fresh = min(r["before"][1:])
    assert fresh >= 20                               # default: every allocation faults anew
    assert r["after"][0] >= 0.5 * fresh              # the heap grows once ...
    assert max(r["after"][1:]) <= max(2, 0.02 * fresh)   # ... and its pages are reused after


def test_a_users_malloc_tunable_is_left_alone():
    r = _probe({"MALLOC_TRIM_THRESHOLD_": "131072"})
    assert r["applied"] is False
    assert min(r["after"][1:]) >= 20                 # glibc's own behaviour stands


def _worker_probe():
    import os

    from emse3_cli import allocator
    return ({k: os.environ.get(k) for k in ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS")},
            allocator.retain_freed_memory())


@pytest.mark.skipif(any(k in os.environ for k in allocator._ENV),
                    reason="this environment tunes malloc itself")
def test_a_local_cluster_leaves_the_environment_and_its_workers_keep_freed_memory():
    """emse3's LocalCluster (batch, run --chunks, synth), two real worker processes on
    127.0.0.1: Dask's nanny writes ``distributed.nanny.pre-spawn-environ`` into its own process's
    environment before it starts a worker, MALLOC_TRIM_THRESHOLD_=65536 among them; the workers
    would then skip the allocator settings, and so would every process the parent starts later.
    Here the workers get Dask's thread counts but not the malloc setting, so they keep freed
    memory, and the parent's environment is unchanged while the cluster runs and after."""
    from emse3_cli.cluster import dask_client
    before = dict(os.environ)
    with dask_client(workers=2) as client:
        during = dict(os.environ)
        out = list(client.run(_worker_probe).values())
    assert during == before and dict(os.environ) == before
    assert len(out) == 2
    for env, kept in out:
        assert env == {"MALLOC_TRIM_THRESHOLD_": None, "OMP_NUM_THREADS": "1"}, env
        assert kept is True
