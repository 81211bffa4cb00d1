"""The one selector registry: ``name -> Selector``, every motion selector of emse3 behind one call.

A selector turns the evidence of one frame pair (:class:`Evidence`) into a
:class:`~emse3_cli.types.MotionEstimate`. Each :class:`Selector` entry says which evidence it
reads (``needs``), so a caller builds only that (the pipeline draws hypotheses only for a
selector that needs them):

=================  ==========================================  =========  =====================
name               what                                        needs      offered to
=================  ==========================================  =========  =====================
``em``             EM-SE(3), the paper (section 3)             hypotheses run, synth
``ransac``         the paper's RANSAC baseline (Appendix A)    hypotheses run, synth
``em-refine``      EM-SE(3) on consistent hypotheses + refit   hypotheses run, synth (default)
``ransac-refine``  RANSAC + the same refit                     hypotheses run, synth
``pnp``            OpenCV solvePnPRansac (``PnpSettings``)     image, calib run
``oracle``         HEIV on exactly the true inliers            the truth  synth (reference)
``pnp-magsac``     solvePnPRansac, USAC_MAGSAC                 image, calib synth (reference)
``pnp-default``    solvePnPRansac, OpenCV's default RANSAC     image, calib synth (reference)
=================  ==========================================  =========  =====================

(``needs``: every entry reads ``landmarks``; "image" is ``image_left_curr``.) The references are
what the synthetic experiment scores the selectors against; ``emse3 run`` does not offer them
(``oracle`` needs the truth; the two pnp methods side by side are ``pnp`` with its method fixed).

One call for all: ``run_selector(name, evidence, config=..., prior=..., rng=..., pnp=...)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..hypotheses import heiv_fit
from ..stereo import covariances_at_fused_points
from ..types import Hypotheses, Landmarks, MotionEstimate, StereoCalib
from .config import Prior, SelectConfig
from .pnp import PnpSettings, pnp_estimate
from .selectors import select_em, select_em_refine, select_ransac, select_ransac_refine

__all__ = ["Evidence", "Selector", "REGISTRY", "DEFAULT_SELECTOR", "RUN_SELECTORS",
           "SYNTH_SELECTORS", "REFERENCES", "run_selector", "get_selector"]


@dataclass(frozen=True, eq=False)
class Evidence:
    """What one frame pair offers a selector; a selector reads the fields its ``needs`` names.

    Attributes
    ----------
    landmarks : Landmarks, N pairs   triangulated at t-1 and t (every selector)
    hypotheses : Hypotheses, optional   minimal-set HEIV hypotheses on ``landmarks``
    image_left_curr : array, shape (N, 2), optional   the landmarks' left image points at t,
        absolute px (the pnp selectors)
    calib : StereoCalib, optional   the rectified camera (the pnp selectors)
    true_inliers : array of bool, shape (N,), optional   the true inliers (synthetic data only;
        the ``oracle`` reference)
    """

    landmarks: Landmarks
    hypotheses: Hypotheses | None = None
    image_left_curr: np.ndarray | None = None
    calib: StereoCalib | None = None
    true_inliers: np.ndarray | None = None


#: ``fn(evidence, *, config, prior, rng, pnp) -> MotionEstimate``
SelectorFn = Callable[..., MotionEstimate]


@dataclass(frozen=True)
class Selector:
    """One registry entry.

    name : str   the registry key, also ``MotionEstimate.method`` unless the entry says otherwise
    fn : callable   ``fn(evidence, *, config, prior, rng, pnp) -> MotionEstimate``
    needs : tuple of str   :class:`Evidence` fields the entry reads (checked on every call)
    offered_to : tuple of str   the commands that offer it (``"run"``, ``"synth"``)
    reference : bool   a synthetic reference (needs what only synthetic data has, or exists to
        score the others), never offered to ``run``
    adaptive : bool   tops the hypothesis count up itself when too few are self-consistent
        (:func:`.selectors.consistent_hypotheses`), so the pipeline may start with fewer
    doc : str   one line for listings
    """

    name: str
    fn: SelectorFn
    needs: tuple[str, ...]
    offered_to: tuple[str, ...]
    reference: bool = False
    adaptive: bool = False
    doc: str = ""

    def __call__(self, evidence: Evidence, *, config: SelectConfig = SelectConfig(),
                 prior: Prior | None = None, rng: np.random.Generator | None = None,
                 pnp: PnpSettings = PnpSettings()) -> MotionEstimate:
        missing = [k for k in self.needs if getattr(evidence, k) is None]
        if missing:
            raise ValueError(f"selector {self.name!r} needs {', '.join(missing)} in its evidence")
        return self.fn(evidence, config=config, prior=prior, rng=rng, pnp=pnp)


# ---------------------------------------------------------------------------------------------
# the entries' adapters: evidence -> the kernels' arguments
# ---------------------------------------------------------------------------------------------
def _on_hypotheses(kernel: Callable[..., MotionEstimate]) -> SelectorFn:
    def fn(ev: Evidence, *, config, prior, rng, pnp) -> MotionEstimate:
        return kernel(ev.hypotheses, ev.landmarks, config=config, prior=prior, rng=rng)
    fn.__doc__ = kernel.__doc__
    return fn


def _pnp(method: str | None, seed_high: int) -> SelectorFn:
    """A pnp selector: ``method`` fixed (None: ``pnp.method``); OpenCV's RNG seeded with
    ``rng.integers(0, seed_high)`` (the run's ``pnp`` draws below 2^31, the synth references
    below 2^31 - 1: two draws kept as they were, so every result stays as it was)."""
    def fn(ev: Evidence, *, config, prior, rng, pnp: PnpSettings) -> MotionEstimate:
        rng = rng if rng is not None else np.random.default_rng(0)
        return pnp_estimate(ev.landmarks.prev, ev.image_left_curr, ev.calib,
                            method=pnp.method if method is None else method,
                            seed=int(rng.integers(0, seed_high)), sigma_px=pnp.sigma_px,
                            threshold_px=pnp.threshold_px, iterations=pnp.iterations,
                            confidence=pnp.confidence, refine_lm=pnp.refine_lm)
    return fn


def _oracle(ev: Evidence, *, config: SelectConfig, prior, rng, pnp) -> MotionEstimate:
    """HEIV (METHOD.md section 4) on exactly the true inliers: the floor.

    Same refit as the refined selectors: with ``config.refine.fused_covariances`` the landmark
    covariances are re-evaluated at the fused points of the fit (stereo.covariances_at_fused_points)
    and HEIV refits, twice; only the inlier set differs (the truth instead of a gate).
    """
    inlier = np.asarray(ev.true_inliers, bool)
    sub = ev.landmarks.subset(inlier)
    fit = heiv_fit(sub)
    if config.refine.fused_covariances:
        for _ in range(2):
            fit = heiv_fit(covariances_at_fused_points(sub, fit.motion), start=fit.motion)
    return MotionEstimate(fit.motion, fit.cov, "rotvec_left", np.zeros(0), inlier.copy(),
                          int(fit.iterations), bool(fit.converged), "oracle",
                          {"cost": float(fit.cost)})


_HYP = ("landmarks", "hypotheses")
_IMG = ("landmarks", "image_left_curr", "calib")
_BOTH = ("run", "synth")

#: every selector, in listing order
REGISTRY: dict[str, Selector] = {s.name: s for s in (
    Selector("em", _on_hypotheses(select_em), _HYP, _BOTH,
             doc="EM-SE(3), the paper's algorithm: the robust mean of the hypotheses"),
    Selector("ransac", _on_hypotheses(select_ransac), _HYP, _BOTH,
             doc="the paper's RANSAC baseline: the hypothesis with the most landmarks"),
    Selector("em-refine", _on_hypotheses(select_em_refine), _HYP, _BOTH, adaptive=True,
             doc="EM-SE(3) on the self-consistent hypotheses, then a gated refit [ours]"),
    Selector("ransac-refine", _on_hypotheses(select_ransac_refine), _HYP, _BOTH, adaptive=True,
             doc="RANSAC, then the same gated refit [ours]"),
    Selector("pnp", _pnp(None, 2 ** 31), _IMG, ("run",),
             doc="OpenCV solvePnPRansac on the 3D points at t-1 and the left image points at t"),
    Selector("oracle", _oracle, ("landmarks", "true_inliers"), ("synth",), reference=True,
             doc="HEIV on exactly the true inliers: the floor"),
    Selector("pnp-magsac", _pnp("magsac", 2 ** 31 - 1), _IMG, ("synth",), reference=True,
             doc="OpenCV solvePnPRansac (magsac) on the 3D points at t-1 and the left image "
                 "points at t"),
    Selector("pnp-default", _pnp("default", 2 ** 31 - 1), _IMG, ("synth",), reference=True,
             doc="OpenCV solvePnPRansac (default) on the 3D points at t-1 and the left image "
                 "points at t"),
)}

#: The selector `emse3 run` uses unless told otherwise (EM-SE(3)-based).
DEFAULT_SELECTOR = "em-refine"
#: what ``emse3 run`` / ``compare`` / ``batch`` accept, in registry order
RUN_SELECTORS: tuple[str, ...] = tuple(n for n, s in REGISTRY.items() if "run" in s.offered_to)
#: what ``emse3 synth`` runs by default, in registry order (the references last)
SYNTH_SELECTORS: tuple[str, ...] = tuple(n for n, s in REGISTRY.items()
                                         if "synth" in s.offered_to)
#: the synthetic references (a subset of SYNTH_SELECTORS)
REFERENCES: tuple[str, ...] = tuple(n for n, s in REGISTRY.items() if s.reference)


def get_selector(name: str) -> Selector:
    """The entry registered as ``name``; unknown names raise KeyError listing the known."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown selector {name!r}; known: {', '.join(REGISTRY)}") from None


def run_selector(name: str, evidence: Evidence, *, config: SelectConfig = SelectConfig(),
                 prior: Prior | None = None, rng: np.random.Generator | None = None,
                 pnp: PnpSettings = PnpSettings()) -> MotionEstimate:
    """Run the selector registered as ``name`` on ``evidence``.

    Parameters
    ----------
    name : str   a key of :data:`REGISTRY` (KeyError listing the known otherwise)
    evidence : Evidence   with at least the fields the entry ``needs`` (ValueError otherwise)
    config : SelectConfig   the hypothesis selectors' settings (and the oracle's refit)
    prior : Prior, optional   the motion prediction (EM-SE(3)'s start)
    rng : numpy.random.Generator, optional   the selector's own draws
    pnp : PnpSettings   the pnp selectors' settings
    """
    return get_selector(name)(evidence, config=config, prior=prior, rng=rng, pnp=pnp)
