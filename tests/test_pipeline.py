"""emse3_cli.pipeline on a few rendered frames of the built-in world (exact ground truth, no
../shared needed): chaining, bridging, pnp, the report, the offset estimator, hypothesis counts."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from emse3_cli import pipeline as P
from emse3_cli.offset import OffsetEstimator, apply_disparity_offset
from emse3_cli.pipeline import estimate, frontend
from emse3_cli.stereo import landmarks_from_matches
from emse3_cli.io.open import open_sequence
from emse3_cli.pipeline.config import RunConfig
from emse3_cli.trajectory import chain
from emse3_cli.types import Matches


class SubSequence:
    """The first n frames of a Sequence; frames in ``black`` load as black images."""

    def __init__(self, seq, n, black=()):
        self.seq, self.n, self.black = seq, n, set(black)
        self.calib = seq.calib
        self.timestamps = np.asarray(seq.timestamps[:n])
        self.gt_poses = None if seq.gt_poses is None else seq.gt_poses[:n]
        self.name, self.layout, self.root, self.gt_source = seq.name, seq.layout, seq.root, "gt"

    def __len__(self):
        return self.n

    def load(self, i):
        left, right = self.seq.load(i)
        if i in self.black:
            return np.zeros_like(left), np.zeros_like(right)
        return left, right


@pytest.fixture(scope="module")
def clip(moving_clip):
    """8 rendered frames driving off (0.1-1.4 m a frame; conftest.render_moving_clip)."""
    return open_sequence(moving_clip)


@pytest.fixture(scope="module")
def run5(clip):
    seen = []
    res = P.run_sequence(SubSequence(clip, 5), RunConfig(), on_frame=seen.append)
    return res, seen


def test_run_records_every_frame_and_chains(run5):
    res, seen = run5
    assert len(res.frames) == len(seen) == 5
    assert [f.index for f in seen] == list(range(5))
    assert res.frames[0].status == "first" and all(f.status == "ok" for f in res.frames[1:])
    np.testing.assert_allclose(res.poses[0], np.eye(4))
    np.testing.assert_allclose(res.poses, chain(np.stack([f.motion for f in res.frames])),
                               atol=1e-12)
    for arr in (res.poses, res.pose_covs, res.motion_covs):
        assert np.all(np.isfinite(arr))
    # the paper's 293 (eq. 19: one outlier-free 6-set with p = 0.99 at eps = 0.5; 292 fall short)
    clean = 0.5 ** 6
    assert 1 - (1 - clean) ** 293 >= 0.99 > 1 - (1 - clean) ** 292
    for prev, f in zip(res.frames, res.frames[1:]):
        assert f.n_landmarks >= f.n_inliers >= 12
        assert f.iterations >= 1 and 64 <= f.n_hypotheses
        if prev.status == "first":      # nothing known yet: the paper's count
            assert f.n_hypotheses >= 293
        else:   # enough for 32 clean sets expected at the last inlier share w, or the cap 293
            w = prev.n_inliers / prev.n_landmarks
            assert f.n_hypotheses * w ** 6 >= 32 or f.n_hypotheses >= 293, (f.n_hypotheses, w)
        assert 0 < f.p_inlier <= 1
        assert set(P.STAGES) | {"total"} <= set(f.timings_ms)
        assert np.linalg.eigvalsh(f.motion_cov).min() > 0


def _rel_gt(seq, k):
    """Ground truth of frame k relative to frame 0 (the pipeline starts at the identity)."""
    return np.linalg.inv(seq.gt_poses[0]) @ seq.gt_poses[k]


def test_run_follows_ground_truth(run5, clip):
    res, _ = run5
    gt = _rel_gt(clip, 4)
    err = np.linalg.norm(res.poses[-1, :3, 3] - gt[:3, 3])
    assert err < 0.03 * np.linalg.norm(gt[:3, 3])   # 4 frames, 1.6 m travelled (0.9 %)


def test_pnp_selector_runs_on_same_matches(clip):
    res = P.run_sequence(SubSequence(clip, 3), RunConfig(selector="pnp"))
    assert [f.status for f in res.frames] == ["first", "ok", "ok"]
    assert all(f.method == "pnp-magsac" and f.n_hypotheses == 0 for f in res.frames[1:])
    gt = _rel_gt(clip, 2)                  # 0.4 m travelled; 5 mm off
    assert np.linalg.norm(res.poses[-1, :3, 3] - gt[:3, 3]) < 0.02


def test_black_frame_is_bridged_without_nan(clip):
    res = P.run_sequence(SubSequence(clip, 5, black={2}), RunConfig())
    st = [f.status for f in res.frames]
    # frame 2 has no features; frame 3 cannot match against it: both bridged, then recovery
    assert st == ["first", "ok", "bridged", "bridged", "ok"]
    assert "landmarks" in res.frames[2].reason
    np.testing.assert_allclose(res.frames[2].motion, res.frames[1].motion)   # the prediction
    d = np.diag(res.frames[2].motion_cov)                                    # inflated, floored
    assert np.all(d[:3] >= 0.5 ** 2) and np.all(d[3:] >= 0.05 ** 2)
    for arr in (res.poses, res.pose_covs, res.motion_covs):
        assert np.all(np.isfinite(arr))
    assert res.n_bridged == 2
    rep = P.build_report(res, None)
    assert rep["bridged_frames"] == 2 and rep["bridged"][0]["frame"] == 2


def test_estimator_failure_is_bridged(clip, monkeypatch):
    from emse3_cli.geometry import SE3
    from emse3_cli.types import MotionEstimate

    real = estimate.run_selector

    def nan_selector(name, ev, **kw):    # every hypothesis selector fails, pnp works
        if name == "pnp":
            return real(name, ev, **kw)
        return MotionEstimate(SE3.identity(), np.full((6, 6), np.nan), "rotvec_left",
                              np.zeros(len(ev.hypotheses)), np.ones(len(ev.landmarks), bool), 1,
                              False, "nan")

    monkeypatch.setattr(estimate, "run_selector", nan_selector)
    res = P.run_sequence(SubSequence(clip, 3), RunConfig(fallback_selector=None))
    assert [f.status for f in res.frames] == ["first", "bridged", "bridged"]
    assert "non-finite" in res.frames[1].reason
    assert np.all(np.isfinite(res.poses)) and np.all(np.isfinite(res.pose_covs))
    # with the default fallback (pnp on the same landmarks) the frames are estimated
    res = P.run_sequence(SubSequence(clip, 3), RunConfig())
    assert [f.status for f in res.frames] == ["first", "ok", "ok"]
    assert res.frames[1].method == "pnp-magsac"
    assert res.frames[1].reason.startswith("fallback after: nan: non-finite")


def test_disparity_offset_shifts_right_x_and_drops_small():
    prev = np.array([[100.0, 50, 90, 50], [100, 50, 99.8, 50]])
    m = Matches(prev, prev + 1, np.tile(np.eye(2), (2, 2, 1, 1)), np.tile(np.eye(2), (2, 2, 1, 1)))
    out = apply_disparity_offset(m, 0.25, 0.5)
    assert len(out) == 1
    np.testing.assert_allclose(out.prev[0], [100, 50, 89.75, 50])
    assert apply_disparity_offset(m, -0.3, 0.5).prev.shape == (1, 4)
    assert apply_disparity_offset(m, 0.0, 0.5) is m


def test_report_has_required_keys(run5, clip):
    res, _ = run5
    rep = P.build_report(res, SubSequence(clip, 5))
    for k in ("frames", "distance_m", "loop_closure_error_m", "loop_closure_error_pct", "fps",
              "selector"):
        assert k in rep
    for k in ("end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
              "ate_rmse_m", "kitti_t_err_pct", "kitti_r_err_deg_per_100m"):
        assert k in rep["gt"]
    assert rep["gt"]["kitti_t_err_pct"] is None        # < 100 m
    g = rep["gt"]
    assert rep["frames"] == 5 and g["gt_distance_m"] > 1.5
    assert abs(rep["distance_m"] - g["gt_distance_m"]) < 0.03 * g["gt_distance_m"]


def test_config_rejects_unknown_selector():
    with pytest.raises(ValueError, match="unknown"):
        RunConfig(selector="nope")
    with pytest.raises(ValueError, match="min_landmarks"):
        RunConfig(min_landmarks=3)


def _synthetic_quads(rng, calib, motion, n=300, noise_px=0.1, bias_px=0.0, model_px=0.15):
    """Quads of static points seen from the camera at t-1 and t; measured disparities are short
    by ``bias_px`` (x_r shifted right), so the right correction is +bias_px. The covariance
    says σ = model_px (conservative, as eq. 18's 0.3 px against SIFT's ~0.17 px on KITTI)."""
    from emse3_cli.stereo import project
    pc = np.column_stack([rng.uniform(-15, 15, n), rng.uniform(-2, 2, n), rng.uniform(5, 50, n)])
    pp = motion @ pc                                   # T_prev_curr maps curr -> prev
    obs_p, obs_c = project(pp, calib), project(pc, calib)
    for o in (obs_p, obs_c):
        o += rng.normal(0, noise_px, o.shape)
        o[:, 2] += bias_px
    cov = np.tile(np.eye(2) * model_px ** 2, (n, 2, 1, 1))
    return Matches(obs_p, obs_c, cov, cov)


@pytest.mark.parametrize("bias", [0.0, 0.3, -0.2, 1.5, -1.2])   # and beyond the old 1 px clamp
def test_offset_estimator_recovers_a_disparity_bias(bias):
    from emse3_cli.geometry import SE3
    from emse3_cli.hypotheses import heiv_fit
    from emse3_cli.types import StereoCalib
    calib = StereoCalib(707.0, 600.0, 185.0, 0.54, 1226, 370)
    rng = np.random.default_rng(5)
    est = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
    for k in range(8):
        motion = SE3.from_rotvec(rng.normal(0, 0.01, 3), [0.02, -0.01, 1.0 + 0.05 * k])
        m = _synthetic_quads(rng, calib, motion, bias_px=bias)
        lms = landmarks_from_matches(apply_disparity_offset(m, est.value, 0.0), calib)
        fit = heiv_fit(lms, start=motion)
        est.update(m, np.ones(len(m), bool), fit.motion, calib, False, 0.5)
    assert abs(est.value - bias) < 0.05, est.value
    assert est.frames == 8 and est.skipped == 0


def test_offset_estimator_skips_frames_beyond_the_noise_model():
    from emse3_cli.geometry import SE3
    from emse3_cli.hypotheses import heiv_fit
    from emse3_cli.types import StereoCalib
    calib = StereoCalib(707.0, 600.0, 185.0, 0.54, 1226, 370)
    rng = np.random.default_rng(9)
    est = OffsetEstimator(0.0, 0.2, 0.5, 1.0)
    motion = SE3.from_rotvec([0.0, 0.01, 0.0], [0.0, 0.0, 1.0])
    m = _synthetic_quads(rng, calib, motion, noise_px=0.3, bias_px=0.3, model_px=0.15)
    fit = heiv_fit(landmarks_from_matches(m, calib), start=motion)
    est.update(m, np.ones(len(m), bool), fit.motion, calib, False, 0.5)
    assert est.value == 0.0 and est.skipped == 1


def test_offset_estimator_ignores_a_still_camera():
    from emse3_cli.geometry import SE3
    from emse3_cli.types import StereoCalib
    calib = StereoCalib(707.0, 600.0, 185.0, 0.54, 1226, 370)
    rng = np.random.default_rng(2)
    est = OffsetEstimator(0.0, 0.2, 0.5, 1.0)
    m = _synthetic_quads(rng, calib, SE3.identity(), noise_px=0.05)
    est.update(m, np.ones(len(m), bool), SE3.identity(), calib, False, 0.5)
    assert abs(est.value) < 0.1


def _feed(est, d_k, a_k):
    """Per-frame parabola minima and curvatures, as :meth:`OffsetEstimator.update` adds them."""
    for d, a in zip(d_k, a_k):
        est.n_updates += 1
        est.add(d, a)


def test_offset_estimate_shrugs_off_frames_that_disagree():
    """Three confident frames at +3 px (moving traffic, a bad refit) among 40 at +0.3 px: the
    Huber combination stays at +0.3; the plain curvature-weighted mean is dragged to ~+0.5."""
    rng = np.random.default_rng(4)
    d = np.concatenate([0.3 + rng.normal(0, 0.03, 40), [3.0, 3.1, 2.9]])
    a = np.full(len(d), 1 / 0.03 ** 2)
    est = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
    _feed(est, d, a)
    plain = (est.w0 * 0.0 + np.sum(a * d)) / (est.w0 + np.sum(a))
    assert abs(est.value - 0.3) < 0.02 and plain > 0.45, (est.value, plain)


def test_offset_sigma_covers_the_error_when_frames_share_their_evidence():
    """Frames see mostly the same landmarks, so their minima err together (AR(1), rho 0.8) while
    each parabola claims 0.02 px: over 300 simulated sequences of 120 frames the reported sigma
    holds the error within 2 sigma about 95 % of the time; the summed curvature alone would
    claim 10x less and cover under a half."""
    rng = np.random.default_rng(0)
    z, z_naive = [], []
    for _ in range(300):
        e = np.empty(120)
        e[0] = rng.normal(0, 0.05)
        for k in range(1, 120):
            e[k] = 0.8 * e[k - 1] + rng.normal(0, 0.05 * np.sqrt(1 - 0.64))
        est = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
        _feed(est, 0.4 + e, np.full(120, 1 / 0.02 ** 2))
        z.append((est.value - 0.4) / est.sigma)
        z_naive.append((est.value - 0.4) * np.sqrt(est.w0 + np.sum(est.a_k)))
    cover = np.mean(np.abs(z) < 2)
    assert 0.9 <= cover <= 0.995, cover
    assert np.mean(np.abs(z_naive) < 2) < 0.5


def test_offset_estimator_state_round_trip_continues_identically():
    rng = np.random.default_rng(1)
    d, a = 0.2 + rng.normal(0, 0.05, 60), rng.uniform(200, 2000, 60)
    one = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
    _feed(one, d, a)
    two = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
    _feed(two, d[:25], a[:25])
    three = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
    three.restore(two.state())
    _feed(three, d[25:], a[25:])
    assert three.value == one.value and three.sigma == one.sigma


def test_shipped_configs_match_code_defaults():
    from pathlib import Path
    from emse3_cli.config import load_yaml, to_dict
    repo = Path(__file__).resolve().parents[1]
    run = to_dict(load_yaml(RunConfig, repo / "configs" / "run.yaml"))
    assert run == to_dict(RunConfig())
    fast = load_yaml(RunConfig, repo / "configs" / "run_fast.yaml")
    assert fast.matcher.detector == "klt"
    # only the feature mode differs from the default run
    assert to_dict(replace(fast, matcher=replace(fast.matcher, detector="sift"))) \
        == to_dict(RunConfig())
    text = (repo / "configs" / "run.yaml").read_text()
    for line in text.splitlines():   # every field line carries a comment
        if line.strip() and not line.lstrip().startswith("#") and ":" in line:
            assert "#" in line, line


def _tracker_after(cfg: RunConfig, inliers: int | None, landmarks: int = 200) -> P.Tracker:
    """A tracker whose last estimated frame had ``inliers`` of ``landmarks`` (None: no frame)."""
    from scene import KITTI
    tr = P.Tracker(cfg, KITTI, 5)
    rec = tr.first(0.0, {"n_left": 0, "n_right": 0, "n_stereo": 0}, {})
    if inliers is not None:
        tr.records.append(replace(rec, index=1, status="ok", n_landmarks=landmarks,
                                  n_inliers=inliers))
    return tr


def test_adaptive_hypothesis_count_expects_32_clean_sets_at_the_last_inlier_share():
    """N = clean / w^6 (32 outlier-free 6-point sets expected at the last frame's inlier share
    w), clipped to [min_hypotheses, hypotheses]: w = 0.5 keeps the paper's 293, w = 0.9 the
    floor; the paper's own selectors, a first frame and adaptive_hypotheses: false keep 293."""
    cfg = RunConfig()
    assert cfg.selector == "em-refine" and cfg.adaptive_hypotheses and cfg.clean_hypotheses == 32
    assert _tracker_after(cfg, None).hypothesis_count() == 293
    assert _tracker_after(cfg, 100).hypothesis_count() == 293        # w = 0.5: the paper's ε
    n = _tracker_after(cfg, 160).hypothesis_count()                  # w = 0.8
    assert n * 0.8 ** 6 >= 32 > (n - 1) * 0.8 ** 6                     # the fewest: 123
    assert _tracker_after(cfg, 180).hypothesis_count() == cfg.min_hypotheses == 64  # w = 0.9
    assert _tracker_after(cfg, 200).hypothesis_count() == 64           # w = 1
    assert _tracker_after(cfg, 0).hypothesis_count() == 293            # w = 0: capped
    counts = [_tracker_after(cfg, i).hypothesis_count() for i in range(0, 201, 5)]
    assert all(a >= b for a, b in zip(counts, counts[1:]))              # fewer for cleaner data
    for other in (replace(cfg, selector="em"), replace(cfg, selector="ransac"),
                  replace(cfg, adaptive_hypotheses=False)):
        assert _tracker_after(other, 180).hypothesis_count() == 293


def test_a_smaller_hypothesis_count_fits_the_first_sets_of_the_full_draw(clip):
    """The hypothesis stream always yields the full count's sets, and HEIV of each set is
    independent of the batch: the hypotheses of 64 are exactly the first 64 of 293, and the
    stream ends in the same state (so a tracker's later frames do not depend on its counts)."""
    from emse3_cli.features import extract_frame, match_frames
    from emse3_cli.hypotheses import draw_minimal_sets, fit_hypotheses, generate_hypotheses
    from emse3_cli.stereo import landmarks_from_matches
    seq = clip
    mc = RunConfig().matcher
    f0, f1 = (extract_frame(*seq.load(i), seq.calib, mc) for i in (0, 1))
    lms = landmarks_from_matches(match_frames(f0, f1, mc), seq.calib)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    full = generate_hypotheses(lms, 293, r1)
    idx = draw_minimal_sets(lms, 293, r2)
    assert r1.bit_generator.state == r2.bit_generator.state
    part = fit_hypotheses(lms, idx[:64])
    assert len(full) == 293 and len(part) == 64
    for a, b in ((part.motions.quat_wxyz, full.motions.quat_wxyz[:64]),
                 (part.motions.trans, full.motions.trans[:64]), (part.covs, full.covs[:64]),
                 (part.cost, full.cost[:64]), (part.samples, full.samples[:64])):
        assert np.array_equal(a, b)


def test_klt_tracks_start_from_the_previous_estimated_motion(clip8, monkeypatch):
    """predict_tracks: from frame 2 on the matcher gets the previous frame's estimated motion
    (constant velocity), none before; the run stays on the rendered ground truth, as the run
    whose tracks start at the t-1 positions does."""
    from emse3_cli.features import MatcherConfig
    seen = []
    real = frontend.match_frames

    def spy(prev, curr, config, prediction=None):
        seen.append(None if prediction is None else prediction.T_prev_curr.copy())
        return real(prev, curr, config, prediction)

    monkeypatch.setattr(frontend, "match_frames", spy)
    seq = open_sequence(clip8)
    # the main pass only: no look-ahead pass over the first frames, whose matches the spy sees too
    cfg = RunConfig(matcher=MatcherConfig(detector="klt"), disparity_offset_lookahead_frames=0)
    res = P.run_sequence(seq, cfg)
    motions = [np.linalg.inv(res.poses[k - 1]) @ res.poses[k] for k in range(1, len(seq))]
    assert seen[0] is None and len(seen) == len(seq) - 1
    for k in range(2, len(seq)):        # the prediction at k is the motion estimated at k-1
        assert np.allclose(seen[k - 1], motions[k - 2], atol=1e-12)
    seen.clear()
    plain = P.run_sequence(seq, replace(cfg, predict_tracks=False))
    assert all(p is None for p in seen)
    gt = seq.gt_poses
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    for r in (res, plain):
        err = np.linalg.norm(r.poses[-1][:3, 3] - (np.linalg.inv(gt[0]) @ gt[-1])[:3, 3])
        assert err < 0.02 * path, (err, path)     # 0.20 m in 8 frames: ~1.2 % both ways


def test_prefetch_equals_the_sequential_order(clip8):
    """With prefetch, frame k+1 is loaded and extracted in a worker thread while frame k is
    estimated: every record equals that of the plain sequential order (prefetch off), KLT
    tracks from the prediction and the disparity offset included, for one tracker and for a
    shared-offset pass of two (compare's)."""
    from emse3_cli.features import MatcherConfig
    seq = open_sequence(clip8)
    base = RunConfig(matcher=MatcherConfig(detector="klt"))
    assert base.estimate_disparity_offset and base.predict_tracks and base.prefetch
    for cfgs, shared in (([base], False),
                         ([base, replace(base, selector="ransac-refine")], True)):
        runs = {p: P.run_trackers(seq, [replace(c, prefetch=p) for c in cfgs],
                                  shared_offset=shared) for p in (True, False)}
        for a, b in zip(runs[True], runs[False]):
            assert np.array_equal(a.poses, b.poses)
            assert np.array_equal(a.pose_covs, b.pose_covs)
            assert [(r.status, r.n_matches, r.n_inliers, r.disparity_offset_px,
                     r.disparity_offset_sigma_px, sorted(r.timings_ms)) for r in a.frames] == \
                [(r.status, r.n_matches, r.n_inliers, r.disparity_offset_px,
                  r.disparity_offset_sigma_px, sorted(r.timings_ms)) for r in b.frames]
