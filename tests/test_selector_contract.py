"""The selector contract, run over EVERY entry of the one registry (pnp and the synthetic
references included), as jaxlie's ``general_group_test`` runs every property over every group.

On seeded synthetic frame pairs (:func:`emse3_cli.synth.generate_trial`) at a few outlier
ratios, each selector, given the evidence its entry names, returns a MotionEstimate with a
finite motion and a symmetric positive semi-definite 6x6 covariance in a known convention, an
inlier mask over the landmarks, and at a low outlier ratio a motion close to the truth.
"""
from __future__ import annotations

import zlib

import numpy as np
import pytest

from emse3_cli.geometry import CONVENTIONS, convert_cov
from emse3_cli.hypotheses import generate_hypotheses
from emse3_cli.select import (DEFAULT_SELECTOR, REFERENCES, REGISTRY, RUN_SELECTORS,
                              SYNTH_SELECTORS, Evidence, PnpSettings, run_selector)
from emse3_cli.synth import SynthConfig, generate_trial, true_motion
from emse3_cli.types import MotionEstimate

RATIOS = (0.0, 0.2, 0.4)
LOW = 0.2                 # at most this outlier ratio: the estimate is close to the truth
N_LANDMARKS, N_HYPOTHESES = 150, 200


def _frames(ratio: float):
    """Two seeded frame pairs at ``ratio``: (trial, evidence with every field) each."""
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    out = []
    for k in (3, 40):
        rng = np.random.default_rng([2008, int(ratio * 100), k])
        T = true_motion(cfg.motion, k, cfg.trials)
        tr = generate_trial(calib, T, N_LANDMARKS, ratio, rng)
        H = generate_hypotheses(tr.landmarks, N_HYPOTHESES, rng)
        out.append((tr, Evidence(tr.landmarks, H, tr.obs_curr[:, :2], calib, tr.inlier)))
    return out


@pytest.fixture(scope="module")
def frames():
    return {r: _frames(r) for r in RATIOS}


@pytest.mark.parametrize("name", list(REGISTRY))
def test_every_selector_keeps_the_contract(name, frames):
    for ratio in RATIOS:
        for tr, ev in frames[ratio]:
            rng = np.random.default_rng(zlib.crc32(name.encode()))
            est = run_selector(name, ev, rng=rng, pnp=PnpSettings(sigma_px=0.5))
            assert isinstance(est, MotionEstimate)
            assert np.all(np.isfinite(est.motion.quat_wxyz)) and np.all(np.isfinite(est.motion.trans))
            assert abs(np.linalg.norm(est.motion.quat_wxyz) - 1.0) < 1e-9
            assert est.cov.shape == (6, 6) and np.all(np.isfinite(est.cov)), (name, ratio)
            assert est.cov_convention in CONVENTIONS
            c = convert_cov(est.cov, est.motion.quat_wxyz, est.cov_convention, "rotvec_left")
            np.testing.assert_allclose(c, c.T, atol=1e-12 * max(1.0, np.abs(c).max()))
            assert np.linalg.eigvalsh(0.5 * (c + c.T)).min() >= -1e-12 * np.abs(c).max(), \
                (name, ratio)
            assert est.inliers.shape == (len(ev.landmarks),) and est.inliers.dtype == bool
            assert not est.diagnostics.get("failed"), (name, ratio, est.diagnostics)
            if ratio <= LOW:
                T = tr.motion
                t_err = np.linalg.norm(est.motion.trans - T.trans) / np.linalg.norm(T.trans)
                r_err = (est.motion @ T.inverse()).angle() / T.angle()
                assert t_err < 0.05 and r_err < 0.05, (name, ratio, t_err, r_err)


@pytest.mark.parametrize("name", list(REGISTRY))
def test_every_selector_names_the_evidence_it_lacks(name, frames):
    tr, full = frames[0.0][0]
    entry = REGISTRY[name]
    assert entry.name == name and "landmarks" in entry.needs
    assert set(entry.needs) <= {"landmarks", "hypotheses", "image_left_curr", "calib",
                                "true_inliers"}
    for field in entry.needs:
        if field == "landmarks":
            continue
        ev = Evidence(**{f: (None if f == field else getattr(full, f))
                         for f in ("landmarks", "hypotheses", "image_left_curr", "calib",
                                   "true_inliers")})
        with pytest.raises(ValueError, match=field):
            run_selector(name, ev, rng=np.random.default_rng(0))


def test_the_registry_lists_what_each_command_offers():
    assert DEFAULT_SELECTOR in RUN_SELECTORS and DEFAULT_SELECTOR in SYNTH_SELECTORS
    assert RUN_SELECTORS == ("em", "ransac", "em-refine", "ransac-refine", "pnp")
    assert SYNTH_SELECTORS == ("em", "ransac", "em-refine", "ransac-refine", "oracle",
                               "pnp-magsac", "pnp-default")
    assert set(REFERENCES) == {"oracle", "pnp-magsac", "pnp-default"}
    assert not set(REFERENCES) & set(RUN_SELECTORS)
    assert set(RUN_SELECTORS) | set(SYNTH_SELECTORS) == set(REGISTRY)
    with pytest.raises(KeyError, match="known"):
        run_selector("nope", Evidence(None))
