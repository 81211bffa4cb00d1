"""emse3_cli.offset: the image-space χ² the offset profile is taken from, and what it buys."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from emse3_cli.geometry import SE3
from emse3_cli.offset import OffsetEstimator, image_space_cost
from emse3_cli.stereo import project
from emse3_cli.synth import SynthConfig, generate_trial, true_motion
from emse3_cli.types import Matches, StereoCalib

CALIB = StereoCalib(707.0, 600.0, 185.0, 0.54, 1226, 370)


def _quads(rng, motion, n, noise_px, offset_px):
    """Static points seen at t-1 and t, anisotropic image covariances of their own per feature;
    measured disparities short by ``offset_px`` (x_r shifted right)."""
    pc = np.column_stack([rng.uniform(-12, 12, n), rng.uniform(-2, 2, n), rng.uniform(4, 45, n)])
    obs = [project(motion @ pc, CALIB), project(pc, CALIB)]
    a = rng.uniform(0.5, 2.0, (2, n, 2, 2)) * noise_px     # (side, n, feature, axis)
    rho = rng.uniform(-0.6, 0.6, (2, n, 2))
    cov = np.zeros((2, n, 2, 2, 2))
    cov[..., 0, 0], cov[..., 1, 1] = a[..., 0] ** 2, a[..., 1] ** 2
    cov[..., 0, 1] = cov[..., 1, 0] = rho * a[..., 0] * a[..., 1]   # (side, n, feature, 2, 2)
    for s in range(2):
        for j in range(2):
            L = np.linalg.cholesky(cov[s][:, j])
            obs[s][:, 2 * j:2 * j + 2] += (L @ rng.normal(size=(n, 2, 1)))[..., 0]
        obs[s][:, 2] += offset_px
    return Matches(obs[0], obs[1], cov[0], cov[1])


def _scipy_cost(m: Matches, motion: SE3, offset_px: float) -> float:
    """The same χ² by scipy's least_squares, one point at a time, from the left feature's ray at
    10 m (nothing shared with the module but the camera model)."""
    R, t = motion.rotation, motion.trans
    f, cx, cy, b = CALIB.f, CALIB.cx, CALIB.cy, CALIB.baseline
    total = 0.0
    for i in range(len(m)):
        whiten = [np.linalg.cholesky(np.linalg.inv(c)).T
                  for c in (m.cov_prev[i, 0], m.cov_prev[i, 1], m.cov_curr[i, 0], m.cov_curr[i, 1])]

        def res(P, i=i, whiten=whiten):
            out = []
            for obs, Q in ((m.prev[i], P), (m.curr[i], R.T @ (P - t))):
                pred = [f * Q[0] / Q[2] + cx, f * Q[1] / Q[2] + cy,
                        f * (Q[0] - b) / Q[2] + cx + offset_px, f * Q[1] / Q[2] + cy]
                out.append(obs[:2] - pred[:2])
                out.append(obs[2:] - pred[2:])
            return np.concatenate([w @ r for w, r in zip(whiten, out)])

        x0 = np.array([(m.prev[i, 0] - cx) / f, (m.prev[i, 1] - cy) / f, 1.0]) * 10.0
        sol = least_squares(res, x0, xtol=1e-14, ftol=1e-14, gtol=1e-14)
        total += float(sol.fun @ sol.fun)
    return total


def test_image_space_cost_equals_a_per_point_least_squares_fit():
    rng = np.random.default_rng(3)
    truth = SE3.from_rotvec([0.004, -0.02, 0.003], [0.05, -0.02, 0.9])
    m = _quads(rng, truth, 40, 0.3, 0.4)
    # hypotheses off the truth in motion and offset: the cost is of the quads under each
    hyps = SE3.stack([truth, SE3.from_rotvec([0.0, -0.018, 0.0], [0.0, 0.0, 0.95]), truth])
    offsets = np.array([0.4, 0.1, 0.8])
    got = image_space_cost(m, hyps, offsets, CALIB, iterations=8)
    assert got.shape == (3, len(m))
    want = [_scipy_cost(m, hyps[k], offsets[k]) for k in range(3)]
    np.testing.assert_allclose(got.sum(axis=1), want, rtol=1e-7)
    # the default, one Gauss-Newton step, is within 1e-3 of the χ², and its three-point parabola
    # in δ (what the estimator takes) has the converged one's minimum to 1e-3 px
    np.testing.assert_allclose(image_space_cost(m, hyps, offsets, CALIB).sum(axis=1), want,
                               rtol=1e-3)
    xs = np.array([0.2, 0.4, 0.6])
    three = SE3.stack([truth] * 3)

    def minimum(E):
        return xs[1] - (E[2] - E[0]) / (2 * (E[0] - 2 * E[1] + E[2])) * (xs[2] - xs[1])

    one = image_space_cost(m, three, xs, CALIB).sum(axis=1)
    eight = image_space_cost(m, three, xs, CALIB, iterations=8).sum(axis=1)
    assert abs(minimum(one) - minimum(eight)) < 1e-3, (minimum(one), minimum(eight))
    assert abs(minimum(eight) - 0.4) < 0.1          # near the injected offset


@pytest.mark.parametrize("offset", [0.0, 0.4])
def test_offset_estimate_is_not_pulled_by_the_image_noise(offset):
    """200-landmark frames of the synth scene (KITTI camera, points at 5-60 m) with 0.3 px noise,
    the true motion handed over: the offset comes back within 0.02 px. The first-order HEIV
    profile the estimator used before settled 0.07 px low here (scripts/study_offset_bias.py)."""
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    rng = np.random.default_rng(0)
    est = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
    frames = 60
    for k in range(frames):
        T = true_motion(cfg.motion, k, frames)
        tr = generate_trial(calib, T, 200, 0.0, rng, sigma_px=0.3)
        op, oc = tr.obs_prev.copy(), tr.obs_curr.copy()
        op[:, 2] += offset
        oc[:, 2] += offset
        est.update(Matches(op, oc, tr.obs_cov, tr.obs_cov), np.ones(len(tr), bool), T, calib,
                   False, 0.0)
    assert est.frames > frames // 2
    assert abs(est.value - offset) < 0.02, est.value
    # the same frames' first-order (HEIV cost) minima: the bias this removes is there to see
    assert np.mean(est.d_first_order) < offset - 0.04, np.mean(est.d_first_order)
