"""The synthetic experiment: generator (exact inliers, ratios, visibility, seeds), metrics against
hand-computed cases, the summary aggregation, and worker-count independence of the sweep."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from emse3_cli import synth as S
from emse3_cli.config import load_yaml
from emse3_cli.errors import UserError
from emse3_cli.geometry import SE3
from emse3_cli.metrics.motion import CHI2_6_95, motion_error_pct, se3_nees
from emse3_cli.select import SYNTH_SELECTORS

REPO = Path(__file__).resolve().parents[1]
CFG = S.SynthConfig()
CALIB = CFG.camera.calib()


def _trial(ratio=0.3, n=120, sigma=0.5, seed=0, trial=30):
    T = S.true_motion(CFG.motion, trial, 50)
    return T, S.generate_trial(CALIB, T, n, ratio, np.random.default_rng(seed), sigma_px=sigma)


# --- generator --------------------------------------------------------------------------------
def test_true_inliers_exact_without_noise():
    T, d = _trial(ratio=0.4, sigma=0.0)
    inl = d.inlier
    assert np.abs(d.points_prev[inl] - T @ d.points_curr[inl]).max() < 1e-12
    # noise-free observations: the input equals the clean projections ...
    np.testing.assert_array_equal(d.obs_prev, d.obs_prev_clean)
    # ... and triangulating them gives back the true points (eq. 15 inverts stereo.project)
    np.testing.assert_allclose(d.landmarks.prev, d.points_prev, atol=1e-9, rtol=0)
    np.testing.assert_allclose(d.landmarks.curr, d.points_curr, atol=1e-9, rtol=0)
    # outliers do not follow the true motion
    res = np.linalg.norm(d.points_prev[~inl] - T @ d.points_curr[~inl], axis=1)
    assert np.median(res) > 0.5


@pytest.mark.parametrize("ratio,n", [(0.0, 60), (0.1, 200), (0.35, 101), (0.5, 60), (0.7, 200),
                                     (0.95, 40)])
def test_outlier_ratio_as_asked(ratio, n):
    _, d = _trial(ratio=ratio, n=n)
    assert len(d) == n
    assert int((~d.inlier).sum()) == int(round(ratio * n))
    # inliers are shuffled among the outliers, not a block at the front
    if 0 < ratio < 0.9:
        assert not (d.inlier[: d.inlier.sum()].all())


def test_all_points_visible_with_noise_shapes_and_covariances():
    _, d = _trial(ratio=0.3, n=150, sigma=0.5)
    for obs in (d.obs_prev, d.obs_curr):
        assert (obs[:, [0, 2]] >= 0).all() and (obs[:, [0, 2]] < CALIB.width).all()
        assert (obs[:, [1, 3]] >= 0).all() and (obs[:, [1, 3]] < CALIB.height).all()
        assert (obs[:, 0] - obs[:, 2] >= CFG.volume.min_disparity_px).all()
    assert (d.points_prev[:, 2] >= 5.0).all() and (d.points_prev[:, 2] <= 60.0).all()
    # noise is present on all four coordinates, with about the configured sigma
    n = np.concatenate([d.obs_prev - d.obs_prev_clean, d.obs_curr - d.obs_curr_clean])
    assert np.all(np.abs(n.std(0) - 0.5) < 0.08)
    np.testing.assert_allclose(d.obs_cov, np.broadcast_to(0.25 * np.eye(2), (150, 2, 2, 2)))
    assert d.landmarks.cov_prev.shape == (150, 3, 3)


def test_seeds_reproduce_and_differ():
    _, a = _trial(seed=7)
    _, b = _trial(seed=7)
    _, c = _trial(seed=8)
    for f in ("obs_prev", "obs_curr", "inlier", "points_prev"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.allclose(a.obs_prev, c.obs_prev)
    # trial seeds: keyed by (seed, ratio, trial), not by position in the sweep
    s1 = S.trial_seed(1, 0.3, 4).generate_state(4)
    assert np.array_equal(s1, S.trial_seed(1, 0.3, 4).generate_state(4))
    assert not np.array_equal(s1, S.trial_seed(1, 0.3, 5).generate_state(4))
    assert not np.array_equal(s1, S.trial_seed(1, 0.4, 4).generate_state(4))


def test_motion_grows_trial_by_trial_along_all_axes():
    Ts = [S.true_motion(CFG.motion, k, 50) for k in range(50)]
    tn = np.array([np.linalg.norm(T.trans) for T in Ts])
    an = np.array([T.angle() for T in Ts])
    assert np.all(np.diff(tn) > 0) and np.all(np.diff(an) > 0)
    full = np.linalg.norm(CFG.motion.trans_max_m)
    assert tn[0] == pytest.approx(CFG.motion.start_fraction * full)
    assert tn[-1] == pytest.approx(full)
    assert np.all(np.abs(Ts[-1].trans) > 0) and np.all(np.abs(Ts[-1].rotvec()) > 0)
    np.testing.assert_allclose(np.rad2deg(Ts[-1].rotvec()), CFG.motion.rot_max_deg, rtol=1e-9)


# --- metrics ----------------------------------------------------------------------------------
def _rz(deg):
    return np.array([0.0, 0.0, np.deg2rad(deg)])


def test_eq21_eq22_on_known_pairs():
    true = SE3.from_rotvec(_rz(10.0), [1.0, 0.0, 0.0])
    est = SE3.from_rotvec(_rz(11.0), [1.1, 0.0, 0.0])
    tr, rot = motion_error_pct(est, true)
    assert tr == pytest.approx(10.0)
    assert rot == pytest.approx(10.0)
    # an error about another axis: angle(q* q_true) = 1 deg, true angle 10 deg -> 10 %
    est2 = SE3.from_rotvec([np.deg2rad(1.0), 0, 0], [0, 0, 0]) @ SE3.from_rotvec(_rz(10.0), [0, 0, 0])
    est2 = SE3(est2.quat_wxyz, [1.0, 0.3, -0.4])
    tr2, rot2 = motion_error_pct(est2, true)
    assert tr2 == pytest.approx(50.0)
    assert rot2 == pytest.approx(10.0, rel=1e-9)
    # batched and sign-invariant (q and -q are one rotation)
    est_neg = SE3(-est.quat_wxyz, est.trans)
    assert motion_error_pct(est_neg, true)[1] == pytest.approx(10.0)


def test_nees_hand_cases():
    true = SE3.from_rotvec(_rz(5.0), [0.0, 0.0, 1.0])
    # translation only: e = (0.1, 0, 0), sigma_x = 0.1 -> NEES 1
    est = SE3(true.quat_wxyz, [0.1, 0.0, 1.0])
    cov = np.diag([0.01, 1, 1, 1, 1, 1.0])
    assert se3_nees(est, cov, "rotvec_left", true) == pytest.approx(1.0)
    # rotation only: R_est = Exp(0.02 e_y) R_true, sigma_phi = 0.01 -> NEES 4
    est = SE3((SE3.from_rotvec([0.0, 0.02, 0.0], [0, 0, 0]) @ true).quat_wxyz, true.trans)
    cov = np.diag([1, 1, 1, 1e-4, 1e-4, 1e-4])
    assert se3_nees(est, cov, "rotvec_left", true) == pytest.approx(4.0, rel=1e-9)
    # the same covariance in the half-angle chart (rotation block / 4, isotropic) -> the same NEES
    cov_h = np.diag([1, 1, 1, 0.25e-4, 0.25e-4, 0.25e-4])
    assert se3_nees(est, cov_h, "half_angle_right", true) == pytest.approx(4.0, rel=1e-9)
    # a full SPD covariance against a direct evaluation
    rng = np.random.default_rng(3)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-3 + 1e-4 * np.eye(6)
    est = SE3.from_rotvec([0.003, -0.002, 0.001], [0.01, -0.02, 0.03]) @ true
    est = SE3(est.quat_wxyz, true.trans + [0.01, -0.02, 0.03])
    e = np.r_[0.01, -0.02, 0.03, 0.003, -0.002, 0.001]
    assert se3_nees(est, cov, "rotvec_left", true) == pytest.approx(e @ np.linalg.inv(cov) @ e,
                                                                   rel=1e-6)
    # no covariance -> NaN
    assert np.isnan(se3_nees(est, np.full((6, 6), np.nan), "rotvec_left", true))


def test_summary_aggregation_on_a_hand_table():
    def row(sel, r, k, tr, rot, ne, ms, err=""):
        return {"selector": sel, "outlier_ratio": r, "trial": k, "trans_err_pct": tr,
                "rot_err_pct": rot, "nees": ne, "time_ms": ms, "inlier_recall": 1.0,
                "inlier_precision": 1.0, "error": err}
    rows = [row("b", 0.0, 0, 1.0, 2.0, 3.0, 10.0), row("b", 0.0, 1, 3.0, 4.0, 20.0, 20.0),
            row("b", 0.0, 2, 20.0, 6.0, np.nan, 30.0, "flagged"),
            row("a", 0.5, 0, 5.0, 1.0, 6.0, 1.0), row("a", 0.5, 1, 7.0, 3.0, 8.0, 3.0),
            row("a", 0.0, 0, 2.0, 2.0, 13.0, 2.0)]
    s = S.summarize(rows, failure_pct=10.0)
    assert [(x["selector"], x["outlier_ratio"]) for x in s] == [("b", 0.0), ("a", 0.0), ("a", 0.5)]
    b = s[0]
    assert b["n_trials"] == 3
    assert b["trans_err_mean_pct"] == pytest.approx(8.0)
    assert b["trans_err_median_pct"] == pytest.approx(3.0)
    assert b["rot_err_mean_pct"] == pytest.approx(4.0)
    assert b["rot_err_median_pct"] == pytest.approx(4.0)
    assert b["failure_rate"] == pytest.approx(1 / 3)
    assert b["nees_mean"] == pytest.approx(11.5)          # over the finite ones
    assert b["nees_frac_below_95"] == pytest.approx(1 / 3)  # 3 < 12.59; 20 and NaN are not
    assert b["time_ms_median"] == pytest.approx(20.0)
    assert b["n_errors"] == 1
    a5 = s[2]
    assert a5["trans_err_mean_pct"] == pytest.approx(6.0) and a5["failure_rate"] == 0.0
    assert a5["nees_frac_below_95"] == 1.0 and a5["nees_mean"] == pytest.approx(7.0)
    assert s[1]["nees_frac_below_95"] == 0.0              # 13 > 12.59
    assert CHI2_6_95 == pytest.approx(12.5916, abs=1e-4)


# --- config -----------------------------------------------------------------------------------
def test_configs_synth_yaml_equals_the_defaults_in_code():
    assert load_yaml(S.SynthConfig, REPO / "configs" / "synth.yaml") == S.SynthConfig()


def test_config_errors_name_the_key(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("volume:\n  zz_m: [1, 2]\n")
    with pytest.raises(UserError, match="zz_m"):
        load_yaml(S.SynthConfig, p)
    p.write_text("ratios: [0.2, 1.5]\n")
    with pytest.raises(UserError, match="ratio"):
        load_yaml(S.SynthConfig, p)


# --- the sweep --------------------------------------------------------------------------------
def _same(x, y) -> bool:
    return x == y or (isinstance(x, float) and isinstance(y, float) and np.isnan(x) and np.isnan(y))


def _strip_time(rows):
    return [{k: v for k, v in r.items() if k != "time_ms"} for r in rows]


def test_sweep_rows_and_worker_count_independence():
    cfg = dataclasses.replace(S.SynthConfig(), ratios=(0.0, 0.4), trials=3, landmarks=60,
                              hypotheses=40)
    names = SYNTH_SELECTORS
    sel = [n for n in ("em", "oracle", "pnp-magsac") if n in names]
    one = S.run_sweep(cfg, sel, workers=1)
    two = S.run_sweep(cfg, sel, workers=2)
    assert len(one) == len(sel) * 2 * 3
    a, b = _strip_time(one), _strip_time(two)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        assert all(_same(x[k], y[k]) for k in x), (x, y)
    # a trial's rows do not depend on which selectors or ratios are asked for
    solo = S.run_trial(cfg, 0.4, 2, ["oracle"])
    ref = [r for r in one if r["selector"] == "oracle" and r["outlier_ratio"] == 0.4
           and r["trial"] == 2]
    assert _strip_time(solo) == _strip_time(ref)
    # the oracle is accurate on this easy data; every row names its counts
    for r in one:
        assert r["n_landmarks"] == 60
        assert r["n_true_inliers"] == (60 if r["outlier_ratio"] == 0 else 36)
        if r["selector"] == "oracle":
            assert r["trans_err_pct"] < 10 and r["n_hypotheses"] == 0
        if r["selector"] == "em":
            assert 0 < r["n_hypotheses"] <= 40
