#!/usr/bin/env python3
"""Why a first-order covariance of a stereo refit is over-confident, and what fixes it (issue 3).

On the `emse3 synth` default scene (no outliers, true inliers only, so selection plays no part),
fits each trial three ways and prints the mean NEES (6 dof: 6 is honest), the share below the
chi2(6) 95 % quantile, and the mean along-track error (% of the motion; negative = too short):

1. plain HEIV with the covariances of eq. 16-17 at the measured disparities;
2. the same on bias-corrected points (second-order triangulation bias removed);
3. HEIV with the covariances re-evaluated at the fused points (what em-refine does);
4. the two-view bundle adjustment on the image-space cost (``select.bundle``), from 3.

    python scripts/study_nees.py [--trials 200] [--sigma 0.5]
"""
from __future__ import annotations

import argparse

import numpy as np

from emse3_cli.geometry import SE3
from emse3_cli.hypotheses import heiv_fit
from emse3_cli.metrics.motion import CHI2_6_95
from emse3_cli.select.bundle import stereo_bundle_adjust
from emse3_cli.stereo import covariances_at_fused_points, landmarks_from_observations
from emse3_cli.synth import SynthConfig, generate_trial, trial_seed, true_motion


def _score(fit, T: SE3):
    e = np.r_[fit.motion.trans - T.trans, (fit.motion @ T.inverse()).rotvec()]
    along = (fit.motion.trans - T.trans) @ T.trans / (T.trans @ T.trans)
    return float(e @ np.linalg.solve(fit.cov, e)), 100.0 * float(along)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--sigma", type=float, default=0.5, help="pixel noise, px")
    a = ap.parse_args()
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    out = {k: [] for k in ("plain", "bias-corrected", "fused covariances", "bundle adjustment")}
    for k in range(a.trials):
        T = true_motion(cfg.motion, k % cfg.trials, cfg.trials)
        d = generate_trial(calib, T, cfg.landmarks, 0.0,
                           np.random.default_rng(trial_seed(cfg.seed, 0.0, k)), volume=cfg.volume,
                           motion_cfg=cfg.motion, sigma_px=a.sigma)
        lms = d.landmarks
        plain = heiv_fit(lms)
        out["plain"].append(_score(plain, T))
        bc = landmarks_from_observations(d.obs_prev, d.obs_cov, d.obs_curr, d.obs_cov, calib,
                                         bias_correction=True)
        out["bias-corrected"].append(_score(heiv_fit(bc), T))
        fit = plain
        for _ in range(2):
            fit = heiv_fit(covariances_at_fused_points(lms, fit.motion), start=fit.motion)
        out["fused covariances"].append(_score(fit, T))
        out["bundle adjustment"].append(_score(stereo_bundle_adjust(
            d.obs_prev, d.obs_curr, d.obs_cov, d.obs_cov, fit.motion, calib), T))
    print(f"{a.trials} trials, {cfg.landmarks} landmarks, z {cfg.volume.z_m} m, sigma {a.sigma} px")
    print(f"{'':20s}{'NEES mean':>10s}{'< chi2 95%':>12s}{'along-track %':>15s}")
    for k, v in out.items():
        v = np.array(v)
        print(f"{k:20s}{v[:, 0].mean():10.2f}{(v[:, 0] < CHI2_6_95).mean():12.2f}{v[:, 1].mean():15.3f}")


if __name__ == "__main__":
    main()
