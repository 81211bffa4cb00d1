"""The sliding-window bundle adjustment (pipeline/window.py, issue 30): its solve against an
independent one (scipy least_squares on the same factors), a rendered clip where it must beat
the frame-to-frame pipeline, and K = 0 leaving the config as it was."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from emse3_cli.config import to_dict
from emse3_cli.errors import UserError
from emse3_cli.jobs.resume import refuse_windowed
from emse3_cli.pipeline import RunConfig, run_trackers
from emse3_cli.pipeline.config import WindowConfig
from emse3_cli.pipeline.window import (FrameObservations, WindowSmoother, from_gtsam_cov,
                                       to_gtsam_cov)
from emse3_cli.types import StereoCalib

from conftest import assert_one_line_error

CALIB = StereoCalib(f=700.0, cx=600.0, cy=180.0, baseline=0.5, width=1200, height=370)


def _T(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _se3_log(T: np.ndarray) -> np.ndarray:
    """gtsam's Pose3.Logmap, written out: (ω, V(ω)⁻¹ t), rotation first."""
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    th = np.linalg.norm(w)
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-9:
        Vinv = np.eye(3) - 0.5 * W
    else:
        Vinv = (np.eye(3) - 0.5 * W
                + (1 - th * np.sin(th) / (2 * (1 - np.cos(th)))) / th ** 2 * W @ W)
    return np.concatenate([w, Vinv @ T[:3, 3]])


def _project(T_wc: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(x_l, y_l, x_r, y_r) of world points P (M, 3) seen from camera pose T_wc."""
    Tcw = np.linalg.inv(T_wc)
    p = P @ Tcw[:3, :3].T + Tcw[:3, 3]
    c = CALIB
    xl = c.f * p[:, 0] / p[:, 2] + c.cx
    y = c.f * p[:, 1] / p[:, 2] + c.cy
    xr = c.f * (p[:, 0] - c.baseline) / p[:, 2] + c.cx
    return np.stack([xl, y, xr, y], axis=1)


def _scene(seed=3, frames=4, points=40, sigma_px=0.3):
    """Known poses (1 m forward a frame, turning), points seen by every frame, noisy stereo
    observations (σ known) and noisy frame-to-frame motions with their covariance."""
    rng = np.random.default_rng(seed)
    poses = [np.eye(4)]
    for k in range(1, frames):
        poses.append(poses[-1] @ _T([0.0, 0.02, 0.005], [0.05, 0.0, 1.0]))
    P = np.column_stack([rng.uniform(-8, 8, points), rng.uniform(-2, 2, points),
                         rng.uniform(8, 30, points)])
    obs = [_project(T, P) + np.column_stack([rng.normal(0, sigma_px, (points, 3)),
                                             np.zeros(points)])[:, [0, 1, 2, 3]]
           for T in poses]
    for o in obs:
        o[:, 3] = o[:, 1]
    cov = np.diag([0.02 ** 2] * 3 + [0.002 ** 2] * 3)          # rotvec_left, translation first
    motions = []
    for k in range(1, frames):
        true = np.linalg.inv(poses[k - 1]) @ poses[k]
        motions.append(true @ _T(rng.normal(0, 0.002, 3), rng.normal(0, 0.02, 3)))
    return poses, P, obs, motions, cov, sigma_px


def _window_solve(scene, solver: str, iterations: int, K: int) -> np.ndarray:
    poses, P, obs, motions, cov, s = scene
    n = len(poses)
    cfg = WindowConfig(frames=K, motion_sigma_scale=1.0, huber_k=None,
                       landmark_prior_depths=1e6, max_iterations=iterations, solver=solver)
    w = WindowSmoother(cfg, CALIB, n)
    sig = np.full((len(P), 3), s)
    for k in range(1, n):
        w.observe(FrameObservations(obs[k - 1], obs[k], sig, sig))
        w.add_frame(k, motions[k - 1], cov)
    est, mcov = w.finish(n)
    assert np.all(np.isfinite(mcov)) and np.all(np.diagonal(mcov[1:], axis1=1, axis2=2) > 0)
    return est


def _scipy_solve(scene) -> np.ndarray:
    """The same factors, independently: pose 0 fixed, poses T_k = T_k,0 Exp(δ_k) over 6
    parameters each (rotation vector, translation), points free; stereo residuals whitened
    by σ, between residuals Log(M⁻¹ T_{k-1}⁻¹ T_k) whitened by the motion covariance in
    gtsam's tangent (no landmark prior: the window's is 10⁶ depths wide)."""
    poses, P, obs, motions, cov, s = scene
    n = len(poses)
    init = [np.eye(4)]
    for M in motions:
        init.append(init[-1] @ M)
    L = [np.linalg.cholesky(np.linalg.inv(to_gtsam_cov(cov, M[:3, :3]))) for M in motions]
    P0 = np.array([np.linalg.inv(np.eye(4))[:3, :3] @ p for p in P])   # start: the true points

    def unpack(x):
        Ts = [np.eye(4)]
        for k in range(1, n):
            d = x[6 * (k - 1): 6 * k]
            Ts.append(init[k] @ _T(d[:3], d[3:]))
        return Ts, x[6 * (n - 1):].reshape(-1, 3)

    def residuals(x):
        Ts, pts = unpack(x)
        r = []
        for k in range(n):
            pred = _project(Ts[k], pts)
            r.append(((pred[:, :3] - obs[k][:, :3]) / s).ravel())
        for k in range(1, n):
            e = _se3_log(np.linalg.inv(motions[k - 1]) @ np.linalg.inv(Ts[k - 1]) @ Ts[k])
            r.append(L[k - 1].T @ e)
        return np.concatenate(r)

    x0 = np.concatenate([np.zeros(6 * (n - 1)), P0.ravel() + 0.05])
    sol = least_squares(residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    return np.array(unpack(sol.x)[0])


def test_cov_conversion_round_trip_and_meaning():
    """rotvec_left (translation first, R = Exp(φ) R̄) -> gtsam's right tangent and back; a
    left rotation perturbation φ equals the right one Rᵀ φ."""
    R = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix()
    A = np.random.default_rng(0).normal(size=(6, 6))
    C = A @ A.T
    assert np.allclose(from_gtsam_cov(to_gtsam_cov(C, R), R), C)
    only_rot_z = np.zeros((6, 6))
    only_rot_z[5, 5] = 1.0
    g = to_gtsam_cov(only_rot_z, R)
    assert np.allclose(g[:3, :3], np.outer(R.T[:, 2], R.T[:, 2]))


@pytest.mark.parametrize("solver, iterations, tol_m, tol_rad",
                         [("batch", 50, 1e-6, 1e-7), ("incremental", 8, 1e-5, 1e-6)])
def test_window_solve_equals_an_independent_least_squares(solver, iterations, tol_m, tol_rad):
    scene = _scene()
    ours = _window_solve(scene, solver, iterations, K=6)       # the whole window, no lag yet
    ref = _scipy_solve(scene)
    truth = np.array(scene[0])
    for a, b in zip(ours, ref):
        assert np.abs(a[:3, 3] - b[:3, 3]).max() < tol_m
        assert np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec()) < tol_rad
    # and the joint solve is nearer the truth than the chained noisy motions
    chained = [np.eye(4)]
    for M in scene[3]:
        chained.append(chained[-1] @ M)
    assert (np.linalg.norm(ours[-1][:3, 3] - truth[-1][:3, 3])
            < np.linalg.norm(chained[-1][:3, 3] - truth[-1][:3, 3]))


def test_window_beats_frame_to_frame_on_a_rendered_clip(demo_clip12):
    """One pass, two trackers on the same matches: --window 0 and --window 5. The window's end
    point and RPE rotation against the exact ground truth are both smaller."""
    from emse3_cli.io.open import open_sequence
    from emse3_cli.metrics.evaluate import evaluate
    seq = open_sequence(str(demo_clip12))
    base = RunConfig()
    win = replace(base, window=replace(base.window, frames=5))
    r0, r5 = run_trackers(seq, [base, win])
    assert r0.window_motion_covs is None and r5.window_motion_covs.shape == (12, 6, 6)
    assert r5.window["restarts"] == 0
    e0, e5 = evaluate(seq.gt_poses, r0.poses), evaluate(seq.gt_poses, r5.poses)
    assert e5["end_point_error_m"] < e0["end_point_error_m"], (e0, e5)
    assert e5["rpe_rot_rmse_deg"] < e0["rpe_rot_rmse_deg"], (e0, e5)
    assert np.array_equal(r0.motion_covs, r5.motion_covs)     # EM-SE(3)'s stay as they were


def test_window_zero_leaves_the_config_and_its_hash_as_before():
    d = to_dict(RunConfig())
    assert "window" not in d
    on = to_dict(replace(RunConfig(), window=WindowConfig(frames=3)))
    assert on["window"]["frames"] == 3


def test_window_config_checks_and_resume_refusal(tmp_path, demo_clip12):
    with pytest.raises(ValueError, match="frames"):
        WindowConfig(frames=1)
    with pytest.raises(ValueError, match="motion_sigma_scale"):
        WindowConfig(frames=3, motion_sigma_scale=0.5)
    with pytest.raises(UserError, match="cannot be resumed"):
        refuse_windowed([replace(RunConfig(), window=WindowConfig(frames=4))], tmp_path)
    refuse_windowed([RunConfig()], tmp_path)
    from emse3_cli.cli import main
    res = CliRunner().invoke(main, ["run", str(demo_clip12), "--window", "1",
                                    "--out", str(tmp_path / "o")])
    assert_one_line_error(res, "--window 1")
