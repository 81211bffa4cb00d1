"""emse3_cli.offset: the offset estimate from the image-space χ², and what it buys (the profile itself
against scipy: tests/test_bundle.py)."""
from __future__ import annotations

import numpy as np
import pytest

from emse3_cli.offset import OffsetEstimator
from emse3_cli.stereo import project
from emse3_cli.synth import SynthConfig, generate_trial, true_motion
from emse3_cli.types import Matches, StereoCalib

CALIB = StereoCalib(707.0, 600.0, 185.0, 0.54, 1226, 370)


def _quads(rng, motion, n, noise_px, offset_px):
    """Static points seen at t-1 and t, anisotropic image covariances of their own per feature;
    measured disparities short by ``offset_px`` (x_r shifted right)."""
    pc = np.column_stack([rng.uniform(-12, 12, n), rng.uniform(-2, 2, n), rng.uniform(4, 45, n)])
    obs = [project(motion @ pc, CALIB), project(pc, CALIB)]
    a = rng.uniform(0.5, 2.0, (2, n, 2, 2)) * noise_px     # (side, n, feature, axis)
    rho = rng.uniform(-0.6, 0.6, (2, n, 2))
    cov = np.zeros((2, n, 2, 2, 2))
    cov[..., 0, 0], cov[..., 1, 1] = a[..., 0] ** 2, a[..., 1] ** 2
    cov[..., 0, 1] = cov[..., 1, 0] = rho * a[..., 0] * a[..., 1]   # (side, n, feature, 2, 2)
    for s in range(2):
        for j in range(2):
            L = np.linalg.cholesky(cov[s][:, j])
            obs[s][:, 2 * j:2 * j + 2] += (L @ rng.normal(size=(n, 2, 1)))[..., 0]
        obs[s][:, 2] += offset_px
    return Matches(obs[0], obs[1], cov[0], cov[1])


@pytest.mark.parametrize("offset", [0.0, 0.4])
def test_offset_estimate_is_not_pulled_by_the_image_noise(offset):
    """200-landmark frames of the synth scene (KITTI camera, points at 5-60 m) with 0.3 px noise,
    the true motion handed over: the offset comes back within two of its reported sigmas (about
    0.03 px). The first-order HEIV profile the estimator used before settled 0.07 px low here
    (scripts/study_offset_bias.py)."""
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    rng = np.random.default_rng(0)
    est = OffsetEstimator(0.0, 0.2, 0.5, 5.0)
    frames = 60
    first = []
    for k in range(frames):
        T = true_motion(cfg.motion, k, frames)
        tr = generate_trial(calib, T, 200, 0.0, rng, sigma_px=0.3)
        op, oc = tr.obs_prev.copy(), tr.obs_curr.copy()
        op[:, 2] += offset
        oc[:, 2] += offset
        m = Matches(op, oc, tr.obs_cov, tr.obs_cov)
        first.append(est.first_order_minimum(m, np.ones(len(tr), bool), T, calib))
        est.update(m, np.ones(len(tr), bool), T, calib, False, 0.0)
    assert est.frames > frames // 2
    # within two of its own sigmas (~0.015 px here) and a few hundredths of a pixel
    assert abs(est.value - offset) < min(2 * est.sigma, 0.035), (est.value, est.sigma)
    # the same frames' first-order (HEIV cost) minima: the bias this removes is there to see
    assert np.mean([d for d in first if d is not None]) < offset - 0.04, first


def test_a_restored_estimator_continues_bit_for_bit():
    """state() / restore() in the middle of a run (``--resume``): the restored estimator holds
    the same value and variance as the one never stopped, bit for bit, and stays equal as
    frames are added. The variance comes from the Huber weights of the iteration that started
    at the *previous* estimate; rebuilt from the evidence alone (started at the current one)
    it differed in the last bits when some frame was down-weighted, and a resumed KITTI 06 run
    left the uninterrupted poses by 1e-8 from the next frame on."""
    rng = np.random.default_rng(3)
    d = rng.normal(0.3, 0.05, 60)
    d[::7] += rng.choice([-1.0, 1.0], len(d[::7])) * 0.6     # frames the Huber weight cuts
    a = rng.uniform(200.0, 800.0, 60)

    def fresh():
        return OffsetEstimator(0.0, 0.05, 1.0, 5.0)

    for stop in (4, 20, 41):                 # a checkpoint after frame ``stop``
        run = fresh()
        for k in range(stop + 1):
            run.add(d[k], a[k])
        back = fresh()                       # resumed in a new process
        back.restore(run.state())
        assert (back.value, back.variance, back.converged) == \
            (run.value, run.variance, run.converged)
        for k in range(stop + 1, 60):
            run.add(d[k], a[k])
            back.add(d[k], a[k])
            assert (back.value, back.variance) == (run.value, run.variance), k


def _wandering(rng, segment_frames, tau, frames=60, stretch=10, noise=0.03, base=0.3):
    """One clip's per-frame minima: a constant plus an effective offset that changes every
    ``stretch`` frames (N(0, tau^2), what a real rig's one constant cannot hold) plus independent
    frame noise. Returns (z of the estimate against the next, unseen stretch's offset, sigma)."""
    u = rng.normal(0.0, tau, frames // stretch + 1)
    est = OffsetEstimator(0.0, 0.2, 0.5, 5.0, segment_frames=segment_frames)
    for k in range(frames):
        est.add(base + u[k // stretch] + rng.normal(0.0, noise), 1.0 / noise ** 2)
    return (est.value - base - u[-1]) / est.sigma, est.sigma, est.stat_sigma


def test_the_between_segment_term_covers_an_offset_that_wanders_and_is_nil_where_it_does_not():
    """The generative truth is known: where the effective offset wanders by 0.1 px between
    stretches of the clip, the pooled statistical sigma (segment_frames 0) covers the next
    stretch's offset in about half the clips; with the between-segment term (DerSimonian-Laird
    τ², t-inflated) in most (2-sigma coverage >= 0.85 here, 0.91 measured). Where nothing
    wanders the term adds (almost) nothing: the sigma stays the statistical one within 10 %."""
    cover = {}
    for seg in (0, 10):
        rng = np.random.default_rng(1)
        z = np.array([_wandering(rng, seg, 0.1)[0] for _ in range(200)])
        cover[seg] = float(np.mean(np.abs(z) <= 2.0))
    assert cover[0] < 0.6 and cover[10] >= 0.85, cover
    rng = np.random.default_rng(2)
    r = np.array([_wandering(rng, 10, 0.0)[1:] for _ in range(100)])
    assert np.median(r[:, 0] / r[:, 1]) < 1.1 and np.all(r[:, 0] >= r[:, 1])
