"""The OpenCV PnP peer: exact recovery of T_prev_curr, honest first-order covariance when the 3D
points are exact, flagged failures instead of exceptions, determinism."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from emse3_cli import synth as S
from emse3_cli.geometry import SE3
from emse3_cli.metrics.motion import CHI2_6_95, se3_nees
from emse3_cli.select.pnp import pnp_covariance, pnp_estimate
from emse3_cli.stereo import project

CFG = S.SynthConfig()
CALIB = CFG.camera.calib()


def _data(ratio, seed=0, n=150, sigma=0.0, trial=40):
    T = S.true_motion(CFG.motion, trial, 50)
    d = S.generate_trial(CALIB, T, n, ratio, np.random.default_rng(seed), sigma_px=sigma)
    return T, d


@pytest.mark.parametrize("method", ["magsac", "default"])
@pytest.mark.parametrize("ratio", [0.0, 0.3])
def test_recovers_known_motion_from_noise_free_data(method, ratio):
    T, d = _data(ratio)
    est = pnp_estimate(d.points_prev, d.obs_curr_clean[:, :2], CALIB, method=method, seed=1)
    assert est.converged and est.method == f"pnp-{method}"
    # T_prev_curr, not its inverse
    assert np.abs(est.motion.trans - T.trans).max() < 1e-6
    assert float((est.motion.inverse() @ T).angle()) < 1e-6
    assert est.cov_convention == "rotvec_left" and est.cov.shape == (6, 6)
    assert est.inliers[d.inlier].all()
    assert not est.inliers[~d.inlier].any() or ratio == 0.0 or est.inliers[~d.inlier].mean() < 0.1


def test_covariance_is_consistent_when_the_3d_points_are_exact():
    """Monte Carlo: image noise only -> the first-order covariance gives NEES ~ chi2(6)."""
    T, d = _data(0.0, n=80)
    rng = np.random.default_rng(5)
    sigma = 0.5
    clean = d.obs_curr_clean[:, :2]
    nees = []
    for _ in range(150):
        est = pnp_estimate(d.points_prev, clean + rng.normal(0, sigma, clean.shape), CALIB,
                           method="magsac", seed=0, sigma_px=sigma, threshold_px=3.0)
        nees.append(float(se3_nees(est.motion, est.cov, est.cov_convention, T)))
    nees = np.array(nees)
    assert 5.0 < nees.mean() < 7.2
    assert 0.88 < np.mean(nees < CHI2_6_95) < 0.99


def test_covariance_against_a_numerical_jacobian():
    T, d = _data(0.0, n=40)
    pts = d.points_prev
    def reproj(delta):
        M = SE3.from_rotvec(delta[3:], delta[:3]) @ SE3(T.quat_wxyz, [0, 0, 0])
        M = SE3(M.quat_wxyz, T.trans + delta[:3])
        return project(M.inverse() @ pts, CALIB)[:, :2].ravel()
    h = 1e-6
    J = np.stack([(reproj(h * e) - reproj(-h * e)) / (2 * h) for e in np.eye(6)], -1)
    np.testing.assert_allclose(pnp_covariance(T, pts, CALIB, 0.5), 0.25 * np.linalg.inv(J.T @ J),
                               rtol=1e-4)


def test_failures_are_flagged_not_raised():
    few = pnp_estimate(np.array([[0, 0, 10.0]] * 4), np.zeros((4, 2)), CALIB)
    assert not few.converged and few.diagnostics["failed"] and np.isnan(few.cov).all()
    assert few.inliers.shape == (4,)
    # 30 random points against 30 random pixels: OpenCV's own solvePnPRansac (same seed and
    # parameters) finds no pose with 6 inliers, and the peer says so instead of a motion
    rng = np.random.default_rng(0)
    pts, uv = rng.uniform([-5, -2, 5], [5, 2, 40], (30, 3)), rng.uniform(0, 300, (30, 2))
    junk = pnp_estimate(pts, uv, CALIB, method="default", seed=0)
    K = np.array([[CALIB.f, 0, CALIB.cx], [0, CALIB.f, CALIB.cy], [0, 0, 1.0]])
    cv2.setRNGSeed(0)
    ok, _, _, inl = cv2.solvePnPRansac(pts, uv, K, None, iterationsCount=2000,
                                       reprojectionError=2.0, confidence=0.999,
                                       flags=cv2.SOLVEPNP_ITERATIVE)
    assert not (ok and inl is not None and len(inl) >= 6)
    assert junk.converged is False and junk.diagnostics["failed"]
    assert np.isnan(junk.cov).all() and not junk.inliers.any()
    # the same points with 20 of the 30 pixels made true projections under a known motion:
    # not flagged, that motion recovered and exactly those 20 taken as inliers
    T = S.true_motion(CFG.motion, 40, 50)
    uv[:20] = project(T.inverse() @ pts[:20], CALIB)[:, :2]
    half = pnp_estimate(pts, uv, CALIB, method="default", seed=0)
    assert half.converged and not half.diagnostics.get("failed")
    assert np.abs(half.motion.trans - T.trans).max() < 1e-6
    assert float((half.motion.inverse() @ T).angle()) < 1e-6
    want = np.arange(30) < 20
    reproj = np.linalg.norm(project(T.inverse() @ pts, CALIB)[:, :2] - uv, axis=1)
    assert np.array_equal(half.inliers, want | (reproj < 2.0))
    nan = pnp_estimate(np.full((10, 3), np.nan), np.zeros((10, 2)), CALIB)
    assert nan.diagnostics["failed"]
    with pytest.raises(ValueError, match="unknown"):
        pnp_estimate(np.zeros((10, 3)), np.zeros((10, 2)), CALIB, method="lmeds")


def test_deterministic_for_a_seed():
    T, d = _data(0.5, sigma=0.5, seed=3)
    a = pnp_estimate(d.landmarks.prev, d.obs_curr[:, :2], CALIB, method="default", seed=9)
    b = pnp_estimate(d.landmarks.prev, d.obs_curr[:, :2], CALIB, method="default", seed=9)
    np.testing.assert_array_equal(a.motion.trans, b.motion.trans)
    np.testing.assert_array_equal(a.inliers, b.inliers)
