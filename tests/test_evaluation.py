"""Evaluation metrics against independent truths: the KITTI devkit reference figures, a plain-loop
devkit re-implementation written here, evo's own metrics API, and hand-computed cases."""
from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from emse3_cli.metrics import trajectory as ev
from emse3_cli.metrics.evaluate import evaluate
from emse3_cli.metrics.kitti import kitti_metrics, kitti_segment_errors
from emse3_cli.geometry.quaternion import q_to_matrix, rotvec_to_q
from emse3_cli.io.trajectory import read_kitti
from emse3_cli.trajectory import chain

from evo.core import metrics as evo_metrics
from evo.core.trajectory import PosePath3D
from evo.tools import file_interface

# Reference figures from reference_trajectories/PROVENANCE.md
KITTI_T_PCT_F64 = 0.699729
KITTI_R_DEG100_F64 = 0.253330
KITTI_SEGMENTS = 3283
EVO_APE = 7.790289
EVO_APE_ALIGNED = 1.303450
EVO_RPE_T = 0.028120
EVO_RPE_R_DEG = 0.114974


@pytest.fixture(scope="module")
def ref_pair(shared_data):
    d = shared_data / "reference_trajectories"
    return read_kitti(d / "KITTI_00_gt.txt"), read_kitti(d / "KITTI_00_ORB.txt"), d


def _pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = q_to_matrix(rotvec_to_q(np.asarray(rotvec, float)))
    T[:3, 3] = t
    return T


def _perturbed(gt: np.ndarray, seed: int, sig_t=0.02, sig_r=2e-4) -> np.ndarray:
    """An estimate drifting away from gt: chain gt's relative motions with seeded noise."""
    rng = np.random.default_rng(seed)
    est = [gt[0].copy()]
    for k in range(1, gt.shape[0]):
        rel = np.linalg.inv(gt[k - 1]) @ gt[k]
        noise = _pose(rng.normal(0, sig_r, 3), rng.normal(0, sig_t, 3))
        est.append(est[-1] @ rel @ noise)
    return np.array(est)


# --- KITTI devkit -------------------------------------------------------------------------------
def devkit_reference(gt, est):
    """Plain-loop transcription of evaluate_odometry.cpp (calcSequenceErrors), in float64."""
    dist = [0.0]
    for i in range(1, len(gt)):
        dx, dy, dz = gt[i - 1][:3, 3] - gt[i][:3, 3]
        dist.append(dist[i - 1] + math.sqrt(dx * dx + dy * dy + dz * dz))
    t_errs, r_errs = [], []
    for first in range(0, len(gt), 10):
        for length in (100, 200, 300, 400, 500, 600, 700, 800):
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > dist[first] + length:
                    last = i
                    break
            if last == -1:
                continue
            d_gt = np.linalg.inv(gt[first]) @ gt[last]
            d_res = np.linalg.inv(est[first]) @ est[last]
            e = np.linalg.inv(d_res) @ d_gt
            a, b, c = e[0, 0], e[1, 1], e[2, 2]
            d = 0.5 * (a + b + c - 1.0)
            r_errs.append(math.acos(max(min(d, 1.0), -1.0)) / length)
            t_errs.append(math.sqrt(e[0, 3] ** 2 + e[1, 3] ** 2 + e[2, 3] ** 2) / length)
    if not t_errs:
        return None, None, 0
    return (100 * sum(t_errs) / len(t_errs), 100 * math.degrees(sum(r_errs) / len(r_errs)),
            len(t_errs))


def test_kitti_metric_reproduces_devkit_reference(ref_pair):
    gt, est, _ = ref_pair
    t, r, n = kitti_metrics(gt, est)
    assert n == KITTI_SEGMENTS
    assert t == pytest.approx(KITTI_T_PCT_F64, abs=1e-5)
    assert r == pytest.approx(KITTI_R_DEG100_F64, abs=1e-5)


def test_kitti_metric_matches_plain_loop_on_perturbed_sequence(shared_data):
    gt = read_kitti(shared_data / "kitti_odometry_gt_full" / "07.txt")  # 1101 frames, ~695 m
    est = _perturbed(gt, seed=7)
    t, r, n = kitti_metrics(gt, est)
    t_ref, r_ref, n_ref = devkit_reference(gt, est)
    assert n == n_ref > 100
    assert t == pytest.approx(t_ref, rel=1e-12)
    assert r == pytest.approx(r_ref, rel=1e-9)
    assert t > 0.05 and r > 0.01  # the perturbation is visible


def test_kitti_segments_follow_the_devkit_rule(shared_data):
    gt = read_kitti(shared_data / "kitti_odometry_gt_full" / "04.txt")
    seg = kitti_segment_errors(gt, gt)
    dist = ev.trajectory_distances(gt)
    assert np.all(seg["first"] % 10 == 0)
    assert np.all(dist[seg["last"]] > dist[seg["first"]] + seg["length_m"])
    assert np.all(dist[seg["last"] - 1] <= dist[seg["first"]] + seg["length_m"])
    assert np.allclose(seg["t_err"], 0, atol=1e-9)


def test_kitti_metric_short_path_gives_none():
    steps = np.tile(np.eye(4), (50, 1, 1))
    steps[:, 2, 3] = np.arange(50) * 1.5  # 73.5 m straight
    assert kitti_metrics(steps, steps) == (None, None, 0)
    m = evaluate(steps, steps)
    assert m["kitti_t_err_pct"] is None and m["kitti_segments"] == 0
    json.dumps(m, allow_nan=False)


# --- ATE / RPE against evo -----------------------------------------------------------------------
def test_ate_rpe_match_evo_api_and_provenance(ref_pair):
    gt, est, d = ref_pair
    ref = file_interface.read_kitti_poses_file(str(d / "KITTI_00_gt.txt"))
    e = file_interface.read_kitti_poses_file(str(d / "KITTI_00_ORB.txt"))

    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    evo_ape = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    e_al = copy.deepcopy(e)
    e_al.align(ref, correct_scale=False)
    ape.process_data((ref, e_al))
    evo_ape_al = ape.get_statistic(evo_metrics.StatisticsType.rmse)
    rpe_t = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, delta=1,
                            delta_unit=evo_metrics.Unit.frames)
    rpe_t.process_data((ref, e))
    rpe_r = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, delta=1,
                            delta_unit=evo_metrics.Unit.frames)
    rpe_r.process_data((ref, e))

    ours_t, ours_r = ev.rpe(gt, est)
    assert ev.ate_rmse(gt, est) == pytest.approx(evo_ape, rel=1e-9)
    assert ev.ate_rmse(gt, est, align=True) == pytest.approx(evo_ape_al, rel=1e-7)
    assert ours_t == pytest.approx(rpe_t.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-7)
    assert ours_r == pytest.approx(rpe_r.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-5)
    # and the published figures
    assert ev.ate_rmse(gt, est) == pytest.approx(EVO_APE, abs=1e-6)
    assert ev.ate_rmse(gt, est, align=True) == pytest.approx(EVO_APE_ALIGNED, abs=1e-6)
    assert ours_t == pytest.approx(EVO_RPE_T, abs=1e-6)
    assert ours_r == pytest.approx(EVO_RPE_R_DEG, abs=1e-6)


def test_rpe_delta5_matches_evo_on_synthetic(shared_data):
    gt = read_kitti(shared_data / "kitti_odometry_gt_full" / "04.txt")
    est = _perturbed(gt, seed=3, sig_r=1e-3)
    ref_p, est_p = PosePath3D(poses_se3=list(gt)), PosePath3D(poses_se3=list(est))
    for rel, idx in ((evo_metrics.PoseRelation.translation_part, 0),
                     (evo_metrics.PoseRelation.rotation_angle_deg, 1)):
        m = evo_metrics.RPE(rel, delta=5, delta_unit=evo_metrics.Unit.frames)
        m.process_data((ref_p, est_p))
        assert ev.rpe(gt, est, delta=5)[idx] == pytest.approx(
            m.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-8)
        m = evo_metrics.RPE(rel, delta=5, delta_unit=evo_metrics.Unit.frames, all_pairs=True)
        m.process_data((ref_p, est_p))
        assert ev.rpe(gt, est, delta=5, all_pairs=True)[idx] == pytest.approx(
            m.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-8)


def test_world_offset_changes_ate_not_rpe(shared_data):
    gt = read_kitti(shared_data / "kitti_odometry_gt_full" / "04.txt")
    A = _pose([0.02, -0.3, 0.01], [5.0, -1.0, 2.0])
    est = A @ gt
    t, r = ev.rpe(gt, est)
    assert t < 1e-9 and r < 1e-5
    assert ev.ate_rmse(gt, est) > 1.0
    assert ev.ate_rmse(gt, est, align=True) < 1e-8


def test_umeyama_recovers_known_motion():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(40, 3)) * 10
    A = _pose([0.3, -0.2, 1.1], [1.0, 2.0, -3.0])
    dst = src @ A[:3, :3].T + A[:3, 3]
    R, t = ev.umeyama_se3(src, dst)
    assert np.allclose(R, A[:3, :3], atol=1e-12) and np.allclose(t, A[:3, 3], atol=1e-12)


# --- hand-computed ----------------------------------------------------------------------------
def _square(corners) -> np.ndarray:
    T = np.tile(np.eye(4), (len(corners), 1, 1))
    T[:, :3, 3] = corners
    return T


def test_square_path_end_point_and_loop_closure():
    gt = _square([[0, 0, 0], [10, 0, 0], [10, 0, 10], [0, 0, 10], [0, 0, 0]])
    est = _square([[0, 0, 0], [10, 0, 0], [10, 0, 10], [0, 0, 10], [0, 0, 1]])
    assert ev.path_length(gt) == pytest.approx(40.0)
    assert ev.trajectory_distances(est) == pytest.approx([0, 10, 20, 30, 39])
    assert ev.loop_closure_error(gt) == pytest.approx((0.0, 0.0))
    m, pct = ev.loop_closure_error(est)
    assert m == pytest.approx(1.0) and pct == pytest.approx(100 / 39)
    m, pct = ev.end_point_error(gt, est)
    assert m == pytest.approx(1.0) and pct == pytest.approx(2.5)
    # only the last position is off by 1 m: ATE = sqrt(1/5)
    assert ev.ate_rmse(gt, est) == pytest.approx(math.sqrt(0.2))
    # RPE: only the last step differs, by (0, 0, 1) in a frame with identity rotation
    t, r = ev.rpe(gt, est)
    assert t == pytest.approx(math.sqrt(1 / 4)) and r == pytest.approx(0.0)


def test_evaluate_keys_and_json():
    gt = _square([[0, 0, 0], [10, 0, 0], [10, 0, 10], [0, 0, 10], [0, 0, 0]])
    m = evaluate(gt, gt)
    assert {"end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
            "ate_rmse_m", "kitti_t_err_pct", "kitti_r_err_deg_per_100m", "kitti_segments",
            "gt_distance_m", "est_distance_m", "frames"} <= set(m)
    assert m["frames"] == 5 and m["kitti_segments"] == 0
    json.dumps(m, allow_nan=False)
    one = evaluate(gt[:1], gt[:1])  # a single pose: no path, no RPE, never NaN
    assert one["rpe_trans_rmse_m"] is None and one["end_point_error_pct"] is None
    json.dumps(one, allow_nan=False)


def test_length_mismatch_and_bad_shape_are_clear():
    gt = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(ValueError, match="5 vs 4"):
        evaluate(gt, gt[:4])
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        ev.ate_rmse(gt[:, :3, :3], gt[:, :3, :3])


def test_inputs_not_mutated():
    gt = _square([[0, 0, 0], [10, 0, 0], [10, 0, 10]])
    keep = gt.copy()
    evaluate(gt, gt)
    assert np.array_equal(gt, keep)


# --- association ------------------------------------------------------------------------------
def _associate_loop(t_gt, t_est, max_diff):
    """Brute force: nearest gt for every est, within max_diff, closest est wins per gt."""
    best = {}
    for j, te in enumerate(t_est):
        i = int(np.argmin(np.abs(t_gt - te)))
        dt = abs(t_gt[i] - te)
        if dt <= max_diff and (i not in best or dt < best[i][1]):
            best[i] = (j, dt)
    pairs = sorted((j, i) for i, (j, _) in best.items())
    return [i for j, i in pairs], [j for j, i in pairs]


def test_associate_tum_matches_brute_force():
    rng = np.random.default_rng(1)
    t_gt = np.sort(rng.uniform(0, 100, 500))
    t_est = np.concatenate([t_gt[::3] + rng.normal(0, 0.004, t_gt[::3].size),
                            rng.uniform(0, 100, 40)])
    rng.shuffle(t_est)
    i_g, i_e = ev.associate_tum(t_gt, t_est, 0.01)
    r_g, r_e = _associate_loop(t_gt, t_est, 0.01)
    # the brute force orders by estimate index, ours by estimate time: compare as sets of pairs
    assert set(zip(i_g.tolist(), i_e.tolist())) == set(zip(r_g, r_e))
    assert np.all(np.abs(t_gt[i_g] - t_est[i_e]) <= 0.01)
    assert np.all(np.diff(t_est[i_e]) > 0)
    assert len(set(i_g.tolist())) == i_g.size


def test_associate_tum_edges():
    i_g, i_e = ev.associate_tum([0.0, 1.0, 2.0], [5.0, 6.0])
    assert i_g.size == 0 and i_e.size == 0
    i_g, i_e = ev.associate_tum([0.0, 1.0, 2.0], [-0.005, 2.009])
    assert i_g.tolist() == [0, 2] and i_e.tolist() == [0, 1]


def test_motion_nees_is_chi2_6_for_errors_drawn_from_the_covariance():
    """Monte-Carlo: motions perturbed by samples of their own covariance (rotvec_left) have
    mean NEES 6 and 95 % below the chi2(6) quantile; a covariance 4x too small gives 4x."""
    from scipy.spatial.transform import Rotation
    from emse3_cli.metrics.motion import CHI2_6_95, frame_motion_nees
    rng = np.random.default_rng(3)
    n = 4000
    gt = np.tile(np.eye(4), (n + 1, 1, 1))
    est = gt.copy()
    L = np.diag([0.02, 0.01, 0.05, 0.002, 0.004, 0.001])
    A = rng.normal(size=(6, 6)) * 0.3 + np.eye(6)
    C = (L @ A) @ (L @ A).T
    steps = rng.normal(size=(n, 6)) * [0.1, 0.05, 1.0, 0.01, 0.02, 0.01]
    for k in range(1, n + 1):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_rotvec(steps[k - 1, 3:]).as_matrix()
        M[:3, 3] = steps[k - 1, :3]
        e = np.linalg.cholesky(C) @ rng.normal(size=6)
        Me = np.eye(4)
        Me[:3, :3] = Rotation.from_rotvec(e[3:]).as_matrix() @ M[:3, :3]
        Me[:3, 3] = M[:3, 3] + e[:3]
        gt[k] = gt[k - 1] @ M
        est[k] = est[k - 1] @ Me
    covs = np.tile(C, (n + 1, 1, 1))
    ne = frame_motion_nees(gt, est, covs)
    assert abs(ne.mean() - 6) < 0.3 and abs(np.mean(ne < CHI2_6_95) - 0.95) < 0.015
    assert abs(frame_motion_nees(gt, est, covs / 4).mean() / ne.mean() - 4) < 1e-6


def test_error_split_separates_the_ground_truths_own_error():
    """Monte-Carlo with a noisy ground truth: true motions, a ground truth perturbed by its own
    error g ~ N(0, C_g) and two estimates perturbed by independent u_a ~ N(0, C_a), u_b ~ N(0, C_b)
    (rotvec_left). Closed forms: the common part is sqrt(diag C_g), the difference's NEES has
    mean 6 and its rms is sqrt(diag(C_a + C_b)), and the NEES of an estimate against the ground
    truth has mean 6 + tr(C_a^-1 C_g): the ground truth's noise inflates it, not the estimate's
    covariance."""
    from scipy.spatial.transform import Rotation
    from emse3_cli.metrics.motion import error_split
    rng = np.random.default_rng(5)
    n = 3000

    def cov(scale):
        L = np.diag(scale)
        A = rng.normal(size=(6, 6)) * 0.2 + np.eye(6)
        return (L @ A) @ (L @ A).T

    Cg = cov([4e-3, 3e-3, 2e-3, 2e-4, 1e-4, 2e-4])
    Ca = cov([1e-3, 1e-3, 2e-3, 5e-5, 6e-5, 7e-5])
    Cb = cov([1.5e-3, 1e-3, 3e-3, 4e-5, 5e-5, 9e-5])

    def perturbed(M, C):
        e = np.linalg.cholesky(C) @ rng.normal(size=6)
        out = np.eye(4)
        out[:3, :3] = Rotation.from_rotvec(e[3:]).as_matrix() @ M[:3, :3]
        out[:3, 3] = M[:3, 3] + e[:3]
        return out

    poses = {k: np.tile(np.eye(4), (n + 1, 1, 1)) for k in ("gt", "a", "b")}
    for k in range(1, n + 1):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.01).as_matrix()
        M[:3, 3] = [0.0, 0.0, 1.0] + rng.normal(size=3) * 0.05
        for name, C in (("gt", Cg), ("a", Ca), ("b", Cb)):
            poses[name][k] = poses[name][k - 1] @ perturbed(M, C)
    ca, cb = np.tile(Ca, (n + 1, 1, 1)), np.tile(Cb, (n + 1, 1, 1))
    r = error_split(poses["gt"], poses["a"], poses["b"], ca, cb)
    assert r["motions"] == n
    np.testing.assert_allclose(r["common"], np.sqrt(np.diag(Cg)), rtol=0.06)
    np.testing.assert_allclose(r["rms_diff"], np.sqrt(np.diag(Ca + Cb)), rtol=0.05)
    np.testing.assert_allclose(r["sigma_diff"], np.sqrt(np.diag(Ca + Cb)), rtol=1e-9)
    assert abs(r["nees_diff_mean"] - 6) < 0.3
    expect_a = 6 + np.trace(np.linalg.solve(Ca, Cg))
    assert abs(r["nees_a_mean"] / expect_a - 1) < 0.06 and expect_a > 50
    # a clean ground truth: nothing is common, the NEES against it is the difference's
    r0 = error_split(poses["a"], poses["a"], poses["b"], ca, cb, from_frame=10)
    assert r0["motions"] == n - 10 and np.all(r0["common"] == 0) and r0["nees_a_mean"] == 0
    with pytest.raises(ValueError, match="at least 2 motions"):
        error_split(poses["gt"], poses["a"], poses["b"], ca, cb, from_frame=n - 1)


# --- translation direction offset ---------------------------------------------------------------
def _drive(rng, n: int = 80) -> np.ndarray:
    """A car-like trajectory: ~1 m forward steps with small turns, a little up and down."""
    T = [np.eye(4)]
    for _ in range(n - 1):
        step = _pose(rng.normal(0, [0.002, 0.02, 0.001]),
                     [rng.normal(0, 0.02), rng.normal(0, 0.01), 1.0 + rng.normal(0, 0.1)])
        T.append(T[-1] @ step)
    return np.array(T)


def _rechain(T0: np.ndarray, motions: np.ndarray) -> np.ndarray:
    """Poses from T0 on through ``motions`` (N - 1, 4, 4)."""
    return T0 @ chain(np.concatenate([np.eye(4)[None], motions]))


def test_translation_direction_offset_is_the_camera_frame_turn_of_every_step():
    """Every motion's translation turned by 0.3 deg about the camera's y axis (the rotations
    untouched): yaw +0.3 deg exactly, pitch 0, no spread. A rotation of the whole estimate in
    the world, or of its start, is not a camera-frame offset: 0."""
    rng = np.random.default_rng(4)
    gt = _drive(rng)
    M = ev.relative_poses(gt)
    turn = _pose([0.0, math.radians(0.3), 0.0], [0, 0, 0])[:3, :3]
    Mt = M.copy()
    Mt[:, :3, 3] = M[:, :3, 3] @ turn.T
    off = ev.translation_direction_offset(gt, _rechain(gt[0], Mt))
    assert off["motions"] == len(M)
    assert off["yaw_deg"] == pytest.approx(0.3, abs=1e-9)
    assert abs(off["pitch_deg"]) < 1e-9 and off["yaw_spread_deg"] < 1e-9
    world = ev.translation_direction_offset(gt, _pose([0.1, -0.4, 0.2], [3, 1, -2]) @ gt)
    assert abs(world["yaw_deg"]) < 1e-9 and abs(world["pitch_deg"]) < 1e-9
    # zero-mean direction noise of 0.2 deg per step: median near 0, spread near 0.2
    noisy = M.copy()
    for k in range(len(M)):
        noisy[k, :3, 3] = _pose(rng.normal(0, math.radians(0.2), 3), [0, 0, 0])[:3, :3] @ M[k, :3, 3]
    rnd = ev.translation_direction_offset(gt, _rechain(gt[0], noisy))
    assert abs(rnd["yaw_deg"]) < 0.08 and 0.1 < rnd["yaw_spread_deg"] < 0.35
    # a camera that stands still has no direction
    still = np.tile(np.eye(4), (5, 1, 1))
    assert ev.translation_direction_offset(still, still)["yaw_deg"] is None
    m = evaluate(gt, _rechain(gt[0], Mt))
    assert m["t_dir_offset_yaw_deg"] == pytest.approx(0.3, abs=1e-9)


def test_published_stereo_slam_shares_a_direction_offset_against_kitti_gt(ref_pair):
    """ORB-SLAM2 and S-PTAM on KITTI 00 (two independent published stereo systems with bundle
    adjustment and loop closing, reference_trajectories/): the translation directions of both
    differ from the ground truth's by the same constant, about -0.3 deg of yaw and +0.3 deg of
    pitch, tens of standard errors from 0. A fixed rotation between the ground truth's camera
    frame and the images', not an estimator's error: emse3 measures the same on KITTI 06
    (README, issue 8)."""
    gt, orb, d = ref_pair
    sptam = read_kitti(d / "KITTI_00_SPTAM.txt")
    a, b = (ev.translation_direction_offset(gt, e) for e in (orb, sptam))
    for name in ("yaw", "pitch"):
        assert abs(a[f"{name}_deg"] - b[f"{name}_deg"]) < 0.06, (a, b)
        for o in (a, b):
            se = o[f"{name}_spread_deg"] / math.sqrt(o["motions"])
            assert 0.2 < abs(o[f"{name}_deg"]) < 0.45 and abs(o[f"{name}_deg"]) > 20 * se, o
    assert a["yaw_deg"] < 0 < a["pitch_deg"]
