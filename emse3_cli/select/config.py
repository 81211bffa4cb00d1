"""Selector configuration: frozen dataclasses with documented defaults (YAML key ``select``)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import at_least, in_open_unit, positive, require
from ..geometry import SE3

__all__ = ["EMConfig", "RansacConfig", "RefineConfig", "SelectConfig", "Prior"]


@dataclass(frozen=True)
class EMConfig:
    """EM-SE(3) (METHOD.md section 3). Defaults marked [ours] where the paper is silent."""

    max_iter: int = 100              # E/M iterations at most [ours: the digit was lost]
    tol: float = 1e-9                # stop when the mean moves less (tangent norm, m / half-rad)
    mean_iter: int = 1               # inner steps of the weighted mean (eq. 7, 8) per M-step
    outlier_density: str = "seed_box"  # "seed_box" | "robust_box" | "hull_box" | "inlier_box": em.outlier_density
    box_sigmas: float = 8.0          # box side in robust sigmas per axis (of the seed's neighbourhood for
    #                                  seed_box, of all hypotheses for robust_box, of Σ_m for inlier_box)
    box_floor_trans_m: float = 1e-3  # floor on each translation side of the box, metres
    box_floor_rot: float = 1e-4      # floor on each rotation side, half-angle radians
    p_inlier_start: float = 0.5      # mixing weight p_I at the start
    seed_radius: float = 2.0         # robust seed: neighbourhood radius in robust sigmas (all hypotheses)
    seed_consistent: bool = True     # seed only among hypotheses whose own cost J passes the χ²(3k-6)
    #                                  test (refine.consistency_p); all if none passes
    local_from_consistent: bool = True   # seed_box: the mode's spread from its self-consistent
    #                                  neighbours only (needs seed_consistent)
    scale_radius: float = 2.0        # seed_box: the spread of the mode from the neighbours within this radius
    prior_min_support: int = 5       # use the prediction as start only if this many hypotheses are
    #                                  within its 99 % ellipsoid; else the robust seed
    cov_floor_trans_m: float = 1e-5  # floor on the inlier Gaussian's sigma (translation), metres
    cov_floor_rot: float = 1e-6      # floor on its sigma (rotation), half-angle radians

    def __post_init__(self) -> None:
        if self.outlier_density not in ("seed_box", "robust_box", "hull_box", "inlier_box"):
            raise ValueError(f"outlier_density must be 'seed_box', 'robust_box', 'hull_box' or "
                             f"'inlier_box', "
                             f"got {self.outlier_density!r}")
        in_open_unit(self, "p_inlier_start")
        at_least(self, 1, "max_iter", "mean_iter")
        at_least(self, 0, "prior_min_support")
        positive(self, "tol", "box_sigmas", "box_floor_trans_m", "box_floor_rot", "seed_radius",
                 "scale_radius", "cov_floor_trans_m", "cov_floor_rot")


@dataclass(frozen=True)
class RansacConfig:
    """RANSAC baseline (METHOD.md section 5)."""

    bhattacharyya_threshold: float = 1.5  # inlier if D < threshold (eq. 20)
    chunk: int = 512                      # hypotheses scored per batch (bounds memory to ~40 MB at 1000 landmarks)

    def __post_init__(self) -> None:
        positive(self, "bhattacharyya_threshold")
        at_least(self, 1, "chunk")


@dataclass(frozen=True)
class RefineConfig:
    """``em-refine`` / ``ransac-refine`` [ours]: consistent hypotheses, adaptive count, refit."""

    gate_chi2: float = 11.345     # landmark inlier if r^T (Σy + R Σx R^T)^-1 r < this (χ²_3, 99 %)
    max_rounds: int = 5           # gate -> HEIV refit rounds, until the inlier set is stable
    fused_covariances: bool = True  # refit with landmark covariances re-evaluated at the fused
    #                                 points (removes the weight/error correlation bias)
    bundle_adjust: bool = True    # the last refit on the image-space χ² of the inlier quads, points
    #                               marginalised (select.bundle; needs the landmarks' observations)
    consistency_p: float = 0.999  # a k-point hypothesis is self-consistent if its ML cost J is
    #                               below the χ²_(3k-6) quantile at this level (METHOD.md 4)
    adaptive: bool = True         # draw more hypotheses until min_consistent are self-consistent
    min_consistent: int = 5       # wanted number of self-consistent hypotheses
    max_hypotheses: int = 12000   # cap on the adaptive total
    min_inliers: int = 6          # fewer inlier landmarks than this: the estimate is flagged
    em_tol: float = 1e-4          # em-refine's EM-SE(3) stop tolerance (instead of em.tol): its
    #                               mean only seeds the gate and the refit; a mean ~1 σ of the
    #                               frame's motion off (~1e-3 m, 1e-4 rad) moves a landmark's own
    #                               residual by ~1/sqrt(N) of its σ, and the refit iterates the
    #                               gate to a stable set (KITTI 06's poses equal to 2e-10)

    def __post_init__(self) -> None:
        positive(self, "gate_chi2", "em_tol")
        in_open_unit(self, "consistency_p")
        at_least(self, 1, "max_rounds", "min_consistent", "max_hypotheses")
        at_least(self, 3, "min_inliers")
        for name in ("adaptive", "fused_covariances", "bundle_adjust"):
            require(isinstance(getattr(self, name), bool), name, getattr(self, name),
                    "true or false")


@dataclass(frozen=True)
class SelectConfig:
    em: EMConfig = field(default_factory=EMConfig)
    ransac: RansacConfig = field(default_factory=RansacConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)


@dataclass(frozen=True)
class Prior:
    """A prediction of the motion (Algorithm 1, step 2: M_t = M_{t-1}, Σ_t = Σ_{t-1} + Σ_Δ).

    motion : SE3 ()   predicted T_prev_curr
    cov : (6, 6)      its covariance in ``convention`` (the EM start covariance)
    """

    motion: SE3
    cov: np.ndarray
    convention: str = "half_angle_right"
