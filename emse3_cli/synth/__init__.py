"""The paper's synthetic experiment (METHOD.md section 6; Fig. 2 and 3), seeded and parallel.

One *trial* is one frame pair: uniformly distributed 3D points in front of a KITTI-like stereo
camera at t-1; a share ``1 - outlier_ratio`` of them moved by the true ego-motion, the rest each by
its own random motion; both point sets projected into the stereo camera; Gaussian noise on
(x_l, y_l, x_r, y_r); the *noisy* image points triangulated with covariances exactly as real
frames are (eq. 15-17, ``Σ_l = Σ_r = σ² I``). Every selector of
:data:`emse3_cli.select.SYNTH_SELECTORS` gets the same landmarks and the same shared hypothesis
set; the registry's three synthetic references run only here: ``oracle`` (HEIV on exactly the
true inliers), ``pnp-magsac`` and ``pnp-default`` (OpenCV ``solvePnPRansac``,
:mod:`emse3_cli.select.pnp`).

Frames and conventions (METHOD.md section 0): the true motion is ``T_prev_curr`` (maps a point of
the camera frame at t into the camera frame at t-1), so an inlier satisfies
``prev = T_true @ curr``; points at t are made as ``curr = T_true^-1 @ prev``.

Choices [ours], all in :class:`SynthConfig` (and ``configs/synth.yaml``):

- Camera: KITTI odometry 00-02 (f = 718.856 px, cx = 607.1928, cy = 185.2157, b = 0.537 m,
  1241 x 376 px).
- Volume: x in [-20, 20] m, y in [-3, 3] m, z in [5, 60] m at t-1, uniform; a point is kept
  only if it is in front of the camera, inside both images and with noisy disparity >= 1 px at
  both times (rejection sampling in vectorised batches, so the counts are exact).
- Motion: trial k of K (k = 0..K-1) moves by the fraction ``s_k = s0 + (1 - s0) k / (K - 1)`` of
  the full motion (an accelerating platform), s0 = 0.25; full motion translation
  (0.3, -0.15, 2.0) m and rotation vector (1.5, 4.0, 1.0) deg (pitch, heading, roll): it
  translates and rotates along and about all axes.
- Outliers: each point its own motion, translation uniform in [-2, 2]^3 m, rotation vector uniform
  in [-5, 5]^3 deg.
- Image noise σ = 0.5 px on each of x_l, y_l, x_r, y_r independently (METHOD.md section 7).
- Counts: ``round(outlier_ratio * landmarks)`` outliers, the rest true inliers, shuffled.

Seeding: the data of (ratio, trial) come from ``SeedSequence([seed, round(1e6 ratio), trial])``
(children 0: data, 1: hypotheses); a selector's own generator from
``SeedSequence([seed, round(1e6 ratio), trial, crc32(name)])``. So a trial's data do not depend on
the other ratios or selectors asked for, nor on the worker count.

Timing (``time_ms``): wall time of the selector call; for selectors that use hypotheses (every
registered one) plus the time of the shared hypothesis generation. Triangulation is not timed
for anyone (every method needs it, or the 3D points at t-1 for PnP).

The package: :mod:`.config` (the dataclasses), :mod:`.trials` (generate and run one trial),
:mod:`.sweep` (the sweep, its Dask tasks, the summary and the timing); the scores of one
estimate are :mod:`emse3_cli.metrics.motion`. numpy only; OpenCV is imported lazily by the PnP
references.
"""
from __future__ import annotations

from .config import (CameraConfig, MotionConfig, PnpConfig, SynthConfig, TimingConfig,
                     VolumeConfig)
from .sweep import (SUMMARY_COLUMNS, TIMING_COLUMNS, n_workers, run_sweep, run_timing, sort_rows,
                    summarize, trial_keys)
from .trials import TRIAL_COLUMNS, SynthTrial, generate_trial, run_trial, trial_seed, true_motion

__all__ = [
    "CameraConfig", "VolumeConfig", "MotionConfig", "PnpConfig", "TimingConfig", "SynthConfig",
    "SynthTrial", "true_motion", "generate_trial", "trial_seed",
    "run_trial", "run_sweep", "summarize",
    "run_timing", "TRIAL_COLUMNS", "SUMMARY_COLUMNS", "TIMING_COLUMNS", "n_workers", "sort_rows",
    "trial_keys",
]
