#!/usr/bin/env python3
"""Benchmark of the estimation core (issue 2 targets), printing medians and ratios.

    python scripts/bench_core.py [--repeats 15]

Targets on the 2-core machine: 293 HEIV hypotheses <= 15 ms; `em` <= 5 ms for 293 hypotheses and
flat in the number of landmarks; EM/RANSAC time ratio <= 0.25 at 1000 landmarks. The allocator
keeps freed memory as every ``emse3`` command does (:mod:`emse3_cli.allocator`);
``--system-malloc`` leaves glibc's defaults.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scene import scene  # noqa: E402

from emse3_cli.allocator import retain_freed_memory  # noqa: E402
from emse3_cli.hypotheses import generate_hypotheses  # noqa: E402
from emse3_cli.select import Evidence, run_selector  # noqa: E402


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--eps", type=float, default=0.3, help="outlier ratio of the scene")
    ap.add_argument("--system-malloc", action="store_true",
                    help="glibc's default allocator settings (not those of emse3's commands)")
    args = ap.parse_args()
    kept = False if args.system_malloc else retain_freed_memory()
    print(f"outlier ratio {args.eps}, 293 hypotheses, median of {args.repeats} runs, "
          f"freed memory {'kept' if kept else 'returned (system malloc)'}")
    print(f"{'landmarks':>9} {'heiv(293) ms':>13} {'em ms':>8} {'ransac ms':>10} "
          f"{'em-refine ms':>13} {'em/ransac':>10}")
    rows = []
    for n in (100, 300, 1000, 2000):
        rng = np.random.default_rng(n)
        lms, *_ = scene(rng, n, args.eps)
        t_h = median_ms(lambda: generate_hypotheses(lms, 293, np.random.default_rng(1)), args.repeats)
        H = generate_hypotheses(lms, 293, np.random.default_rng(1))
        t_em = median_ms(lambda: run_selector("em", Evidence(lms, H)), args.repeats)
        t_rs = median_ms(lambda: run_selector("ransac", Evidence(lms, H)), max(3, args.repeats // 3))
        t_er = median_ms(lambda: run_selector("em-refine", Evidence(lms, H), rng=np.random.default_rng(2)),
                         max(3, args.repeats // 3))
        rows.append((n, t_h, t_em, t_rs, t_er))
        print(f"{n:>9} {t_h:>13.2f} {t_em:>8.2f} {t_rs:>10.2f} {t_er:>13.2f} {t_em / t_rs:>10.3f}")
    ems = [r[2] for r in rows]
    print(f"em flatness: max/min over landmarks = {max(ems) / min(ems):.2f}")
    at1000 = [r for r in rows if r[0] == 1000][0]
    print(f"targets: heiv(293) {at1000[1]:.2f} ms (<= 15), em {at1000[2]:.2f} ms (<= 5), "
          f"em/ransac at 1000 = {at1000[2] / at1000[3]:.3f} (<= 0.25)")


if __name__ == "__main__":
    main()
