"""Triangulation (eq. 15), its covariance (eq. 16-17) and bias, against Monte-Carlo pixel noise."""
import numpy as np

from emse3_cli.stereo import project, triangulate, triangulation_bias, triangulation_jacobian
from emse3_cli.types import Matches
from scene import KITTI


def _points():
    return np.array([[2.0, -1.0, 8.0], [-6.0, 1.5, 25.0], [10.0, 0.5, 45.0]])


def test_project_triangulate_round_trip():
    P = _points()
    obs = project(P, KITTI)
    pts, _ = triangulate(obs, np.tile(np.eye(2) * 0.09, (3, 2, 1, 1)), KITTI)
    np.testing.assert_allclose(pts, P, atol=1e-10)
    assert np.allclose(obs[:, 0] - obs[:, 2], KITTI.f * KITTI.baseline / P[:, 2])


def test_jacobian_against_numerical_derivative():
    obs = project(_points(), KITTI)
    J = triangulation_jacobian(obs, KITTI)
    eps = 1e-5
    c = np.tile(np.eye(2), (3, 2, 1, 1))
    for j in range(3):  # y_r does not enter eq. 15
        d = np.zeros(4)
        d[j] = eps
        num = (triangulate(obs + d, c, KITTI)[0] - triangulate(obs - d, c, KITTI)[0]) / (2 * eps)
        np.testing.assert_allclose(J[:, :, j], num, rtol=1e-6, atol=1e-9)


def test_covariance_and_bias_match_monte_carlo():
    rng = np.random.default_rng(0)
    P = _points()
    obs = project(P, KITTI)
    sig = np.array([[0.3, 0.05], [0.05, 0.2]])
    sigr = np.array([[0.25, -0.03], [-0.03, 0.3]])
    cov2 = np.tile(np.stack([sig, sigr]), (3, 1, 1, 1))
    n = 200000
    nl = rng.multivariate_normal([0, 0], sig, (n, 3))
    nr = rng.multivariate_normal([0, 0], sigr, (n, 3))
    noisy = obs + np.concatenate([nl, nr], -1)
    pts, _ = triangulate(noisy.reshape(-1, 4), np.tile(cov2, (n, 1, 1, 1)), KITTI)
    pts = pts.reshape(n, 3, 3)
    _, cov = triangulate(obs, cov2, KITTI)
    for i in range(3):
        emp = np.cov(pts[:, i].T)
        # first order: exact up to the O(σ_d²/d²) terms, which grow with depth
        np.testing.assert_allclose(emp, cov[i], rtol=0.06 + 0.1 * (P[i, 2] / 45) ** 2,
                                   atol=1e-12)
    bias = triangulation_bias(obs, cov2, KITTI)
    emp_bias = pts.mean(axis=0) - P
    se = pts.std(axis=0) / np.sqrt(n)
    # the second-order bias explains the Monte-Carlo mean shift (z: +1 % at 45 m)
    np.testing.assert_allclose(emp_bias[:, 2], bias[:, 2], rtol=0.15, atol=4 * se[:, 2].max())
    assert emp_bias[2, 2] > 10 * se[2, 2]  # and the bias at 45 m is real
    corrected, _ = triangulate(noisy.reshape(-1, 4), np.tile(cov2, (n, 1, 1, 1)), KITTI,
                               bias_correction=True)
    resid = corrected.reshape(n, 3, 3).mean(axis=0) - P
    assert np.all(np.abs(resid[:, 2]) < np.abs(emp_bias[:, 2]) * 0.3 + 4 * se[:, 2])


def test_systematic_disparity_term_lies_along_the_ray_with_the_closed_form_size():
    """offset.add_disparity_variance: the extra x_r variance σ² adds σ² v v^T / d² to eq. 16
    (∂v/∂x_r = v / d): rank one along the point's ray, with the depth standard deviation
    z² σ / (f b); across the ray the covariance is the image noise's (the bearing is kept)."""
    from emse3_cli.offset import add_disparity_variance
    from emse3_cli.stereo import landmarks_from_matches
    from emse3_cli.types import Matches
    P = _points()
    obs = project(P, KITTI)
    c2 = np.tile(np.eye(2) * 0.09, (3, 2, 1, 1))
    m = Matches(obs, obs, c2, c2)
    sigma = 0.7
    base = landmarks_from_matches(m, KITTI)
    sys_ = landmarks_from_matches(add_disparity_variance(m, sigma ** 2), KITTI)
    d = obs[:, 0] - obs[:, 2]
    for extra, pts in ((sys_.cov_prev - base.cov_prev, base.prev),
                       (sys_.cov_curr - base.cov_curr, base.curr)):
        want = sigma ** 2 * pts[:, :, None] * pts[:, None, :] / d[:, None, None] ** 2
        np.testing.assert_allclose(extra, want, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(np.sqrt(extra[:, 2, 2]),
                                   P[:, 2] ** 2 * sigma / (KITTI.f * KITTI.baseline), rtol=1e-9)
        ray = pts / np.linalg.norm(pts, axis=1, keepdims=True)
        for i in range(3):   # nothing across the ray: both directions orthogonal to it
            across = np.linalg.svd(ray[i][None])[2][1:]
            np.testing.assert_allclose(across @ extra[i] @ across.T, 0.0, atol=1e-15)
    assert add_disparity_variance(m, 0.0) is m


def test_closed_form_covariance_equals_the_jacobian_product():
    """triangulate's closed-form Σ_v against eq. 17 written out with the eq. 16 Jacobian
    (``J diag(Σ_l, Σ_r) J^T`` by matrix products), at near and far points."""
    rng = np.random.default_rng(3)
    n = 400
    P = np.stack([rng.uniform(-20, 20, n), rng.uniform(-3, 3, n), 10 ** rng.uniform(0, 2.7, n)], -1)
    obs = project(P, KITTI)
    X = rng.normal(size=(n, 2, 2, 2))
    c = X @ np.swapaxes(X, -1, -2) * 0.05 + 0.01 * np.eye(2)
    J = triangulation_jacobian(obs, KITTI)
    ref = (J[:, :, :2] @ c[:, 0] @ np.swapaxes(J[:, :, :2], -1, -2)
           + J[:, :, 2:] @ c[:, 1] @ np.swapaxes(J[:, :, 2:], -1, -2))
    _, got = triangulate(obs, c, KITTI)
    scale = np.abs(ref).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(got / scale, ref / scale, rtol=0, atol=1e-12)


def test_vertical_disparity_recovers_a_row_offset_and_its_spread_against_outliers():
    """Median and 1.4826 MAD of y_l - y_r: a known offset and Gaussian spread are recovered
    with 10 % of the matches replaced by gross outliers; too few matches give nan."""
    from emse3_cli.stereo import vertical_disparity
    rng = np.random.default_rng(3)
    n = 4000
    obs = np.column_stack([rng.uniform(0, 600, n), rng.uniform(0, 400, n),
                           rng.uniform(0, 600, n), np.zeros(n)])
    obs[:, 3] = obs[:, 1] + 0.7 + rng.normal(0.0, 0.25, n)     # y_l - y_r = -0.7 +- 0.25
    bad = rng.random(n) < 0.1
    obs[bad, 3] = obs[bad, 1] + rng.uniform(-2, 2, bad.sum())
    med, spread = vertical_disparity(obs)
    assert abs(med - (-0.7)) < 0.02
    assert abs(spread - 0.25) < 0.03
    assert all(np.isnan(vertical_disparity(obs[:7])))


def test_band_loss_is_the_gaussian_tail_outside_the_band():
    """band_loss against scipy's normal distribution (an independent implementation)."""
    from scipy.stats import norm

    from emse3_cli.stereo import band_loss
    for m, s, band in [(0.0, 0.5, 2.0), (0.16, 0.5, 2.0), (-1.9, 0.1, 2.0), (1.2, 0.8, 2.0),
                       (0.0, 1e-4, 2.0)]:
        ref = norm.cdf(-band, m, s) + norm.sf(band, m, s)
        assert abs(band_loss(m, s, band) - ref) < 1e-12, (m, s, band)
    assert np.isnan(band_loss(float("nan"), 0.3, 2.0))


def _quads(e_prev: np.ndarray, e_curr: np.ndarray, rng) -> Matches:
    """Quads with the given y_l - y_r per half (random positions, unit covariances)."""
    n = len(e_prev)

    def half(e):
        xl, yl = rng.uniform(100, 1100, n), rng.uniform(20, 350, n)
        return np.column_stack([xl, yl, xl - rng.uniform(1, 60, n), yl - e])
    cov = np.broadcast_to(np.eye(2), (n, 2, 2, 2)).copy()
    return Matches(half(e_prev), half(e_curr), cov, cov.copy())


def test_epipolar_gate_drops_off_row_matches_and_keeps_the_gaussian_bulk():
    """The row test against known truth: Gaussian y_l - y_r (offset 0.3, sigma 0.1) in both
    halves plus 2 % of quads with one half 1 px off the row. The threshold is 3.5 sigma, every
    planted mismatch goes, and the true quads lose about the Gaussian two-tail share
    2 * 2 * sf(3.5) = 9.3e-4 (scipy)."""
    from scipy.stats import norm

    from emse3_cli.stereo import epipolar_gate
    rng = np.random.default_rng(11)
    n = 20000
    e_prev, e_curr = 0.3 + rng.normal(0, 0.1, n), 0.3 + rng.normal(0, 0.1, n)
    bad = rng.random(n) < 0.02
    flip = rng.random(n) < 0.5
    e_prev[bad & flip] += rng.choice([-1.0, 1.0], (bad & flip).sum())
    e_curr[bad & ~flip] += rng.choice([-1.0, 1.0], (bad & ~flip).sum())
    keep, thr = epipolar_gate(_quads(e_prev, e_curr, rng), 3.5, 0.05)
    assert abs(thr - 0.35) < 0.02
    assert not keep[bad].any()
    lost = 1 - keep[~bad].mean()
    expected = 2 * 2 * norm.sf(3.5)
    assert 0.3 * expected < lost < 3 * expected


def test_epipolar_gate_floor_and_too_few_quads():
    """Exact rows (MAD 0) cut at the floor, not at 0; under 8 quads nothing is dropped."""
    from emse3_cli.stereo import epipolar_gate
    rng = np.random.default_rng(5)
    e = np.zeros(50)
    e_off = e.copy()
    e_off[:3] = [0.2, -0.3, 0.26]
    keep, thr = epipolar_gate(_quads(e, e_off, rng), 3.5, 0.25)
    assert thr == 0.25
    np.testing.assert_array_equal(keep, np.r_[True, False, False, np.ones(47, bool)])
    keep, thr = epipolar_gate(_quads(e[:7], e_off[:7] + 5, rng), 3.5, 0.25)
    assert keep.all() and np.isnan(thr)
