"""emse3_cli.select.bundle: the two-view stereo bundle adjustment the refine selectors end with."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from emse3_cli.geometry import SE3
from emse3_cli.hypotheses import generate_hypotheses, heiv_fit
from emse3_cli.select import Evidence, SelectConfig, run_selector
from emse3_cli.select.bundle import stereo_bundle_adjust
from emse3_cli.select.config import RefineConfig
from emse3_cli.stereo import covariances_at_fused_points, landmarks_from_observations, project
from emse3_cli.synth import SynthConfig, generate_trial, trial_seed, true_motion

from test_offset import CALIB, _quads

MOTION = SE3.from_rotvec(np.array([0.01, -0.03, 0.005]), np.array([0.05, -0.02, 0.9]))


def _whitened_residuals(m, R, t, P):
    """All quads' whitened image residuals for points P (N, 3) in the t-1 left camera and the
    motion (R, t) = T_prev_curr, written from the camera model alone: the left feature (x, y)
    with its 2x2 covariance, the right feature's x with its variance (eq. 15 reads no y_r)."""
    f, cx, cy, b = CALIB.f, CALIB.cx, CALIB.cy, CALIB.baseline
    out = []
    for obs, cov, Q in ((m.prev, m.cov_prev, P), (m.curr, m.cov_curr, (P - t) @ R)):
        left = obs[:, :2] - np.stack([f * Q[:, 0] / Q[:, 2] + cx, f * Q[:, 1] / Q[:, 2] + cy], -1)
        L = np.linalg.cholesky(np.linalg.inv(cov[:, 0]))       # W = L L^T
        out.append(np.einsum("nji,nj->ni", L, left))
        right = obs[:, 2] - (f * (Q[:, 0] - b) / Q[:, 2] + cx)
        out.append((right / np.sqrt(cov[:, 1, 0, 0]))[:, None])
    return np.concatenate(out, axis=1).ravel()


def _exp(phi):
    return SE3.from_rotvec(phi, np.zeros(3)).rotation


def _start_points(m):
    """The t-1 stereo triangulation of each quad (N, 3), m: scipy's start."""
    z0 = CALIB.f * CALIB.baseline / (m.prev[:, 0] - m.prev[:, 2])
    return np.column_stack([(m.prev[:, 0] - CALIB.cx) * z0 / CALIB.f,
                            (m.prev[:, 1] - CALIB.cy) * z0 / CALIB.f, z0])


def _fd_jacobian(res, x, n_global):
    """Central-difference Jacobian of ``res`` at x: steps of 1e-6 on the first ``n_global``
    unknowns, 1e-6 times max(1, |x_k|) on the point coordinates after them."""
    J = np.empty((res(x).size, x.size))
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = 1e-6 * (1.0 if k < n_global else max(1.0, abs(x[k])))
        J[:, k] = (res(x + e) - res(x - e)) / (2 * e[k])
    return J


def test_bundle_adjustment_equals_a_dense_least_squares_over_motion_and_points():
    """The same minimum as scipy's least_squares on all 6 + 3N unknowns at once (no Schur
    complement, Euclidean points), and the covariance equal to the motion block of the inverse
    of the full finite-difference J^T J there."""
    rng = np.random.default_rng(3)
    m = _quads(rng, MOTION, 30, 0.4, 0.0)
    start = SE3.from_rotvec(MOTION.rotvec() + 2e-3, MOTION.trans + 0.01)
    fit = stereo_bundle_adjust(m.prev, m.curr, m.cov_prev, m.cov_curr, start, CALIB, tol=1e-12,
                               max_iter=30)
    R0, t0 = start.rotation, start.trans
    P0 = _start_points(m)

    def res(x):   # x = (δt, δφ, P): R = Exp(δφ) R0, t = t0 + δt
        return _whitened_residuals(m, _exp(x[3:6]) @ R0, t0 + x[:3], x[6:].reshape(-1, 3))

    sol = least_squares(res, np.r_[np.zeros(6), P0.ravel()], xtol=1e-15, ftol=1e-15,
                        gtol=1e-15)
    R, t = _exp(sol.x[3:6]) @ R0, t0 + sol.x[:3]
    assert fit.n == 30
    assert fit.cost == pytest.approx(float(sol.fun @ sol.fun), rel=1e-9)
    np.testing.assert_allclose(fit.motion.trans, t, atol=1e-9)
    np.testing.assert_allclose(fit.motion.rotation, R, atol=1e-10)
    # the covariance: around the solution, with its own (δt, δφ) perturbation
    P = sol.x[6:].reshape(-1, 3)

    def res_at(x):   # x = (δt, δφ about the solution, P)
        return _whitened_residuals(m, _exp(x[3:6]) @ R, t + x[:3], x[6:].reshape(-1, 3))

    J = _fd_jacobian(res_at, np.r_[np.zeros(6), P.ravel()], 6)
    cov = np.linalg.inv(J.T @ J)[:6, :6]
    np.testing.assert_allclose(fit.cov, cov, rtol=2e-4, atol=1e-14)


def test_offset_profile_equals_a_dense_least_squares_newton_step():
    """With ``estimate_offset``: at the minimum over motion and points (δ = 0), the offset's
    Newton step and variance equal those of the full problem in all 7 + 3N unknowns (scipy's
    least_squares minimum at δ = 0, its finite-difference J^T J and gradient, x_r of both
    frames predicted at π_r(P) + δ); the motion is the plain adjustment's."""
    rng = np.random.default_rng(5)
    m = _quads(rng, MOTION, 40, 0.3, 0.35)        # measured disparities 0.35 px short
    start = SE3.from_rotvec(MOTION.rotvec() + 1e-3, MOTION.trans + 0.01)
    fit = stereo_bundle_adjust(m.prev, m.curr, m.cov_prev, m.cov_curr, start, CALIB, tol=1e-12,
                               max_iter=30, estimate_offset=True)
    plain = stereo_bundle_adjust(m.prev, m.curr, m.cov_prev, m.cov_curr, start, CALIB,
                                 tol=1e-12, max_iter=30)
    np.testing.assert_array_equal(fit.motion.trans, plain.motion.trans)
    np.testing.assert_array_equal(fit.cov, plain.cov)
    R0, t0 = start.rotation, start.trans
    P0 = _start_points(m)

    def shifted(d):     # the observations with δ taken out of both x_r
        prev, curr = m.prev.copy(), m.curr.copy()
        prev[:, 2] -= d
        curr[:, 2] -= d
        return type(m)(prev, curr, m.cov_prev, m.cov_curr)

    def res(x):   # x = (δt, δφ, δ, P)
        return _whitened_residuals(shifted(x[6]), _exp(x[3:6]) @ R0, t0 + x[:3],
                                   x[7:].reshape(-1, 3))

    sol = least_squares(lambda y: res(np.r_[y[:6], 0.0, y[6:]]), np.r_[np.zeros(6), P0.ravel()],
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    x0 = np.r_[sol.x[:6], 0.0, sol.x[6:]]
    assert fit.cost == pytest.approx(float(sol.fun @ sol.fun), rel=1e-9)
    J = _fd_jacobian(res, x0, 7)
    full = np.linalg.inv(J.T @ J)
    newton = -full @ (J.T @ res(x0))
    assert fit.offset_var == pytest.approx(full[6, 6], rel=2e-4)
    assert fit.offset == pytest.approx(newton[6], rel=2e-4)
    # one step from 0 lands near the injected offset
    assert abs(fit.offset - 0.35) < 3 * np.sqrt(fit.offset_var), (fit.offset, fit.offset_var)


def test_bundle_adjustment_drops_points_behind_the_camera_and_needs_three():
    rng = np.random.default_rng(4)
    m = _quads(rng, MOTION, 12, 0.3, 0.0)
    # a start that puts the first point behind the t camera (0.9 m forward, point at 4-45 m):
    # pull its t-1 measurement to 0.5 m depth, which the 0.9 m forward motion passes
    prev = m.prev.copy()
    prev[0, 2] = prev[0, 0] - CALIB.f * CALIB.baseline / 0.5
    fit = stereo_bundle_adjust(prev, m.curr, m.cov_prev, m.cov_curr, MOTION, CALIB)
    assert fit.n == 11
    with pytest.raises(ValueError, match="at least 3"):
        stereo_bundle_adjust(prev[:3], m.curr[:3], m.cov_prev[:3], m.cov_curr[:3],
                             SE3.from_rotvec(np.zeros(3), np.array([0, 0, 60.0])), CALIB)


def _synth_fits(trials: int, sigma_px: float):
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    along = {"fused": [], "ba": []}
    nees = {"fused": [], "ba": []}
    for k in range(trials):
        T = true_motion(cfg.motion, k % cfg.trials, cfg.trials)
        d = generate_trial(calib, T, cfg.landmarks, 0.0,
                           np.random.default_rng(trial_seed(cfg.seed, 0.0, k)), volume=cfg.volume,
                           motion_cfg=cfg.motion, sigma_px=sigma_px)
        fit = heiv_fit(d.landmarks)
        for _ in range(2):
            fit = heiv_fit(covariances_at_fused_points(d.landmarks, fit.motion), start=fit.motion)
        ba = stereo_bundle_adjust(d.obs_prev, d.obs_curr, d.obs_cov, d.obs_cov, fit.motion, calib)
        for name, f in (("fused", fit), ("ba", ba)):
            along[name].append(100 * (f.motion.trans - T.trans) @ T.trans / (T.trans @ T.trans))
            e = np.r_[f.motion.trans - T.trans, (f.motion @ T.inverse()).rotvec()]
            nees[name].append(e @ np.linalg.solve(f.cov, e))
    return ({k: np.array(v) for k, v in along.items()}, {k: np.array(v) for k, v in nees.items()})


def test_bundle_adjustment_removes_the_fused_refits_along_track_bias():
    """On the synthetic scene of `emse3 synth` (5-60 m, 0.5 px, true inliers only) the HEIV refit
    with fused-point covariances comes out ~0.15 % long along the track, paired against the
    image-space refit of the same trials (17 standard errors); the image-space refit's own mean
    is within 2.5 standard errors of zero and its NEES is honest (6 dof)."""
    along, nees = _synth_fits(100, 0.5)
    diff = along["fused"] - along["ba"]
    se = diff.std(ddof=1) / np.sqrt(diff.size)
    assert diff.mean() > 0.1 and diff.mean() > 8 * se
    assert abs(along["ba"].mean()) < 2.5 * along["ba"].std(ddof=1) / np.sqrt(along["ba"].size)
    assert 5.0 < nees["ba"].mean() < 7.5


def _scene(k: int, n: int, outliers: float, seed: int):
    """One synthetic frame of the `emse3 synth` scene (0.5 px): (trial, landmarks with their
    observations, 293 hypotheses, calib)."""
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    d = generate_trial(calib, true_motion(cfg.motion, k, cfg.trials), n, outliers,
                       np.random.default_rng(seed), volume=cfg.volume, motion_cfg=cfg.motion,
                       sigma_px=0.5)
    lms = landmarks_from_observations(d.obs_prev, d.obs_cov, d.obs_curr, d.obs_cov, calib)
    return d, lms, generate_hypotheses(lms, 293, np.random.default_rng(0)), calib


def test_refine_selectors_end_with_the_bundle_adjustment():
    """em-refine's motion and covariance are the image-space refit of its own inlier quads when
    the landmarks carry their observations, and the HEIV refit with ``bundle_adjust: false``."""
    d, lms, hyps, calib = _scene(1, 200, 0.2, 11)
    est = run_selector("em-refine", Evidence(lms, hyps), rng=np.random.default_rng(1))
    inl = est.inliers
    ba = stereo_bundle_adjust(d.obs_prev[inl], d.obs_curr[inl], d.obs_cov[inl], d.obs_cov[inl],
                              est.motion, calib)
    np.testing.assert_allclose(est.motion.trans, ba.motion.trans, atol=1e-7)
    np.testing.assert_allclose(est.cov, ba.cov, rtol=1e-4)
    off = SelectConfig(refine=RefineConfig(bundle_adjust=False))
    heiv = run_selector("em-refine", Evidence(lms, hyps), config=off, rng=np.random.default_rng(1))
    assert np.array_equal(heiv.inliers, inl)
    assert np.linalg.norm(heiv.motion.trans - est.motion.trans) > 1e-5
    # the landmarks without their observations (an API user's own) keep the HEIV refit
    bare = type(lms)(lms.prev, lms.curr, lms.cov_prev, lms.cov_curr,
                     type(lms.noise)(lms.noise.cov_prev, lms.noise.cov_curr, calib))
    np.testing.assert_array_equal(
        run_selector("em-refine", Evidence(bare, hyps), rng=np.random.default_rng(1)).motion.trans,
        heiv.motion.trans)


def test_refine_keeps_the_heiv_refit_when_the_bundle_adjustment_disagrees_with_it():
    """Observations that no longer match the landmarks (every curr x shifted by 3 px: a yaw of
    ~0.25 deg, tens of sigmas) move the image-space refit far from the HEIV refit; em-refine then
    keeps HEIV's motion and covariance instead of trusting the other minimum."""
    d, lms, hyps, calib = _scene(2, 150, 0.1, 12)
    shifted = d.obs_curr.copy()
    shifted[:, [0, 2]] += 3.0
    moved = type(lms)(lms.prev, lms.curr, lms.cov_prev, lms.cov_curr,
                      type(lms.noise)(lms.noise.cov_prev, lms.noise.cov_curr, calib,
                                      d.obs_prev, shifted))
    est = run_selector("em-refine", Evidence(moved, hyps), rng=np.random.default_rng(1))
    off = SelectConfig(refine=RefineConfig(bundle_adjust=False))
    heiv = run_selector("em-refine", Evidence(lms, hyps), config=off, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(est.motion.trans, heiv.motion.trans)
    np.testing.assert_array_equal(est.cov, heiv.cov)
    inl = est.inliers
    ba = stereo_bundle_adjust(d.obs_prev[inl], shifted[inl], d.obs_cov[inl], d.obs_cov[inl],
                              est.motion, calib)
    e = np.r_[ba.motion.trans - heiv.motion.trans, (ba.motion @ heiv.motion.inverse()).rotvec()]
    assert e @ np.linalg.solve(heiv.cov, e) > 100


def test_the_gate_drops_a_far_mismatch_the_3d_covariances_cannot_see():
    """A temporal mismatch at 1.3 px of disparity (300 m), its t feature 25 px off its true
    bearing, passes HEIV's 3-D χ² gate (two covariances hundreds of metres long along two rays:
    its 3-D χ² stays near 5 for any such shift) yet dominates the image-space cost; the gate
    drops it, and the fit equals the fit of the clean quads it keeps."""
    rng = np.random.default_rng(8)
    m = _quads(rng, MOTION, 40, 0.3, 0.0)
    far = np.array([[45.0, -3.0, 300.0]])
    bad_prev, bad_curr = project(MOTION @ far, CALIB), project(far, CALIB)
    bad_curr[:, [0, 2]] -= 25.0
    prev, curr = np.vstack([m.prev, bad_prev]), np.vstack([m.curr, bad_curr])
    c1 = np.zeros((1, 2, 2, 2))
    c1[:, :, 0, 0] = c1[:, :, 1, 1] = 0.3   # px², both features
    cp, cc = np.concatenate([m.cov_prev, c1]), np.concatenate([m.cov_curr, c1])
    lms = landmarks_from_observations(prev, cp, curr, cc, CALIB)
    last = lms.subset(np.array([40]))
    r = last.prev - MOTION.apply(last.curr)
    S = last.cov_prev + MOTION.rotation @ last.cov_curr @ MOTION.rotation.T
    assert float(r[0] @ np.linalg.solve(S[0], r[0])) < RefineConfig().gate_chi2
    gated = stereo_bundle_adjust(prev, curr, cp, cc, MOTION, CALIB,
                                 gate_chi2=RefineConfig().gate_chi2)
    ok = gated.used[:40]
    assert not gated.used[40] and ok.sum() >= 38   # χ²_3 99 %: a clean quad may fail it
    clean = stereo_bundle_adjust(m.prev[ok], m.curr[ok], m.cov_prev[ok], m.cov_curr[ok], MOTION,
                                 CALIB)
    np.testing.assert_allclose(gated.motion.trans, clean.motion.trans, atol=1e-7)
    loose = stereo_bundle_adjust(prev, curr, cp, cc, MOTION, CALIB)
    assert loose.cost > 10 * clean.cost   # ungated, the one quad pulls the motion by centimetres
    assert np.linalg.norm(loose.motion.trans - clean.motion.trans) > 0.02


def test_em_refine_stops_em_early_for_the_same_refit():
    """em-refine's EM-SE(3) stops at ``refine.em_tol`` (1e-4) instead of em.tol (1e-9): fewer
    iterations, and the refit it starts lands on the same motion and inliers, on frames with
    0-40 % outliers."""
    tight = SelectConfig(refine=RefineConfig(em_tol=1e-9))
    fewer = 0
    for k, outliers in enumerate((0.0, 0.2, 0.4)):
        d, lms, hyps, calib = _scene(k, 200, outliers, 20 + k)
        est = run_selector("em-refine", Evidence(lms, hyps), rng=np.random.default_rng(1))
        ref = run_selector("em-refine", Evidence(lms, hyps), config=tight, rng=np.random.default_rng(1))
        assert np.array_equal(est.inliers, ref.inliers)
        np.testing.assert_allclose(est.motion.trans, ref.motion.trans, atol=1e-9)
        np.testing.assert_allclose(est.motion.rotation, ref.motion.rotation, atol=1e-10)
        fewer += est.iterations < ref.iterations
    assert fewer == 3
