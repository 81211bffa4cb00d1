#!/usr/bin/env python3
"""How far the disparity-offset estimate sits from a true offset of 0 as the image noise grows.

On the `emse3 synth` default scene (KITTI 00-02 camera, points at 5-60 m, no outliers, the
true motion handed over, so only the estimator is measured), frames of 200 landmarks with
Gaussian noise of sigma px on every image coordinate are fed to
:class:`emse3_cli.offset.OffsetEstimator` exactly as a run does (all points inliers). The true
offset is 0. Prints per sigma the mean, with its standard error, of the frames' own minima
delta_k of two profiles: the first-order HEIV cost's (what the estimator used before;
``OffsetEstimator.first_order_minimum``) and the image-space chi^2's (what it uses: the joint
adjustment of motion, offset and points, :func:`emse3_cli.select.bundle.stereo_bundle_adjust`);
then the combined estimate with its reported sigma.

The HEIV cost is the image-space chi^2 only to first order in the noise; its minimiser moves by
O(sigma^2), towards negative offsets (longer paths). This script is how that bias was measured
(README, "Disparity offset self-calibration").

    python scripts/study_offset_bias.py [--frames 200] [--sigmas 0.05,0.1,0.2,0.3]
"""
from __future__ import annotations

import argparse

import numpy as np

from emse3_cli.offset import OffsetEstimator
from emse3_cli.synth import SynthConfig, generate_trial, true_motion
from emse3_cli.types import Matches


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--landmarks", type=int, default=200)
    ap.add_argument("--sigmas", default="0.05,0.1,0.2,0.3", help="image noise, px")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    print(f"{a.frames} frames of {a.landmarks} landmarks, true offset 0 px, KITTI 00-02 camera")
    print(f"{'sigma px':>9} {'frames':>7} {'first-order delta_k px':>23} "
          f"{'image-space delta_k px':>23} {'estimate px':>12} {'its sigma px':>13}")
    for sigma in (float(s) for s in a.sigmas.split(",")):
        rng = np.random.default_rng(a.seed)
        est = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
        first = []
        for k in range(a.frames):
            T = true_motion(cfg.motion, k, a.frames)
            tr = generate_trial(calib, T, a.landmarks, 0.0, rng, sigma_px=sigma)
            m = Matches(tr.obs_prev, tr.obs_curr, tr.obs_cov, tr.obs_cov)
            d1 = est.first_order_minimum(m, np.ones(len(tr), bool), T, calib)
            if d1 is not None:
                first.append(d1)
            est.update(m, np.ones(len(tr), bool), T, calib, False, 0.0)
        cols = []
        for d in (np.asarray(first), np.asarray(est.d_k)):
            cols.append(f"{d.mean():>+14.4f} ± {d.std() / np.sqrt(len(d)):.4f}")
        print(f"{sigma:>9.3f} {len(est.d_k):>7d} {cols[0]} {cols[1]} {est.value:>+12.4f} "
              f"{est.sigma:>13.4f}")


if __name__ == "__main__":
    main()
