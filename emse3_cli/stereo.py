"""Stereo landmarks: triangulation, covariance propagation and projection (METHOD.md section 1).

Image observations are (x_l, y_l, x_r, y_r) in absolute pixels of the rectified pair; points are
in metres in the left camera frame (x right, y down, z forward). Everything is batched over N.
"""
from __future__ import annotations

import math

import numpy as np

from .geometry import SE3
from .geometry.covariance import inv3
from .types import ImageNoise, Landmarks, Matches, StereoCalib

__all__ = ["triangulate", "triangulation_jacobian", "triangulation_bias", "project",
           "prev_jacobian", "predict_curr",
           "vertical_disparity", "band_loss", "epipolar_gate",
           "landmarks_from_matches", "landmarks_from_observations", "covariances_at_fused_points"]


def _centred(obs: np.ndarray, calib: StereoCalib):
    obs = np.asarray(obs, dtype=float)
    xl = obs[..., 0] - calib.cx
    yl = obs[..., 1] - calib.cy
    xr = obs[..., 2] - calib.cx
    return xl, yl, xr


def triangulation_jacobian(obs: np.ndarray, calib: StereoCalib) -> np.ndarray:
    """Jacobian of eq. 15 with respect to (x_l, y_l, x_r, y_r) (eq. 16), (N, 4) -> (N, 3, 4)."""
    xl, yl, xr = _centred(obs, calib)
    b, f = calib.baseline, calib.f
    d = xl - xr
    g = b / d
    g2 = b / (d * d)
    z = np.zeros_like(d)
    return np.stack([
        np.stack([g - xl * g2, z, xl * g2, z], -1),
        np.stack([-yl * g2, g, yl * g2, z], -1),
        np.stack([-f * g2, z, f * g2, z], -1),
    ], -2)


def triangulation_bias(obs: np.ndarray, obs_cov: np.ndarray, calib: StereoCalib) -> np.ndarray:
    """Second-order bias ``E[v(obs + n)] - v(obs)`` of eq. 15 under zero-mean image noise n.

    ``bias_k = 1/2 tr(H_k Σ)`` with H_k the Hessian of component k in (x_l, y_l, x_r, y_r) and
    Σ = diag(Σ_l, Σ_r). In closed form, with d the disparity and σ_d^2 = σ_xl^2 + σ_xr^2::

        bias_x = x_l b σ_d^2 / d^3 - b σ_xl^2 / d^2
        bias_y = y_l b σ_d^2 / d^3 - b σ_xl,yl / d^2
        bias_z = f b σ_d^2 / d^3

    Because 1/d is convex, triangulated depth is too long on average by about z σ_d^2 / d^2; the
    relative bias grows with z^2 (METHOD.md section 7). Returns (N, 3) metres.
    """
    xl, yl, xr = _centred(obs, calib)
    b, f = calib.baseline, calib.f
    d = xl - xr
    c = np.asarray(obs_cov, dtype=float)
    sxl = c[:, 0, 0, 0]
    sxyl = c[:, 0, 0, 1]
    sd2 = sxl + c[:, 1, 0, 0]
    d2 = d * d
    d3 = d2 * d
    return np.stack([
        xl * b * sd2 / d3 - b * sxl / d2,
        yl * b * sd2 / d3 - b * sxyl / d2,
        f * b * sd2 / d3,
    ], -1)


def triangulate(obs: np.ndarray, obs_cov: np.ndarray, calib: StereoCalib,
                bias_correction: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate stereo observations and propagate their covariance (eq. 15-17).

    Parameters
    ----------
    obs : array, shape (N, 4)
        (x_l, y_l, x_r, y_r), absolute pixels, positive disparity x_l - x_r.
    obs_cov : array, shape (N, 2, 2, 2)
        2x2 covariances in px^2 of the left ([:, 0]) and right ([:, 1]) image point.
    calib : StereoCalib
    bias_correction : bool
        Subtract the second-order triangulation bias (:func:`triangulation_bias`).

    Returns
    -------
    points : array, shape (N, 3)   metres, left camera frame
    covs : array, shape (N, 3, 3)  m^2, ``J diag(Σ_l, Σ_r) J^T``
    """
    xl, yl, xr = _centred(obs, calib)
    f = calib.f
    d = xl - xr
    g = calib.baseline / d                  # z / f
    g2 = g / d                              # b / d^2
    pts = np.empty(xl.shape + (3,))
    pts[..., 0] = xl * g
    pts[..., 1] = yl * g
    pts[..., 2] = f * g
    # Σ_v = J_l Σ_l J_l^T + J_r Σ_r J_r^T (eq. 17) in closed form. With v = (x_l, y_l, f) and
    # E = [e_x, e_y], eq. 16 is J_l = g E - g2 v e_x^T and J_r = [g2 v, 0], so
    #   Σ_v = g^2 E Σ_l E^T - g g2 (u v^T + v u^T) + g2^2 (σ_xl^2 + σ_xr^2) v v^T,
    # u = Σ_l e_x = (σ_xl^2, σ_xl,yl, 0): 6 products per point instead of four batched 3x2
    # matrix products (3.5x faster on 600 points; equal to them to rounding, tests/test_stereo.py)
    c = np.asarray(obs_cov, dtype=float)
    l00, l01, l11 = c[:, 0, 0, 0], c[:, 0, 0, 1], c[:, 0, 1, 1]
    s = g2 * g2 * (l00 + c[:, 1, 0, 0])
    gg2 = g * g2
    gg = g * g
    v = (xl, yl, f)
    u = (l00, l01, 0.0)
    top = ((gg * l00, gg * l01, 0.0), (None, gg * l11, 0.0), (None, None, 0.0))
    covs = np.empty(xl.shape + (3, 3))
    for i in range(3):                      # the 6 entries of the symmetric 3x3, each (N,)
        for j in range(i, 3):
            covs[:, i, j] = covs[:, j, i] = (s * v[i] * v[j] - gg2 * (u[i] * v[j] + v[i] * u[j])
                                             + top[i][j])
    if bias_correction:
        pts = pts - triangulation_bias(obs, obs_cov, calib)
    return pts, covs


def project(points: np.ndarray, calib: StereoCalib) -> np.ndarray:
    """Inverse of eq. 15: points (N, 3) in the left camera frame -> (x_l, y_l, x_r, y_r) (N, 4)."""
    p = np.asarray(points, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    xl = calib.f * x / z + calib.cx
    yl = calib.f * y / z + calib.cy
    xr = calib.f * (x - calib.baseline) / z + calib.cx
    return np.stack([xl, yl, xr, yl], -1)


def prev_jacobian(f: float, b: float) -> np.ndarray:
    """The t-1 stereo measurement of an inverse-depth point ``p = (x/z, y/z, 1/z)`` (t-1 left
    camera) is linear in it: centred ``(x_l, y_l, x_r) = A p``; A (3, 3)."""
    return np.array([[f, 0, 0], [0, f, 0], [f, 0, -f * b]], dtype=float)


def predict_curr(p: np.ndarray, R: np.ndarray, t: np.ndarray, f: float, b: float):
    """The t stereo measurement of inverse-depth points under T_prev_curr = (R, t) [ours].

    p : (..., N, 3) ``(x/z, y/z, 1/z)`` in the t-1 left camera; R (..., 3, 3), t (..., 3).
    Predicts centred (x_l, y_l, x_r) (eq. 15 reads no y_r).
    Returns (uc (..., N, 3) centred px; v (..., N, 3) = (p_x, p_y, 1) - p_z t;
    q (..., N, 3) = R^T v = p_z T^-1 P; iz = 1 / q_z (..., N); J_q (..., N, 3, 3) =
    d uc / d q). uc also depends on p_z directly: d x_r / d p_z holds ``-f b iz`` more.
    """
    ones = np.ones(p.shape[:-1] + (1,))
    v = np.concatenate([p[..., :2], ones], -1) - p[..., 2:] * t[..., None, :]
    q = v @ R   # rows: R^T v
    iz = 1.0 / q[..., 2]
    uc = f * np.stack([q[..., 0], q[..., 1], q[..., 0] - b * p[..., 2]], -1) * iz[..., None]
    jq = np.zeros(q.shape[:-1] + (3, 3))
    jq[..., 0, 0] = jq[..., 1, 1] = jq[..., 2, 0] = f * iz
    jq[..., :, 2] = -uc * iz[..., None]
    return uc, v, q, iz, jq


#: fewest stereo matches whose rows give a median and spread (:func:`vertical_disparity`,
#: :func:`epipolar_gate`)
MIN_ROW_MATCHES = 8


def vertical_disparity(obs: np.ndarray,
                       min_matches: int = MIN_ROW_MATCHES) -> tuple[float, float]:
    """The rectification residual of one frame's stereo matches [ours]: median and robust
    spread of ``y_l - y_r``, px.

    In a rectified pair a point lies on the same row in both images, so eq. 15 reads y from the
    left image only and the matcher accepts ``|y_l - y_r|`` up to ``epipolar_band_px``. What the
    matches show beyond the features' own noise is the calibration's: a constant (a vertical
    offset of the right camera) or a pattern over the image (KITTI 06: up to ~1 px in the image
    corners, README). The detectors measure y_r independently of y_l (SIFT and ORB detect on
    both images, LK tracks in 2-D), so the figure is the images' own.

    obs : array, shape (N, 4)   (x_l, y_l, x_r, y_r), px
    Returns (median, 1.4826 * median absolute deviation) px; (nan, nan) with fewer than
    ``min_matches`` matches.
    """
    o = np.asarray(obs, dtype=float)
    if len(o) < min_matches:
        return float("nan"), float("nan")
    return _median_spread(o[:, 1] - o[:, 3])


def _median_spread(x: np.ndarray) -> tuple[float, float]:
    """Median and 1.4826 * median absolute deviation (the Gaussian sigma) of x (N,)."""
    med = float(np.median(x))
    return med, float(1.4826 * np.median(np.abs(x - med)))


def band_loss(median_px: float, spread_px: float, band_px: float) -> float:
    """Share of true stereo matches outside the epipolar band ``|y_l - y_r| <= band_px`` when
    ``y_l - y_r`` is Gaussian with this median and spread (:func:`vertical_disparity`), in [0, 1];
    nan when either is undefined. The matches that are seen are the ones inside the band, so a
    large loss is understated, never invented."""
    if not (np.isfinite(median_px) and np.isfinite(spread_px)):
        return float("nan")
    s = max(float(spread_px), 1e-9) * math.sqrt(2.0)
    return 0.5 * (math.erfc((band_px - median_px) / s) + math.erfc((band_px + median_px) / s))


def epipolar_gate(matches: Matches, k: float, floor_px: float,
                  min_matches: int = MIN_ROW_MATCHES) -> tuple[np.ndarray, float]:
    """Quads whose two stereo matches both sit on the frame's own row offset [ours].

    The epipolar band (``epipolar_band_px``, 2 px) is what the matcher allows before anything is
    known of the images. Once a frame's quads exist, the rows of their stereo matches measure
    the rectification directly (:func:`vertical_disparity`): in a rectified pair
    ``e = y_l - y_r`` of a true match scatters around one value m with a robust spread s, and a
    match far outside it sits on another image structure (typically a near-horizontal edge,
    where the row is well defined but the position along the edge, and with it x_r and the
    disparity, is not; the one landmark behind EuRoC's largest frame error is such a match, 4 s
    (spreads) off its row inside the band). A quad is kept when both its halves pass the modified
    z-score test of Iglewicz and Hoaglin (1993),

        |e - m| <= max(k * 1.4826 * MAD(e), floor_px),   m = median(e),

    with m and MAD over both halves of all the frame's quads (2N values) and k = 3.5 their
    recommended cut (a Gaussian would lose 4.7e-4 per half). The rows of real matches are
    heavier-tailed than that: the test drops about 1 % of the quads on KITTI 06, 7 % on EuRoC
    and 10 % on the rendered loops (SIFT), and the RPE rotation of EuRoC and of every rendered
    loop improves while KITTI's stays within 0.1 % (README). It is opt-in
    (``matcher.epipolar_mad_k``) because it drops static quads about twice as often as those
    on a lorry driving alongside, which tips a scene at the edge of what em-refine tells apart
    (README). ``floor_px`` keeps the test from collapsing on near-perfect images
    (MAD -> 0). A calibration that leaves a pattern over the image (KITTI: ~1 px in the
    corners) widens s, so the test then loosens instead of cutting the corners away.

    matches : Matches of N quads (px); k : float > 0; floor_px : float >= 0, px
    Returns (keep, threshold): keep (N,) bool, and the threshold on |e - m| in px (nan and all
    kept with fewer than ``min_matches`` quads).
    """
    n = len(matches)
    if n < min_matches:
        return np.ones(n, dtype=bool), float("nan")
    e_prev = matches.prev[:, 1] - matches.prev[:, 3]
    e_curr = matches.curr[:, 1] - matches.curr[:, 3]
    m, spread = _median_spread(np.concatenate([e_prev, e_curr]))
    thr = max(k * spread, float(floor_px))
    return (np.abs(e_prev - m) <= thr) & (np.abs(e_curr - m) <= thr), thr


def landmarks_from_observations(obs_prev: np.ndarray, cov_prev: np.ndarray, obs_curr: np.ndarray,
                                cov_curr: np.ndarray, calib: StereoCalib,
                                bias_correction: bool = False) -> Landmarks:
    """Triangulate stereo observations at t-1 and t (each (N, 4) px with (N, 2, 2, 2) px^2
    covariances) into a :class:`Landmarks` pair that remembers its image noise."""
    p_prev, c_prev = triangulate(obs_prev, cov_prev, calib, bias_correction)
    p_curr, c_curr = triangulate(obs_curr, cov_curr, calib, bias_correction)
    return Landmarks(p_prev, p_curr, c_prev, c_curr, ImageNoise(cov_prev, cov_curr, calib,
                                                              obs_prev, obs_curr))


def landmarks_from_matches(matches: Matches, calib: StereoCalib,
                           bias_correction: bool = False) -> Landmarks:
    """Triangulate both halves of quad matches into a :class:`Landmarks` pair (prev, curr)."""
    return landmarks_from_observations(matches.prev, matches.cov_prev, matches.curr,
                                       matches.cov_curr, calib, bias_correction)


def covariances_at_fused_points(lms: Landmarks, motion: SE3) -> Landmarks:
    """Re-evaluate the landmark covariances (eq. 16, 17) at the fused point estimates [ours].

    The covariance of a triangulated point depends on its disparity (σ_z ∝ z^2), and eq. 16
    evaluated at the *measured* disparity correlates each weight with that point's own error:
    a point measured too far gets too little weight, one measured too near too much, and a
    covariance-weighted fit comes out biased (about 0.15 % short in forward motion at 5-60 m,
    0.5 px) with a NEES well above its 6 dof. Given a motion estimate T_prev_curr, the two
    measurements of a landmark are fused (``p = (Σy^-1 + Σ'^-1)^-1 (Σy^-1 y + Σ'^-1 (R x + t))``,
    Σ' = R Σx R^T), projected into both stereo frames, and the Jacobian of eq. 15 is evaluated
    there. The points themselves are unchanged. Needs ``lms.noise``; returns ``lms`` unchanged
    without it.
    """
    if lms.noise is None or len(lms) == 0:
        return lms
    R, t = motion.rotation, motion.trans
    A = inv3(lms.cov_prev)              # closed-form 3x3 inverses: LAPACK's per-matrix call
    B = inv3(R @ lms.cov_curr @ R.T)     # costs ~6x more on these stacks
    rhs = np.einsum("nij,nj->ni", A, lms.prev) + np.einsum("nij,nj->ni", B, lms.curr @ R.T + t)
    fused = np.einsum("nij,nj->ni", inv3(A + B), rhs)
    calib = lms.noise.calib
    ok = fused[:, 2] > 1e-3
    cov_prev = lms.cov_prev.copy()
    cov_curr = lms.cov_curr.copy()
    _, cp = triangulate(project(fused[ok], calib), lms.noise.cov_prev[ok], calib)
    _, cc = triangulate(project(motion.inverse().apply(fused[ok]), calib), lms.noise.cov_curr[ok],
                        calib)
    cov_prev[ok] = cp
    cov_curr[ok] = cc
    return Landmarks(lms.prev, lms.curr, cov_prev, cov_curr, lms.noise)
