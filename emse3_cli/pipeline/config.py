"""Configuration of ``emse3 run`` (YAML -> frozen dataclasses; defaults in code = configs/run.yaml).

Every field has a unit comment; unknown YAML keys are errors (:mod:`emse3_cli.config`).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from ..checks import at_least, in_open_unit, non_negative, optional_positive, positive, require
from ..features import MatcherConfig
from ..select import DEFAULT_SELECTOR, RUN_SELECTORS, PnpSettings, SelectConfig

__all__ = ["PnpConfig", "WindowConfig", "RunConfig", "fast_matcher", "load_run_config", "with_mode",
           "effective_config_path",
           "DEFAULT_CONFIG", "FAST_CONFIG"]


@dataclass(frozen=True)
class PnpConfig:
    """The ``pnp`` selector: OpenCV solvePnPRansac on the same quad matches (select.pnp)."""

    method: str = "magsac"            # "magsac" (cv2.USAC_MAGSAC) | "default" (RANSAC + EPnP)
    threshold_px: float = 2.0         # px, reprojection threshold at t
    iterations: int = 2000            # robust-estimator iterations at most
    confidence: float = 0.999         # 1, RANSAC confidence
    sigma_px: float = 0.5             # px, image noise for its first-order covariance

    def __post_init__(self) -> None:
        require(self.method in ("magsac", "default"), "method", self.method,
                "'magsac' or 'default'")
        positive(self, "threshold_px", "sigma_px")
        at_least(self, 1, "iterations")
        in_open_unit(self, "confidence")

    def settings(self) -> PnpSettings:
        """What the ``pnp`` selector gets (:class:`emse3_cli.select.PnpSettings`)."""
        return PnpSettings(self.method, self.threshold_px, self.iterations, self.confidence,
                           self.sigma_px)


@dataclass(frozen=True)
class WindowConfig:
    """The sliding-window stereo bundle adjustment after the tracker (:mod:`.window`, GTSAM)."""

    frames: int = 0                   # 1, K: frames solved jointly with their landmark tracks
    #                                   (0: off, the paper's frame-to-frame pipeline; else >= 2)
    motion_sigma_scale: float = 10.0  # 1, EM-SE(3)'s motion σ times this is the σ of each
    #                                   frame's between factor (its σ is far below the real
    #                                   frame-to-frame error, and its evidence is also in the
    #                                   stereo factors: unscaled it holds the window in place)
    huber_k: float | None = 1.345     # 1, whitened stereo residual (eq. 18 σ) where the Huber
    #                                   kernel turns linear (None: plain least squares)
    landmark_prior_depths: float = 1.0  # 1, σ of each landmark's weak prior at its first
    #                                   triangulation, in units of its depth (a gauge for far,
    #                                   short tracks, so marginalising them stays determinate)
    max_iterations: int = 3           # 1, Levenberg-Marquardt iterations per frame at most
    #                                   (incremental: iSAM2 updates per frame)
    solver: str = "incremental"       # "batch" (BatchFixedLagSmoother, Levenberg-Marquardt) |
    #                                   "incremental" (IncrementalFixedLagSmoother, iSAM2)
    track_tol_px: float = 0.75        # px, a quad's left point at k-1 continues the track whose
    #                                   point at k-1 is nearest within this (SIFT: exact; KLT
    #                                   re-detects its corners each frame)

    def __post_init__(self) -> None:
        require(isinstance(self.frames, int) and (self.frames == 0 or self.frames >= 2),
                "frames", self.frames, "0 (off) or a window of at least 2 frames")
        require(self.motion_sigma_scale >= 1.0, "motion_sigma_scale", self.motion_sigma_scale,
                "a factor >= 1 on EM-SE(3)'s motion sigma")
        optional_positive(self, "huber_k")
        positive(self, "landmark_prior_depths")
        at_least(self, 1, "max_iterations")
        require(self.solver in ("batch", "incremental"), "solver", self.solver,
                "'batch' or 'incremental'")
        positive(self, "track_tol_px")


@dataclass(frozen=True)
class RunConfig:
    """Parameters of :func:`emse3_cli.pipeline.run_sequence`."""

    selector: str = DEFAULT_SELECTOR  # a name of emse3_cli.select.RUN_SELECTORS
    fallback_selector: str | None = "pnp"  # tried on the same landmarks when the
    #                                   selector fails its checks (None: bridge at once)
    hypotheses: int = 293             # 1, 6-point hypotheses per frame (eq. 19: p 0.99, ε 0.5)
    adaptive_hypotheses: bool = True  # em-refine / ransac-refine: fit enough hypotheses that
    #                                   clean_hypotheses are expected outlier-free at the last
    #                                   frame's inlier share, between min_hypotheses and
    #                                   hypotheses; they draw more when too few are consistent
    clean_hypotheses: int = 32        # 1, expected outlier-free hypotheses the count aims at
    min_hypotheses: int = 64          # 1, the adaptive count's floor
    hypothesis_k: int = 6             # 1, landmarks per minimal set
    seed: int = 0                     # 1, seeds the numpy Generator (and OpenCV's RNG for pnp)
    bias_correction: bool = False     # subtract the 2nd-order triangulation bias (stereo.py)
    disparity_offset_px: float = 0.0  # px, added to every measured disparity x_l - x_r before
    #                                   triangulation (a calibration/image disagreement; 0 = trust
    #                                   the calibration); with estimate_disparity_offset the start
    #                                   value and the centre of its prior. Never tune it on
    #                                   ground truth.
    estimate_disparity_offset: bool = True  # self-calibrate the offset online: minimise the summed
    #                                   image-space χ² of the inlier quads over the frames so far
    #                                   (offset.OffsetEstimator); used from the next frame on
    disparity_offset_step_px: float = 0.2   # px, disparity margin of the offset's landmarks
    disparity_offset_prior_sigma_px: float = 0.5  # px, σ of the Gaussian prior on the offset
    disparity_offset_max_px: float = 5.0    # px, sanity bound of the estimate (± this)
    disparity_offset_min_disparity_px: float = 0.0  # px, only landmarks with a larger disparity
    #                                   at t-1 and t inform the offset estimate
    disparity_offset_max_depth_baselines: float | None = None  # baselines, only landmarks
    #                                   nearer than this many baselines (disparity > f / this)
    #                                   inform the offset estimate (None: no depth limit)
    disparity_offset_max_chi2_dof: float = 1.0  # 1, frames whose inlier refit has a larger HEIV
    #                                   cost per degree of freedom do not inform the estimate
    disparity_offset_lookahead_frames: int = field(default=0, metadata={"omit_when_default": True})
    #                                   frames: before chaining, a first pass over
    #                                   frames 0 .. this-1 estimates the offset; those frames are
    #                                   then chained with it (their evidence counted once) and the
    #                                   estimate goes on learning from frame this on (0: online
    #                                   only, frame k uses what frames < k gave)
    disparity_offset_segment_frames: int = field(default=0, metadata={"omit_when_default": True})
    #                                   frames per segment of the offset sigma's
    #                                   between-segment variance (the spread a constant cannot
    #                                   know on a real rig, OffsetEstimator.between_segments);
    #                                   0: the pooled statistical sigma alone
    disparity_sigma_px: float = 0.5   # px, σ of a systematic disparity error the per-feature
    #                                   noise does not hold (calibration, rectification; eq. 16
    #                                   gets it as extra x_r variance): a far point's covariance
    #                                   grows along its ray by z^2 σ / (f b), so it informs
    #                                   rotation by its bearing and hardly the translation
    #                                   (offset.add_disparity_variance); 0: image noise only
    disparity_sigma_from_offset: bool = True  # also add the self-calibrated offset's own
    #                                   variance (OffsetEstimator.sigma) to that term
    max_depth_m: float | None = None  # m, drop landmarks farther than this (None: keep all)
    max_depth_baselines: float | None = None  # baselines, drop landmarks farther than this many
    #                                   stereo baselines (e.g. 40: ORB-SLAM2's close-point rule,
    #                                   21.5 m on KITTI, 4.4 m on EuRoC). None keeps every point:
    #                                   the systematic term above already turns a far point into
    #                                   bearing (rotation) evidence
    process_noise_trans_m: float = 0.3   # m, σ of Σ_Δ per axis (constant-velocity prior,
    #                                      Algorithm 1 step 2), per frame
    process_noise_rot_rad: float = 0.02  # rad, σ of Σ_Δ per rotation axis (rotation vector)
    prior_trans_floor_m: float = 0.01 # m, σ floor of the prior's own covariance per axis
    prior_rot_floor_rad: float = 0.001  # rad, σ floor of the prior's rotation per axis
    min_landmarks: int = 12           # 1, fewer landmarks: the frame is bridged
    min_inliers: int = 12             # 1, fewer inlier landmarks in the estimate: bridged
    max_trans_m: float = 5.0          # m, a frame-to-frame translation longer than this is
    #                                   rejected and bridged (e.g. 180 km/h at 10 Hz)
    max_rot_rad: float = 0.5          # rad, larger frame-to-frame rotations are rejected
    bridge_cov_inflation: float = 10.0  # 1, bridged frame: covariance = this x (last
    #                                  estimated motion's covariance + Σ_Δ), then floored
    bridge_min_sigma_trans_m: float = 0.5  # m, σ floor of a bridged motion per axis
    bridge_min_sigma_rot_rad: float = 0.05  # rad, σ floor of a bridged rotation per axis
    prefetch: bool = True             # load + extract frame k+1 in a thread while k is estimated
    predict_tracks: bool = True       # klt: start each temporal track where the previous
                                      # motion (constant velocity) puts the point
    max_bridged_share: float = 0.5    # 1, a run whose share of bridged frames (of all but frame 0)
    #                                   exceeds this warns loudly and exits 1 (emse3 run
    #                                   --allow-bridged accepts it)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    select: SelectConfig = field(default_factory=SelectConfig)
    pnp: PnpConfig = field(default_factory=PnpConfig)
    window: WindowConfig = field(default_factory=WindowConfig,   # listed only when changed
                                 metadata={"omit_when_default": True})

    def __post_init__(self) -> None:
        known = RUN_SELECTORS
        for name in (self.selector, self.fallback_selector):
            if name is not None and name not in known:
                raise ValueError(f"selector {name!r} unknown; known: {', '.join(known)}")
        at_least(self, 1, "hypotheses", "min_hypotheses", "clean_hypotheses")
        require(isinstance(self.adaptive_hypotheses, bool), "adaptive_hypotheses",
                self.adaptive_hypotheses, "true or false")
        at_least(self, 3, "hypothesis_k", "min_inliers")
        at_least(self, 0, "seed", "disparity_offset_lookahead_frames",
                 "disparity_offset_segment_frames")
        require(self.disparity_offset_segment_frames == 0
                or self.disparity_offset_segment_frames >= 3, "disparity_offset_segment_frames",
                self.disparity_offset_segment_frames, "0 (off) or at least 3 frames")
        if self.min_landmarks < self.hypothesis_k:
            raise ValueError(f"min_landmarks must be >= hypothesis_k ({self.hypothesis_k})")
        positive(self, "process_noise_trans_m", "process_noise_rot_rad", "bridge_cov_inflation",
                 "max_trans_m", "max_rot_rad", "disparity_offset_step_px",
                 "disparity_offset_prior_sigma_px", "disparity_offset_max_chi2_dof",
                 "prior_trans_floor_m", "prior_rot_floor_rad", "bridge_min_sigma_trans_m",
                 "bridge_min_sigma_rot_rad")
        non_negative(self, "disparity_offset_max_px", "disparity_offset_min_disparity_px",
                     "disparity_sigma_px")
        optional_positive(self, "max_depth_m", "max_depth_baselines",
                          "disparity_offset_max_depth_baselines")
        require(0.0 <= self.max_bridged_share <= 1.0, "max_bridged_share", self.max_bridged_share,
                "a share between 0 and 1 (1: never fail on bridged frames)")


def fast_matcher(m: MatcherConfig) -> MatcherConfig:
    """The ``--fast`` feature mode: tracked corners (KLT) instead of SIFT, everything else as ``m``."""
    return replace(m, detector="klt")


#: The configs shipped in the repository.
CONFIGS = Path(__file__).resolve().parents[2] / "configs"
DEFAULT_CONFIG = CONFIGS / "run.yaml"
FAST_CONFIG = CONFIGS / "run_fast.yaml"


def load_run_config(config_path: str | None, selector: str | None, fast: bool,
                    window: int | None = None):
    """RunConfig from code defaults or a YAML (``--config``), then ``--fast``, ``--selector``
    and ``--window K`` (``window.frames``)."""
    from ..config import from_dict, read_yaml_mapping
    config_path = effective_config_path(config_path, fast)
    if config_path is not None:
        data = read_yaml_mapping(config_path)
        data.pop("emse3_version", None)    # a run folder's config_resolved.yaml says which emse3
        cfg = from_dict(RunConfig, data, where=str(config_path))
    else:
        cfg = RunConfig()
    return with_window(with_mode(cfg, selector, fast), window)


def with_window(cfg: RunConfig, frames: int | None) -> RunConfig:
    """``cfg`` with ``--window K`` (``window.frames = K``; None: as configured); UserError for
    a K the window refuses."""
    if frames is None:
        return cfg
    try:
        return replace(cfg, window=replace(cfg.window, frames=int(frames)))
    except ValueError as e:
        from ..errors import UserError
        raise UserError(f"--window {frames}: {e} (give 0 or K >= 2)") from None


def with_mode(cfg: RunConfig, selector: str | None, fast: bool) -> RunConfig:
    """``cfg`` with ``--fast`` (KLT instead of SIFT; a fast detector the config names is kept)
    and ``--selector`` (UserError for an unknown one) applied."""
    if fast and cfg.matcher.detector == "sift":
        cfg = replace(cfg, matcher=fast_matcher(cfg.matcher))
    if selector is not None:
        from ..errors import UserError
        known = RUN_SELECTORS
        if selector not in known:
            raise UserError(f"--selector {selector!r} unknown; known: {', '.join(known)}")
        cfg = replace(cfg, selector=selector)
    return cfg


def effective_config_path(config_path: str | None, fast: bool) -> str | None:
    """The YAML a run reads: ``--config``, else configs/run_fast.yaml with ``--fast``, else none."""
    if config_path is None and fast and FAST_CONFIG.is_file():
        return str(FAST_CONFIG)
    return config_path
