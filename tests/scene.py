"""A small seeded stereo scene for the core tests: uniform points, a known motion, pixel noise."""
from __future__ import annotations

import numpy as np

from emse3_cli.geometry import SE3
from emse3_cli.stereo import project, triangulate
from emse3_cli.types import Landmarks, StereoCalib

KITTI = StereoCalib(707.0912, 601.8873, 183.1104, 0.53716, 1226, 370)


def random_motion(rng: np.random.Generator) -> SE3:
    return SE3.from_rotvec(rng.normal(0, 0.03, 3), rng.normal(0, 0.3, 3) + [0.0, 0.0, 1.0])


def scene(rng: np.random.Generator, n: int = 200, eps: float = 0.0, sigma: float = 0.5,
          cov_sigma: float | None = None, z=(5.0, 50.0), motion: SE3 | None = None):
    """Landmarks for T_prev_curr = motion with a share ``eps`` of outliers (own random motions).

    Returns (Landmarks, true motion, inlier mask, prev obs (n,4), curr obs (n,4)).
    """
    cov_sigma = sigma if cov_sigma is None else cov_sigma
    P = np.c_[rng.uniform(-15, 15, n), rng.uniform(-2, 2, n), rng.uniform(z[0], z[1], n)]
    T = random_motion(rng) if motion is None else motion
    curr = T.inverse().apply(P)
    n_out = int(round(eps * n))
    To = SE3.from_rotvec(rng.normal(0, 0.1, (n_out, 3)), rng.normal(0, 1.5, (n_out, 3)))
    curr[:n_out] = To.apply(curr[:n_out][:, None, :])[:, 0]
    obs_p = project(P, KITTI) + rng.normal(0, sigma, (n, 4))
    obs_c = project(curr, KITTI) + rng.normal(0, sigma, (n, 4))
    obs_p[:, 3] = obs_p[:, 1]
    obs_c[:, 3] = obs_c[:, 1]
    c = np.tile(np.eye(2) * cov_sigma ** 2, (n, 2, 1, 1))
    y, cy = triangulate(obs_p, c, KITTI)
    x, cx = triangulate(obs_c, c, KITTI)
    inl = np.arange(n) >= n_out
    return Landmarks(y, x, cy, cx), T, inl, obs_p, obs_c
