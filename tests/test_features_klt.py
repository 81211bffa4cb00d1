"""The fast mode (emse3_cli.features.klt): corner bucketing against a plain loop, the motion
prediction against projective geometry and against the ground truth of KITTI 06."""
from __future__ import annotations

import numpy as np
import pytest

from emse3_cli.features.klt import bucket, predict_left
from emse3_cli.io.open import open_sequence
from emse3_cli.features import MatcherConfig, Prediction, extract_frame, match_frames
from emse3_cli.types import StereoCalib


def _bucket_reference(pts, size, per_bucket):
    """Obviously right: walk the points in order, count per bucket, keep while under the cap."""
    seen: dict = {}
    keep = []
    for i, (x, y) in enumerate(pts):
        key = (int(np.floor(x / size)), int(np.floor(y / size)))
        if seen.get(key, 0) < per_bucket:
            keep.append(i)
        seen[key] = seen.get(key, 0) + 1
    return np.array(keep, dtype=np.int64)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("size,per_bucket", [(50.0, 1), (50.0, 3), (17.5, 2), (400.0, 8)])
def test_bucket_equals_the_reference(seed, size, per_bucket):
    rng = np.random.default_rng(seed)
    pts = rng.uniform([0, 0], [1226, 370], size=(int(rng.integers(0, 800)), 2))
    got = bucket(pts, size, per_bucket)
    assert np.array_equal(got, _bucket_reference(pts, size, per_bucket))
    # each bucket holds at most per_bucket of the kept points, and the first ones in order
    cells = np.floor(pts[got] / size).astype(int)
    _, counts = np.unique(cells, axis=0, return_counts=True)
    assert counts.size == 0 or counts.max() <= per_bucket


def test_bucket_keeps_everything_when_the_cap_is_not_reached():
    pts = np.array([[1.0, 1.0], [60.0, 1.0], [1.0, 60.0], [2.0, 2.0]])
    assert bucket(pts, 50.0, 2).tolist() == [0, 1, 2, 3]
    assert bucket(pts, 50.0, 1).tolist() == [0, 1, 2]
    assert bucket(np.zeros((0, 2)), 50.0, 1).tolist() == []


@pytest.mark.parametrize("key,value", [("klt_bucket_px", 0.0), ("klt_bucket_max", 0),
                                       ("klt_temporal_levels", -1), ("klt_lk_iterations", 0),
                                       ("klt_lk_epsilon_px", 0.0)])
def test_klt_knobs_are_validated(key, value):
    with pytest.raises(ValueError, match=key):
        MatcherConfig(detector="klt", **{key: value})


# ---------------------------------------------------------------------------------------------
# the temporal track started from a motion prediction
# ---------------------------------------------------------------------------------------------

CALIB = StereoCalib(f=700.0, cx=600.0, cy=180.0, baseline=0.5, width=1200, height=360)


def _project(X, c):
    return np.stack([c.f * X[:, 0] / X[:, 2] + c.cx, c.f * X[:, 1] / X[:, 2] + c.cy], axis=1)


def test_predict_left_moves_points_as_the_motion_does():
    rng = np.random.default_rng(3)
    X = rng.uniform([-4, -1, 5], [4, 1, 30], size=(200, 3))       # points in camera t-1, m
    xl = _project(X, CALIB)
    d = CALIB.f * CALIB.baseline / X[:, 2]
    obs = np.column_stack([xl, xl[:, 0] - d, xl[:, 1]])
    ang = np.radians(2.0)                                          # camera t: yaw 2 deg, 1 m on
    R = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.1, 0.0, 1.0]
    Xt = (X - T[:3, 3]) @ R                                        # the same points in camera t
    want = _project(Xt, CALIB)
    got = predict_left(obs, Prediction(T, CALIB), (CALIB.height, CALIB.width))
    inside = (want[:, 0] >= 0) & (want[:, 0] <= CALIB.width - 1) & (want[:, 1] >= 0) \
        & (want[:, 1] <= CALIB.height - 1)
    assert inside.sum() > 150
    assert np.allclose(got[inside], want[inside], atol=1e-6)
    assert np.array_equal(got[~inside], obs[~inside, :2])          # outside: the t-1 position
    same = predict_left(obs, Prediction(np.eye(4), CALIB), (CALIB.height, CALIB.width))
    assert np.allclose(same, obs[:, :2], atol=1e-9)


@pytest.fixture(scope="module")
def kitti012(shared_data):
    seq = open_sequence(shared_data / "kitti_odometry" / "sequences" / "06")
    poses = np.loadtxt(shared_data / "kitti_odometry" / "poses" / "06.txt").reshape(-1, 3, 4)
    T = [np.vstack([p, [0, 0, 0, 1]]) for p in poses[:3]]
    cfg = MatcherConfig(detector="klt")
    frames = [extract_frame(*seq.load(i), seq.calib, cfg) for i in range(3)]
    return seq.calib, cfg, frames, np.linalg.inv(T[0]) @ T[1], np.linalg.inv(T[1]) @ T[2]


def test_predicted_tracks_agree_with_the_ground_truth(kitti012):
    """Frames 1 -> 2 of KITTI 06 with the constant-velocity prediction (the ground-truth motion
    0 -> 1): as many quads as without it, and their points move as the true motion 1 -> 2 says."""
    calib, cfg, (_, f1, f2), T01, T12 = kitti012
    plain = match_frames(f1, f2, cfg)
    pred = match_frames(f1, f2, cfg, Prediction(T01, calib))
    assert len(pred) >= 0.95 * len(plain) and len(pred) >= 200, (len(pred), len(plain))
    # the tracked left points at t against the true projection of their t-1 stereo points (the
    # ground truth itself is ~1.7 px off at this level, see test_matcher): as close as the
    # tracks started at the t-1 positions
    def err(m):
        true = predict_left(m.prev, Prediction(T12, calib), (calib.height, calib.width))
        return np.linalg.norm(m.curr[:, :2] - true, axis=1)
    e_pred, e_plain = err(pred), err(plain)
    assert np.median(e_pred) < 3.0 and np.mean(e_pred < 6.0) > 0.9, np.percentile(e_pred, [50, 90])
    assert np.median(e_pred) <= np.median(e_plain) + 0.1
    # and the tracks found from the prediction are the ones found from the t-1 positions
    common = {tuple(np.round(r, 6)) for r in plain.prev} & {tuple(np.round(r, 6)) for r in pred.prev}
    assert len(common) >= 0.9 * len(plain)


@pytest.fixture(scope="module")
def demo3(tmp_path_factory):
    """Three rendered frames of the demo loop and their KLT features."""
    from conftest import render_demo_clip
    seq = open_sequence(render_demo_clip(tmp_path_factory, 3))
    cfg = MatcherConfig(detector="klt")
    return cfg, [extract_frame(*seq.load(i), seq.calib, cfg) for i in range(3)]


def test_continued_tracks_come_first_with_fresh_corners_only_away_from_them(demo3):
    """continue_tracks: the tracked points of t (their observations and covariances at t) lead,
    bucketed with the cap; a fresh corner is kept only away from every tracked point; the next
    match then follows the same points on, and carry_forward without the option is the
    identity."""
    from dataclasses import replace

    from emse3_cli.features import carry_forward
    from emse3_cli.features.klt import continue_tracks
    cfg, (f0, f1, f2) = demo3
    m = match_frames(f0, f1, cfg)
    c = continue_tracks(f1, m, cfg)
    assert carry_forward(f1, m, cfg) is f1
    assert carry_forward(f1, m, replace(cfg, klt_continue_tracks=True)).obs.tobytes() \
        == c.obs.tobytes()
    tr = {tuple(r): i for i, r in enumerate(np.asarray(m.curr))}
    is_track = np.array([tuple(r) in tr for r in c.obs])
    n_t = int(is_track.sum())
    assert n_t >= 0.9 * len(m) and len(m) >= 100, (n_t, len(m))   # the cap drops a few at most
    assert is_track[:n_t].all()                                      # tracks lead
    for i in np.flatnonzero(is_track):                               # covariances carried along
        assert np.array_equal(c.cov[i], m.cov_curr[tr[tuple(c.obs[i])]])
    fresh = c.obs[~is_track]
    assert len(fresh) > 0
    d = np.linalg.norm(fresh[:, None, :2] - np.asarray(m.curr)[None, :, :2], axis=2).min(axis=1)
    assert d.min() > cfg.klt_min_distance_px - 1.5, d.min()          # integer-pixel mask
    cell = np.floor(c.obs[:, :2] / cfg.klt_bucket_px).astype(int)
    _, counts = np.unique(cell, axis=0, return_counts=True)
    assert counts.max() <= cfg.klt_bucket_max
    nxt = match_frames(c, f2, cfg)
    went_on = np.mean([tuple(r) in tr for r in nxt.prev])
    assert went_on > 0.6, went_on                                    # the same points, on
    assert not any(tuple(r) in tr for r in match_frames(f1, f2, cfg).prev)   # fresh ones only
