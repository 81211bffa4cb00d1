#!/usr/bin/env python
"""Render time per frame of two presets, interleaved in one process (same load for both).

Renders frames ``--start, --start + --step, ...`` (``--frames`` of them) of each preset in turn,
one process, no workers, and prints each preset's median seconds per frame, the ratio of the
medians and ``os.getloadavg()`` (the machine's load beside the timing).

Usage::

    python scripts/bench_render.py [--presets demo hard] [--frames 6] [--start 40] [--step 7]
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from emse3_cli.render import Renderer, preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs=2, default=["demo", "hard"])
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--start", type=int, default=40)
    ap.add_argument("--step", type=int, default=7)
    a = ap.parse_args()
    rs = {p: Renderer(preset(p)) for p in a.presets}
    times: dict[str, list[float]] = {p: [] for p in a.presets}
    load0 = os.getloadavg()
    for i in range(a.frames):
        k = a.start + i * a.step
        for p, r in rs.items():
            t0 = time.perf_counter()
            r.frame(k)
            times[p].append(time.perf_counter() - t0)
    med = {p: float(np.median(v)) for p, v in times.items()}
    for p in a.presets:
        print(f"{p}: median {med[p]:.2f} s per frame over {a.frames} frames "
              f"(min {min(times[p]):.2f}, max {max(times[p]):.2f})")
    p0, p1 = a.presets
    print(f"ratio {p1}/{p0}: {med[p1] / med[p0]:.2f}; load average before "
          f"{load0[0]:.2f}, after {os.getloadavg()[0]:.2f} (1 min)")


if __name__ == "__main__":
    main()
