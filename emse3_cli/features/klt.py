"""Tracked corners, ``detector="klt"`` [ours] (the fast mode): no descriptors (METHOD.md section 1).

Each frame detects its own corners on the left image (``cv2.goodFeaturesToTrack`` with a minimum
distance for spread, then at most ``klt_bucket_max`` of the strongest per ``klt_bucket_px``
bucket, LIBVISO2's bucketing, refined by ``cv2.cornerSubPix``); stereo matches by pyramidal
Lucas-Kanade left -> right (into the right image at the left's gain, :func:`match_gain`), kept when the right -> left track returns within
``klt_max_roundtrip_px`` (left-right consistency), inside the epipolar band and the disparity
range; with ``klt_row_refine`` x_r is then refined on the row y_l
(:mod:`emse3_cli.features.subpixel`, search +-1 px, minimum ZNCC), else LK's own sub-pixel x_r
is kept (as accurate on every shared clip, issue 11). Temporal: the
stereo points of t-1 are tracked prev-left -> curr-left by LK with the forward-backward round trip
(back-and-forth consistency), and each tracked point gets its stereo observation at t by the same
left -> right LK, started at the t-1 disparity; the quad is (stereo obs at t-1, stereo obs at t).
FrameFeatures.tracking carries the images and the eq. 18 normalisation the next frame needs;
``desc`` is (K, 0). LK is batched by OpenCV (no loop). Feature size s of eq. 18 is the constant
``klt_block_size_px``; the strength reference g_ref is the frame's own (the tracked points at t
use frame t's).
"""
from __future__ import annotations

import time
from dataclasses import replace

import cv2
import numpy as np

from ..types import Matches
from .common import DETECTORS, MatcherConfig, _empty_frame
from .covariance import grammian_at, grammian_covariance
from .subpixel import refine_disparity
from .types import FrameFeatures, KltTrack, Prediction

__all__ = ["extract_klt", "match_klt", "bucket", "predict_left", "lk_stereo",
           "match_gain", "track_images", "continue_tracks"]


_GUIDED_LEVELS = 2   # LK levels of the stereo track started at the t-1 disparity (it moves little)


def match_gain(right: np.ndarray, left: np.ndarray) -> np.ndarray:
    """The right image with the left image's mean and standard deviation, uint8 (H, W).

    Lucas-Kanade assumes brightness constancy; two cameras with their own exposure (EuRoC's
    differ by ~16 grey levels in mean) break it, and LK then fails on most points or converges
    falsely. One global gain and offset, r' = a r + b with a = std_l / std_r and
    b = mean_l - a mean_r (saturated to 0..255), restores it to first order. ZNCC (the row
    refinement) and the eq. 18 Grammians keep the original images."""
    ml, sl = cv2.meanStdDev(left)
    mr, sr = cv2.meanStdDev(right)
    a = float(sl[0, 0]) / max(float(sr[0, 0]), 1e-6)
    return cv2.addWeighted(right, a, right, 0.0, float(ml[0, 0]) - a * float(mr[0, 0]))


def track_images(L: np.ndarray, R: np.ndarray, config: MatcherConfig, refine: bool,
                 size_ref: float = 1.0) -> KltTrack:
    """The images a left -> right LK needs (:class:`KltTrack`, strength_ref 1 until the frame's
    own is known): float32 copies only when x_r gets the ZNCC refinement, the gain-matched right
    image with ``stereo_gain_match``."""
    return KltTrack(L, R, L.astype(np.float32) if refine else None,
                    R.astype(np.float32) if refine else None, float(size_ref), 1.0,
                    match_gain(R, L) if config.stereo_gain_match else None)


def _row_refine(config: MatcherConfig) -> bool:
    """Whether LK's x_r gets the ZNCC row refinement of the descriptor modes."""
    return bool(config.subpixel and config.klt_row_refine)


def _lk_criteria(config: MatcherConfig) -> tuple:
    return (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, int(config.klt_lk_iterations),
            float(config.klt_lk_epsilon_px))


def bucket(pts: np.ndarray, size: float, per_bucket: int) -> np.ndarray:
    """Indices of the first ``per_bucket`` points in each ``size`` x ``size`` px bucket.

    pts : array, shape (N, 2) px, strongest first (goodFeaturesToTrack's order), so the strongest
    of each bucket are kept (LIBVISO2's bucketing spreads the features over the image). Returns
    the kept indices in their original order, (M,).
    """
    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    cell = np.floor(np.asarray(pts, dtype=np.float64) / size).astype(np.int64)
    key = cell[:, 1] * (int(cell[:, 0].max()) + 1) + cell[:, 0]
    order = np.argsort(key, kind="stable")               # by bucket, strength order inside
    k = key[order]
    first = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    rank = np.arange(len(k)) - np.repeat(first, np.diff(np.r_[first, len(k)]))
    return np.sort(order[rank < per_bucket])


def _round_trip(img_a: np.ndarray, img_b: np.ndarray, pts: np.ndarray, guess: np.ndarray,
                config: MatcherConfig, levels: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pyramidal LK a -> b from ``guess`` and back b -> a (``levels``: default the config's); (N, 2) -> pts in b (N, 2), ok (N,).

    ok: both tracks converged and the backward track returns within ``klt_max_roundtrip_px``
    of the start (left-right / forward-backward consistency). One batched OpenCV call each way.
    (OpenCV's Python binding takes images only, not prebuilt pyramids: each call builds them.)
    """
    n = len(pts)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    w = int(config.klt_window_px)
    kw = dict(winSize=(w, w), maxLevel=int(config.klt_pyramid_levels if levels is None else levels), criteria=_lk_criteria(config),
              flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    a = np.ascontiguousarray(pts, dtype=np.float32).reshape(-1, 1, 2)
    g = np.ascontiguousarray(guess, dtype=np.float32).reshape(-1, 1, 2)
    b, st, _ = cv2.calcOpticalFlowPyrLK(img_a, img_b, a, g.copy(), **kw)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(img_b, img_a, b, a.copy(), **kw)
    b = b.reshape(-1, 2).astype(np.float64)
    err = np.linalg.norm(back.reshape(-1, 2).astype(np.float64) - pts, axis=1)
    ok = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & np.all(np.isfinite(b), axis=1) \
        & (err <= config.klt_max_roundtrip_px)
    return b, ok


def lk_stereo(tr: KltTrack, pl: np.ndarray, guess_xr: np.ndarray, config: MatcherConfig,
              width: int, refine: bool, levels: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stereo observations of left points (N, 2): LK left -> right along the rectified row.

    Returns obs (N, 4) (x_l, y_l, x_r, y_r) and ok (N,): round trip, |y_l - y_r| <= band,
    disparity within [min, max], optional row refinement of x_r (``config.klt_row_refine`` and
    ``config.subpixel``, as the descriptor modes: ZNCC + Gauss-Newton on the row y_l, minimum
    ZNCC).
    """
    n = len(pl)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0, dtype=bool)
    guess = np.column_stack([guess_xr, pl[:, 1]])
    right = tr.right if tr.right_lk is None else tr.right_lk
    pr, ok = _round_trip(tr.left, right, pl, guess, config, levels)
    obs = np.concatenate([pl, pr], axis=1)
    if refine and ok.any():
        xr, z, sub_ok = refine_disparity(tr.left_f, tr.right_f, obs[ok],
                                         config.subpixel_patch_radius_px, 1,
                                         config.subpixel_iterations)
        idx = np.flatnonzero(ok)
        obs[idx, 2] = xr
        ok[idx] = np.abs(xr - pr[idx, 0]) < 1.0
        ok[idx] &= z >= config.subpixel_min_zncc
    d = obs[:, 0] - obs[:, 2]
    ok &= (np.abs(obs[:, 1] - obs[:, 3]) <= config.epipolar_band_px) \
        & (d >= config.min_disparity_px) & (d <= config.max_disparity_px) \
        & (obs[:, 2] >= 0) & (obs[:, 2] <= width - 1)
    return obs, ok


def _grammians(tr: KltTrack, obs: np.ndarray, config: MatcherConfig) -> np.ndarray:
    """Eq. 18 Grammians (2K, 2, 2) of stereo observations (K, 4): left rows, then right rows."""
    r = config.grammian_radius_px
    return np.concatenate([grammian_at(tr.left, obs[:, 0:2], r),
                           grammian_at(tr.right, obs[:, 2:4], r)])


def _klt_cov(tr: KltTrack, obs: np.ndarray, config: MatcherConfig,
             G: np.ndarray | None = None) -> np.ndarray:
    """Eq. 18 covariances (K, 2, 2, 2) of stereo observations, with the frame's normalisation
    (``G``: their :func:`_grammians`, when already at hand)."""
    k = len(obs)
    if G is None:
        G = _grammians(tr, obs, config)
    cov = grammian_covariance(G, np.full(2 * k, tr.size_ref), config.feature_sigma_px,
                              config.grammian_min_eig_ratio, tr.size_ref, tr.strength_ref)
    return np.stack([cov[:k], cov[k:]], axis=1)


def extract_klt(L: np.ndarray, R: np.ndarray, config: MatcherConfig, t0: float) -> FrameFeatures:
    """Corners on the left image, LK stereo matches (see :func:`emse3_cli.features.extract_frame`)."""
    det = DETECTORS["klt"]
    h, w = L.shape
    timings = {}
    if min(L.shape) < config.min_image_size_px or int(L.max()) == int(L.min()) \
            or int(R.max()) == int(R.min()):
        timings.update(detect=(time.perf_counter() - t0) * 1e3, stereo=0.0, subpixel=0.0,
                       covariance=0.0)
        timings["total"] = timings["detect"]
        return _empty_frame(det, 0, 0, timings)

    def corners():
        c = cv2.goodFeaturesToTrack(L, maxCorners=int(config.n_features),
                                    qualityLevel=float(config.klt_quality_level),
                                    minDistance=float(config.klt_min_distance_px),
                                    blockSize=int(config.klt_block_size_px))
        if c is None or len(c) == 0:
            return np.zeros((0, 2))
        if config.klt_bucket_px is not None:
            c = c[bucket(c.reshape(-1, 2), config.klt_bucket_px, config.klt_bucket_max)]
        r = int(config.klt_subpixel_radius_px)
        if r > 0:
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.01)
            c0 = c.copy()
            c = cv2.cornerSubPix(L, c, (r, r), (-1, -1), crit)
            moved = np.linalg.norm((c - c0).reshape(-1, 2), axis=1) <= r
            c = np.where(moved[:, None], c.reshape(-1, 2), c0.reshape(-1, 2))
        return c.reshape(-1, 2).astype(np.float64)

    pl = corners()
    sub = _row_refine(config)
    tr = track_images(L, R, config, sub, config.klt_block_size_px)
    t1 = time.perf_counter()
    timings["detect"] = (t1 - t0) * 1e3
    n_left = len(pl)
    obs, ok = lk_stereo(tr, pl, pl[:, 0] - config.min_disparity_px, config, w, sub)
    obs = obs[ok]
    t2 = time.perf_counter()
    timings["stereo"] = (t2 - t1) * 1e3
    timings["subpixel"] = 0.0           # part of "stereo" (LK is sub-pixel)
    if len(obs) == 0:
        timings["covariance"] = 0.0
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FrameFeatures(np.zeros((0, 4)), np.zeros((0, 2, 2, 2)), np.zeros((0, 0), np.float32),
                             n_left, 0, timings, tr)
    G = _grammians(tr, obs, config)
    strength = float(np.median(0.5 * (G[:, 0, 0] + G[:, 1, 1])))
    tr = replace(tr, strength_ref=max(strength, 1e-9))
    cov = _klt_cov(tr, obs, config, G)     # the same Grammians, computed once
    t3 = time.perf_counter()
    timings["covariance"] = (t3 - t2) * 1e3
    timings["total"] = (t3 - t0) * 1e3
    return FrameFeatures(obs, cov, np.zeros((len(obs), 0), np.float32), n_left, len(obs),
                         timings, tr)


def predict_left(obs: np.ndarray, prediction: Prediction, shape: tuple[int, int]) -> np.ndarray:
    """Where the stereo points of t-1 are predicted on the left image at t.

    obs : array, shape (N, 4)   (x_l, y_l, x_r, y_r) at t-1, px; triangulated with the
    prediction's calibration, moved by the inverse of T_prev_curr and projected. Points whose
    prediction falls behind the camera (z < 0.1 m) or outside the ``shape`` (H, W) image keep
    their t-1 position. Returns (N, 2) px.
    """
    c = prediction.calib
    o = np.asarray(obs, dtype=np.float64)
    d = np.maximum(o[:, 0] - o[:, 2], 1e-3)
    z = c.f * c.baseline / d
    P = np.stack([(o[:, 0] - c.cx) * z / c.f, (o[:, 1] - c.cy) * z / c.f, z], axis=1)
    T = np.linalg.inv(np.asarray(prediction.T_prev_curr, dtype=np.float64))
    Q = P @ T[:3, :3].T + T[:3, 3]
    zq = Q[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.stack([c.f * Q[:, 0] / zq + c.cx, c.f * Q[:, 1] / zq + c.cy], axis=1)
    h, w = shape
    good = (zq > 0.1) & np.all(np.isfinite(u), axis=1) & (u[:, 0] >= 0) & (u[:, 0] <= w - 1) \
        & (u[:, 1] >= 0) & (u[:, 1] <= h - 1)
    return np.where(good[:, None], u, o[:, :2])


def match_klt(prev: FrameFeatures, curr: FrameFeatures, config: MatcherConfig,
              empty: Matches, prediction: Prediction | None = None) -> Matches:
    """Quads by tracking: prev-left points -> curr-left (LK, forward-backward), then curr-right
    by LK along the row from the tracked point (started at the previous disparity).

    With a ``prediction`` the forward track starts where the predicted motion puts each point
    (:func:`predict_left`), on ``klt_predicted_levels`` pyramid levels instead of
    ``klt_temporal_levels`` (the track has little left to find)."""
    a, b = prev.tracking, curr.tracking
    if a is None or b is None or len(prev) == 0 or len(curr) == 0:
        return empty
    if a.left.shape != b.left.shape:
        raise ValueError(f"prev and curr images differ in size: {a.left.shape} vs {b.left.shape}")
    h, w = b.left.shape
    p0 = np.asarray(prev.obs[:, :2], dtype=np.float64)
    if prediction is None:
        p1, ok = _round_trip(a.left, b.left, p0, p0, config, config.klt_temporal_levels)
    else:
        guess = predict_left(prev.obs, prediction, (h, w))
        p1, ok = _round_trip(a.left, b.left, p0, guess, config, config.klt_predicted_levels)
    ok &= (p1[:, 0] >= 0) & (p1[:, 0] <= w - 1) & (p1[:, 1] >= 0) & (p1[:, 1] <= h - 1)
    if config.max_temporal_motion_px is not None:
        ok &= np.linalg.norm(p1 - p0, axis=1) <= config.max_temporal_motion_px
    idx = np.flatnonzero(ok)
    disp0 = prev.obs[idx, 0] - prev.obs[idx, 2]
    obs, sok = lk_stereo(b, p1[idx], p1[idx, 0] - disp0, config, w, _row_refine(config),
                         min(int(config.klt_pyramid_levels), _GUIDED_LEVELS))
    idx, obs = idx[sok], obs[sok]
    if len(idx) == 0:
        return empty
    # two tracks converging on one location: keep neither (ambiguous)
    _, inv, cnt = np.unique(np.round(obs[:, :2] * 2.0), axis=0, return_inverse=True,
                            return_counts=True)
    uniq = cnt[inv.reshape(-1)] == 1
    idx, obs = idx[uniq], obs[uniq]
    if len(idx) == 0:
        return empty
    return Matches(prev.obs[idx], obs, prev.cov[idx], _klt_cov(b, obs, config))


def _pixel(obs: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) index arrays of the nearest pixel of each left point (N, 4+) px, clipped to
    the (H, W) image."""
    h, w = shape
    return (np.clip(np.round(obs[:, 1]).astype(int), 0, h - 1),
            np.clip(np.round(obs[:, 0]).astype(int), 0, w - 1))


def continue_tracks(curr: FrameFeatures, m: Matches, config: MatcherConfig) -> FrameFeatures:
    """Frame t's points for the match t -> t+1 when tracks go on (``klt_continue_tracks``) [ours].

    The points of t-1 tracked into t (``m.curr``, (T, 4) px, with their stereo observations and
    eq. 18 covariances at t) come first, then frame t's own fresh corners (``curr``) that lie
    farther than ``klt_min_distance_px`` from every tracked point (a dilated mask, no pairwise
    distances); LIBVISO2's bucketing then keeps at most ``klt_bucket_max`` per bucket, tracks
    first. A point seen at t-1, t and t+1 so enters both motions with the same observation at
    t: its error there moves the two motions in opposite directions and cancels in the chained
    pose (less drift), while each frame-to-frame motion keeps its own error. The eq. 18
    normalisation and images of ``curr.tracking`` are kept (the tracked covariances were
    computed with them). Returns ``curr`` itself when nothing was tracked.
    """
    t = np.asarray(m.curr, dtype=np.float64)
    if len(t) == 0 or curr.tracking is None:
        return curr
    shape = curr.tracking.left.shape
    r = int(np.ceil(config.klt_min_distance_px))
    taken = np.zeros(shape, np.uint8)
    taken[_pixel(t, shape)] = 1
    if r > 0:
        taken = cv2.dilate(taken, cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                            (2 * r + 1, 2 * r + 1)))
    f = curr.obs
    fresh = taken[_pixel(f, shape)] == 0
    obs = np.concatenate([t, f[fresh]])
    cov = np.concatenate([np.asarray(m.cov_curr), curr.cov[fresh]])
    if config.klt_bucket_px is not None:
        keep = bucket(obs[:, :2], config.klt_bucket_px, config.klt_bucket_max)
        obs, cov = obs[keep], cov[keep]
    return FrameFeatures(obs, cov, np.zeros((len(obs), 0), np.float32), curr.n_left,
                         curr.n_right, curr.timings_ms, curr.tracking)
