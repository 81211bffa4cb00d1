"""Selectors, parametrised over the registry, on seeded synthetic landmark sets."""
import numpy as np
import pytest

from emse3_cli.geometry import SE3
from emse3_cli.hypotheses import generate_hypotheses, heiv_fit
from emse3_cli.select import DEFAULT_SELECTOR, REGISTRY, EMConfig, Evidence, Prior, run_selector
from emse3_cli.select.em import em_se3
from emse3_cli.select.scoring import bhattacharyya, bhattacharyya_reference, mahalanobis2
from scene import scene


def test_bhattacharyya_against_textbook_formula():
    rng = np.random.default_rng(0)
    lms, T, *_ = scene(rng, 30)
    motions = SE3.from_rotvec(rng.normal(0, 0.05, (4, 3)), rng.normal(0, 1, (4, 3)))
    D = bhattacharyya(motions, lms)
    for m in range(4):
        R, t = motions[m].rotation, motions[m].trans
        for i in range(0, 30, 7):
            ref = bhattacharyya_reference(R @ lms.curr[i] + t, R @ lms.cov_curr[i] @ R.T,
                                          lms.prev[i], lms.cov_prev[i])
            assert D[m, i] == pytest.approx(ref, rel=1e-9, abs=1e-12)
    r = lms.prev - T.apply(lms.curr)
    S = lms.cov_prev + T.rotation @ lms.cov_curr @ T.rotation.T
    np.testing.assert_allclose(mahalanobis2(T, lms), np.einsum("ni,nij,nj->n", r, np.linalg.inv(S), r))


def _trials(eps, n_trials, n=200, seed=0):
    out = []
    for k in range(n_trials):
        rng = np.random.default_rng([seed, int(eps * 100), k])
        lms, T, inl, *_ = scene(rng, n, eps)
        H = generate_hypotheses(lms, 293, rng)
        out.append((lms, T, inl, H))
    return out


@pytest.fixture(scope="module")
def data():
    return {eps: _trials(eps, 12) for eps in (0.0, 0.3, 0.5)}


def _terr(est, T):
    return np.linalg.norm(est.motion.trans - T.trans) / np.linalg.norm(T.trans)


# stated bounds on the mean translation error, % of the motion (eq. 21), over 12 seeded trials
BOUNDS = {
    "em": {0.0: 1.5, 0.3: 3.0},  # the paper: EM breaks down at 50 % with 293 hypotheses
    "ransac": {0.0: 2.0, 0.3: 3.0, 0.5: 5.0},
    "em-refine": {0.0: 0.6, 0.3: 0.8, 0.5: 1.0},
    "ransac-refine": {0.0: 0.6, 0.3: 0.8, 0.5: 1.0},
}


@pytest.mark.parametrize("name", sorted(n for n, s in REGISTRY.items() if "hypotheses" in s.needs))
def test_selector_recovers_motion(name, data):
    assert name in BOUNDS, f"selector {name} needs a stated bound in this test"
    for eps, bound in BOUNDS[name].items():
        errs = []
        for lms, T, inl, H in data[eps]:
            est = run_selector(name, Evidence(lms, H), rng=np.random.default_rng(1))
            assert est.cov.shape == (6, 6) and np.all(np.isfinite(est.cov))
            assert est.cov_convention in ("half_angle_right", "rotvec_left")
            assert est.inliers.shape == (len(lms),)
            errs.append(_terr(est, T))
        assert 100 * np.mean(errs) < bound, (name, eps, 100 * np.mean(errs))


def test_em_beats_ransac_below_half_outliers(data):
    for eps in (0.0, 0.3):
        e_em = np.mean([_terr(run_selector("em", Evidence(L, H)), T) for L, T, _, H in data[eps]])
        e_rs = np.mean([_terr(run_selector("ransac", Evidence(L, H)), T) for L, T, _, H in data[eps]])
        assert e_em < e_rs, (eps, e_em, e_rs)


def test_default_refits_come_close_to_the_oracle(data):
    assert DEFAULT_SELECTOR in REGISTRY and DEFAULT_SELECTOR.startswith("em")
    for eps in (0.0, 0.3, 0.5):
        e_def = [_terr(run_selector(DEFAULT_SELECTOR, Evidence(L, H)), T) for L, T, _, H in data[eps]]
        e_orc = [np.linalg.norm(heiv_fit(L.subset(inl)).motion.trans - T.trans)
                 / np.linalg.norm(T.trans) for L, T, inl, H in data[eps]]
        assert np.mean(e_def) < 1.15 * np.mean(e_orc) + 1e-4, (eps, np.mean(e_def), np.mean(e_orc))


def test_em_refine_adapts_hypotheses_at_high_outlier_ratio():
    rng = np.random.default_rng(7)
    lms, T, inl, *_ = scene(rng, 200, 0.65)
    H = generate_hypotheses(lms, 293, rng)
    est = run_selector("em-refine", Evidence(lms, H), rng=rng)
    assert est.diagnostics["n_hypotheses"] > 293
    assert _terr(est, T) < 0.02
    # the inliers it found are the true inliers, almost exactly
    assert (est.inliers == inl).mean() > 0.95


def test_em_identical_hypotheses_and_prior_start():
    rng = np.random.default_rng(8)
    M = SE3.from_rotvec(np.array([0.01, 0.02, 0.0]), np.array([0.1, 0.0, 1.0]))
    small = SE3.from_rotvec(rng.normal(0, 1e-3, (50, 3)), np.zeros((50, 3)))
    motions = SE3((M @ small).quat_wxyz, M.trans + rng.normal(0, 1e-2, (50, 3)))
    r = em_se3(motions, EMConfig())
    assert r.converged
    assert np.linalg.norm(r.mean.trans - motions.trans.mean(0)) < 1e-2  # sigma 1e-2 per axis
    # a wider outlier box leaves more of a clean Gaussian sample to the inlier class
    wide = em_se3(motions, EMConfig(box_sigmas=12.0))
    assert wide.p_inlier > 0.5 and wide.p_inlier > r.p_inlier
    np.testing.assert_allclose(wide.mean.trans, motions.trans.mean(0), atol=2e-3)
    prior = Prior(M, np.diag([1e-4] * 3 + [1e-6] * 3))
    rp = em_se3(motions, EMConfig(), prior=prior)
    assert rp.start == "prior"
    far = Prior(SE3.from_rotvec(np.zeros(3), np.array([5.0, 0, 0])), np.diag([1e-4] * 3 + [1e-6] * 3))
    assert em_se3(motions, EMConfig(), prior=far).start == "seed"


def test_config_validation():
    with pytest.raises(ValueError):
        EMConfig(outlier_density="sphere")
    with pytest.raises(KeyError, match="known"):
        run_selector("nope", Evidence(None, None))


def test_em_fast_chart_matches_the_reference():
    from emse3_cli.select.em import _chart, _chart_T
    rng = np.random.default_rng(9)
    motions = SE3.from_rotvec(rng.normal(0, 1.0, (40, 3)), rng.normal(0, 1, (40, 3)))
    mean = SE3.from_rotvec(rng.normal(0, 0.5, 3), rng.normal(0, 1, 3))
    fast = _chart_T(mean.quat_wxyz, mean.trans, np.ascontiguousarray(motions.quat_wxyz.T),
                    np.ascontiguousarray(motions.trans.T), np.empty((6, 40)))
    np.testing.assert_allclose(fast.T, _chart(mean, motions), atol=1e-12)
