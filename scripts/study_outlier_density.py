#!/usr/bin/env python3
"""Evidence for the EM outlier density p_O (issue 2): the paper leaves p_O open.

Runs the paper's `em` with each p_O model (seeded among the self-consistent hypotheses, as the
default) on identical synthetic trials (the `emse3 synth` generator and defaults) and prints the mean translation / rotation error (eq. 21, 22, %) and the
failure rate (translation error > 10 %) per outlier ratio, with RANSAC beside it.

    python scripts/study_outlier_density.py [--trials 40] [--workers 2]
"""
from __future__ import annotations

import argparse
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from emse3_cli.hypotheses import generate_hypotheses
from emse3_cli.select import EMConfig, Evidence, run_selector
from emse3_cli.select.em import em_se3
from emse3_cli.chi2 import chi2_quantile
from emse3_cli.synth import SynthConfig, generate_trial, trial_seed, true_motion

VARIANTS = [("hull_box", 1.0), ("robust_box", 4.0), ("robust_box", 8.0), ("inlier_box", 7.0),
            ("inlier_box", 10.0), ("seed_box", 4.0), ("seed_box", 6.0), ("seed_box", 8.0),
            ("seed_box", 12.0)]
RATIOS = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]


def _errors(M, T):
    return (100 * np.linalg.norm(M.trans - T.trans) / np.linalg.norm(T.trans),
            100 * float((M.inverse() @ T).angle()) / float(T.angle()))


def work(args):
    ratio, trial, trials = args
    cfg = SynthConfig()
    ss_data, ss_hyp = trial_seed(cfg.seed, ratio, trial).spawn(2)
    T = true_motion(cfg.motion, trial, trials)
    d = generate_trial(cfg.camera.calib(), T, cfg.landmarks, ratio, np.random.default_rng(ss_data),
                       volume=cfg.volume, motion_cfg=cfg.motion, sigma_px=cfg.pixel_sigma_px)
    H = generate_hypotheses(d.landmarks, cfg.hypotheses, np.random.default_rng(ss_hyp))
    out = {"ransac": _errors(run_selector("ransac", Evidence(d.landmarks, H)).motion, T) + (np.nan,)}
    ok = H.cost < chi2_quantile(0.999, 3 * cfg.sample_size - 6)  # the default seed candidates
    for dens, c in VARIANTS:
        r = em_se3(H.motions, EMConfig(outlier_density=dens, box_sigmas=c), seed_candidates=ok)
        out[f"em {dens}" + ("" if dens == "hull_box" else f" {c:g}")] = _errors(r.mean, T) + (r.p_inlier,)
    return ratio, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    jobs = [(r, t, a.trials) for r in RATIOS for t in range(a.trials)]
    with ProcessPoolExecutor(a.workers) as ex:
        res = list(ex.map(work, jobs, chunksize=4))
    agg = defaultdict(list)
    for r, o in res:
        for k, v in o.items():
            agg[(k, r)].append(v)
    names = ["ransac"] + [k for k in dict.fromkeys(k for k, _ in agg) if k != "ransac"]
    print(f"mean translation / rotation error % (failure rate) [mean p_I], {a.trials} trials per ratio")
    print(f"{'':22s}" + "".join(f"{f'{100 * r:.0f} %':>26s}" for r in RATIOS))
    for k in names:
        cells = []
        for r in RATIOS:
            e = np.array(agg[(k, r)])
            cells.append(f"{e[:, 0].mean():5.2f}/{e[:, 1].mean():5.2f} ({(e[:, 0] > 10).mean():.2f})"
                         + ("" if k == "ransac" else f" [{e[:, 2].mean():.2f}]"))
        print(f"{k:22s}" + "".join(f"{c:>26s}" for c in cells))


if __name__ == "__main__":
    main()
