"""HEIV against closed forms, an independent minimiser and Monte-Carlo (METHOD.md section 4)."""
import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from emse3_cli.geometry import SE3
from emse3_cli.hypotheses import (degenerate_mask, generate_hypotheses, heiv_batch, heiv_fit,
                                  hypothesis_count, ml_cost, sample_minimal_sets)
from emse3_cli.types import Landmarks
from scene import scene


def test_hypothesis_count_eq19():
    """Eq. 19's count is the smallest M with P(at least one outlier-free k-set in M) >= p: M
    sets reach p and M - 1 do not (the property, not the closed form again); the paper's 293."""
    assert hypothesis_count(0.99, 0.5, 6) == 293
    for p in (0.9, 0.95, 0.99, 0.999):
        for eps in (0.05, 0.3, 0.5, 0.6, 0.75):
            for k in (3, 6):
                m = hypothesis_count(p, eps, k)
                clean = (1 - eps) ** k             # P(one set of k is outlier-free)
                assert 1 - (1 - clean) ** m >= p, (p, eps, k, m)
                assert m == 1 or 1 - (1 - clean) ** (m - 1) < p, (p, eps, k, m)
    assert hypothesis_count(0.99, 0.0) == 1


def test_hypothesis_count_reaches_p_in_monte_carlo():
    """The sampler itself: 293 sets of 6 drawn from 10 000 landmarks, half of them outliers,
    hold an outlier-free set in >= 99 % of 3000 draws (binomial 3-sigma allowance 0.55 %; drawing
    without replacement makes a set a shade less likely clean than 0.5^6, P = 0.98996)."""
    rng = np.random.default_rng(11)
    m, trials = hypothesis_count(0.99, 0.5, 6), 3000
    sets = sample_minimal_sets(10_000, m * trials, 6, rng).reshape(trials, m, 6)
    hit = np.mean(np.any(np.all(sets < 5_000, axis=2), axis=1))
    assert hit >= 0.99 - 3 * np.sqrt(0.99 * 0.01 / trials), hit
    few = sample_minimal_sets(10_000, m // 2 * trials, 6, rng).reshape(trials, m // 2, 6)
    assert np.mean(np.any(np.all(few < 5_000, axis=2), axis=1)) < 0.95   # half the count: 0.90


def test_samples_are_distinct_and_in_range():
    rng = np.random.default_rng(0)
    for n in (6, 20, 500):
        s = sample_minimal_sets(n, 400, 6, rng)
        assert s.shape == (400, 6) and s.min() >= 0 and s.max() < n
        srt = np.sort(s, axis=1)
        assert np.all(srt[:, 1:] != srt[:, :-1])


@pytest.mark.parametrize("n", [6, 10, 50])
def test_exact_recovery_without_noise(n):
    rng = np.random.default_rng(n)
    for _ in range(5):
        lms, T, *_ = scene(rng, n, sigma=0.0, cov_sigma=0.5)
        fit = heiv_fit(lms)
        np.testing.assert_allclose(fit.motion.matrix(), T.matrix(), atol=1e-9)
        assert fit.cost < 1e-12


def _ls_minimum(lms: Landmarks, x0):
    def res(p):
        R = Rotation.from_rotvec(p[:3]).as_matrix()
        S = lms.cov_prev + R @ lms.cov_curr @ R.T
        r = lms.prev - lms.curr @ R.T - p[3:]
        L = np.linalg.cholesky(np.linalg.inv(S))
        return np.einsum("nji,nj->ni", L, r).ravel()
    out = least_squares(res, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=10000)
    return out.x, 2 * out.cost


def test_same_minimum_as_independent_minimiser():
    rng = np.random.default_rng(1)
    for n in (6, 30, 200):
        lms, T, *_ = scene(rng, n)
        fit = heiv_fit(lms)
        x0 = np.r_[T.rotvec() + 0.01, T.trans + 0.05]  # started elsewhere
        x, J = _ls_minimum(lms, x0)
        np.testing.assert_allclose(fit.motion.rotvec(), x[:3], atol=1e-6)
        np.testing.assert_allclose(fit.motion.trans, x[3:], atol=1e-6)
        assert fit.cost == pytest.approx(J, rel=1e-8)
        R = fit.motion.rotation[None]
        assert ml_cost(R, fit.motion.trans[None], lms.curr[None], lms.prev[None],
                       lms.cov_curr[None], lms.cov_prev[None])[0] == pytest.approx(fit.cost)


def test_batched_equals_single_and_cost_is_chi2():
    rng = np.random.default_rng(2)
    lms, T, *_ = scene(rng, 300)
    H = generate_hypotheses(lms, 300, rng)
    assert len(H) == 300
    # J/(3k - 6) ≈ 1 on average over many outlier-free 6-point sets
    assert np.mean(H.cost) / 12.0 == pytest.approx(1.0, abs=0.15)
    for i in (0, 7, 123):
        single = heiv_fit(lms.subset(H.samples[i]))
        np.testing.assert_allclose(single.motion.trans, H.motions.trans[i], atol=1e-5)
    # refits on many points: J/(3N-6) ≈ 1 over seeded trials
    ratios = []
    for _ in range(30):
        lms, T, *_ = scene(rng, 80, z=(5, 30))
        ratios.append(heiv_fit(lms).cost / (3 * 80 - 6))
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.06)


def test_first_order_covariance_matches_monte_carlo():
    rng = np.random.default_rng(3)
    T = SE3.from_rotvec(np.array([0.01, 0.03, -0.01]), np.array([0.1, -0.05, 1.2]))
    errs, covs = [], []
    for _ in range(400):
        lms, _, *_ = scene(rng, 60, z=(4, 20), motion=T)
        fit = heiv_fit(lms)
        dphi = Rotation.from_matrix(fit.motion.rotation @ T.rotation.T).as_rotvec()
        errs.append(np.r_[fit.motion.trans - T.trans, dphi])
        covs.append(fit.cov)
    errs = np.array(errs)
    emp = np.cov(errs.T)
    mean_cov = np.mean(covs, axis=0)
    # diagonal within 20 %; NEES averages 6 (6 dof) within sampling error
    np.testing.assert_allclose(np.diag(emp), np.diag(mean_cov), rtol=0.2)
    nees = [e @ np.linalg.solve(c, e) for e, c in zip(errs, covs)]
    assert np.mean(nees) == pytest.approx(6.0, abs=0.8)


def test_degenerate_sets_are_rejected():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(3, 6, 3))
    line = np.outer(np.linspace(0, 1, 6), [1.0, 2.0, 3.0])[None]
    dup = pts[:1].copy()
    dup[0, 1] = dup[0, 0]
    mask = degenerate_mask(np.concatenate([pts, line, dup]))
    assert mask.tolist() == [False, False, False, True, True]
    # generate_hypotheses never returns a degenerate set
    lms, *_ = scene(rng, 40)
    curr = lms.curr.copy()
    curr[:20] = np.outer(np.linspace(1, 2, 20), [1.0, 0.1, 10.0])  # half the points on a line
    prev = curr.copy()
    L = Landmarks(prev, curr, lms.cov_prev, lms.cov_curr)
    H = generate_hypotheses(L, 200, rng)
    assert not degenerate_mask(L.curr[H.samples]).any()


def test_heiv_batch_converges_from_the_default_start():
    rng = np.random.default_rng(5)
    lms, T, *_ = scene(rng, 300)
    idx = sample_minimal_sets(300, 293, 6, rng)
    res = heiv_batch(lms.curr[idx], lms.prev[idx], lms.cov_curr[idx], lms.cov_prev[idx],
                     max_iter=50, tol=1e-10)
    assert res.converged.mean() > 0.98
    from_truth = heiv_batch(lms.curr[idx], lms.prev[idx], lms.cov_curr[idx], lms.cov_prev[idx],
                            q0=np.tile(T.quat_wxyz, (293, 1)), max_iter=50, tol=1e-10)
    same = np.linalg.norm(res.motions.trans - from_truth.motions.trans, axis=1) < 1e-6
    assert same.mean() > 0.98
