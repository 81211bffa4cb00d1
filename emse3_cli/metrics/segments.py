"""What the vehicle does, frame by frame, from the estimated motion; Table I per segment.

The paper's Table I lists the standard deviations of EM-SE(3)'s motion covariance (pitch,
heading, roll in degrees; X, Y, Z in millimetres) for an accelerating and a cornering part of its
urban loop. Here every frame is labelled from the *estimated* frame-to-frame motions alone (no
ground truth needed) and consecutive frames with the same label form a segment.

Labelling rule [ours] (:class:`SegmentRule`, defaults in brackets). For every frame k >= 1 with
motion ``T_prev_curr[k]`` (translation t_k, rotation vector φ_k, camera frame of k-1: x right,
y down, z forward) and time step dt_k:

1. speed ``v_k = |t_k| / dt_k`` (m/s) and heading rate ``ω_k = φ_k,y / dt_k`` (rad/s, the
   rotation about the camera's vertical axis);
2. a local straight-line fit of v against time over the frames within ±``window_s``/2 [1.0 s]
   gives the smoothed speed (its value at t_k) and the acceleration (its slope, m/s²); ω is
   averaged over the same window;
3. the label is the first that applies, in this order:

   - ``standing``: smoothed speed < ``standing_mps`` [0.3 m/s];
   - ``cornering``: |mean ω| > ``cornering_dps`` [5 deg/s];
   - ``accelerating``: acceleration > ``accel_mps2`` [0.5 m/s²];
   - ``braking``: acceleration < -``accel_mps2``;
   - ``cruising``: otherwise;

4. runs shorter than ``min_frames`` [5] frames are merged into the run before them (the first
   run into the one after it), so noise does not cut the sequence into single frames.

Per segment, each σ is the root mean square of the per-frame standard deviations (square root of
the mean variance) over the segment's frames that were estimated (``status == "ok"``; bridged
frames carry the prediction's inflated covariance, not an estimate's).

Pure numpy; no files, no printing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import quaternion as Q

__all__ = ["LABELS", "SegmentRule", "Segment", "MotionProfile", "motion_profile", "label_frames",
           "segments_from_labels", "segment_sigmas", "SIGMA_COLUMNS"]

#: labels in the order the rule tests them
LABELS = ("standing", "cornering", "accelerating", "braking", "cruising")
#: the columns of :func:`segment_sigmas`, in order (paper's Table I): degrees, then millimetres
SIGMA_COLUMNS = ("pitch_deg", "heading_deg", "roll_deg", "x_mm", "y_mm", "z_mm")


@dataclass(frozen=True)
class SegmentRule:
    """Thresholds of the labelling rule (module docstring).

    Attributes
    ----------
    window_s : float   s, width of the centred smoothing window
    standing_mps : float   m/s, below: standing
    cornering_dps : float   deg/s, |heading rate| above: cornering
    accel_mps2 : float   m/s², |acceleration| above: accelerating or braking
    min_frames : int   shorter runs are merged into a neighbour
    """

    window_s: float = 1.0
    standing_mps: float = 0.3
    cornering_dps: float = 5.0
    accel_mps2: float = 0.5
    min_frames: int = 5

    def __post_init__(self) -> None:
        if not (self.window_s > 0 and self.standing_mps >= 0 and self.cornering_dps > 0
                and self.accel_mps2 > 0 and self.min_frames >= 1):
            raise ValueError(f"invalid SegmentRule {self}: window_s, cornering_dps, accel_mps2 "
                             "must be > 0, standing_mps >= 0, min_frames >= 1")

    def text(self) -> str:
        """The rule in one line, for table captions."""
        return (f"per frame, from the estimated motion over a {self.window_s:g} s window: "
                f"standing if speed < {self.standing_mps:g} m/s, else cornering if |heading rate| "
                f"> {self.cornering_dps:g} deg/s, else accelerating / braking if acceleration "
                f"> +{self.accel_mps2:g} / < -{self.accel_mps2:g} m/s^2, else cruising; runs "
                f"shorter than {self.min_frames} frames merged into the run before")


@dataclass(frozen=True)
class Segment:
    """Frames ``start .. stop-1`` (motion frames, >= 1) with one label."""

    label: str
    start: int
    stop: int

    def __len__(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True, eq=False)
class MotionProfile:
    """Per-frame kinematics, shape (N,) each; frame 0 (no motion) is NaN.

    speed : m/s (raw |t_k| / dt_k); speed_smooth : m/s; accel : m/s²; heading_rate : rad/s
    (smoothed, about the camera's y axis, positive turning right for y down).
    """

    speed: np.ndarray
    speed_smooth: np.ndarray
    accel: np.ndarray
    heading_rate: np.ndarray


def motion_profile(motions: np.ndarray, timestamps: np.ndarray, window_s: float) -> MotionProfile:
    """Speed, acceleration and heading rate of a trajectory's frame-to-frame motions (step 1-2).

    Parameters
    ----------
    motions : array, shape (N, 4, 4)   ``T_prev_curr[k]`` (frame k-1), metres; [0] unused
    timestamps : array, shape (N,)   s, increasing
    window_s : float   s, width of the centred window (at least 2 motions are always used)

    Returns
    -------
    MotionProfile
    """
    M = np.asarray(motions, float)
    ts = np.asarray(timestamps, float)
    n = len(M)
    nan = np.full(n, np.nan)
    if n < 2:
        return MotionProfile(nan, nan.copy(), nan.copy(), nan.copy())
    dt = np.diff(ts)
    dt = np.where(dt > 0, dt, np.nan)
    speed = nan.copy()
    speed[1:] = np.linalg.norm(M[1:, :3, 3], axis=1) / dt
    rate = nan.copy()
    rate[1:] = Q.q_to_rotvec(Q.matrix_to_q(M[1:, :3, :3]))[:, 1] / dt
    t = ts[1:]
    v, w = speed[1:], rate[1:]
    ok = np.isfinite(v) & np.isfinite(w)
    # window membership (N-1, N-1): |t_i - t_j| <= window/2, widened to the nearest neighbour
    gap = np.abs(t[:, None] - t[None, :])
    near = np.sort(gap, axis=1)[:, min(1, len(t) - 1)][:, None]
    W = ((gap <= 0.5 * window_s) | (gap <= near)) & ok[None, :]
    cnt = W.sum(1)
    tm = np.where(W, t[None, :], 0.0).sum(1) / np.maximum(cnt, 1)
    dtw = np.where(W, t[None, :] - tm[:, None], 0.0)
    vz = np.where(W, v[None, :], 0.0)
    vm = vz.sum(1) / np.maximum(cnt, 1)
    sxx = (dtw * dtw).sum(1)
    sxy = (dtw * vz).sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = np.where(sxx > 0, sxy / sxx, 0.0)
    smooth = vm + slope * (t - tm)
    wm = np.where(W, w[None, :], 0.0).sum(1) / np.maximum(cnt, 1)
    bad = cnt == 0
    out_v, out_a, out_w = nan.copy(), nan.copy(), nan.copy()
    out_v[1:] = np.where(bad, np.nan, smooth)
    out_a[1:] = np.where(bad, np.nan, slope)
    out_w[1:] = np.where(bad, np.nan, wm)
    return MotionProfile(speed, out_v, out_a, out_w)


def label_frames(profile: MotionProfile, rule: SegmentRule = SegmentRule()) -> np.ndarray:
    """Step 3: one label of :data:`LABELS` per frame, shape (N,) str; frame 0 and frames without
    a finite profile get ``""``."""
    v, a, w = profile.speed_smooth, profile.accel, profile.heading_rate
    n = len(v)
    lab = np.full(n, "cruising", dtype=object)
    lab[a < -rule.accel_mps2] = "braking"
    lab[a > rule.accel_mps2] = "accelerating"
    lab[np.abs(w) > np.radians(rule.cornering_dps)] = "cornering"
    lab[v < rule.standing_mps] = "standing"
    lab[~(np.isfinite(v) & np.isfinite(a) & np.isfinite(w))] = ""
    return lab.astype(str)


def _runs(labels: np.ndarray) -> list[list]:
    """[[label, start, stop], ...] of equal consecutive labels, frames >= 1."""
    runs: list[list] = []
    for k in range(1, len(labels)):
        if runs and runs[-1][0] == labels[k]:
            runs[-1][2] = k + 1
        else:
            runs.append([labels[k], k, k + 1])
    return runs


def segments_from_labels(labels: np.ndarray, min_frames: int = 1) -> list[Segment]:
    """Step 4: consecutive frames (>= 1) with one label; runs shorter than ``min_frames`` are
    merged into the run before them (the first into the run after it) and equal neighbours
    joined. The segments cover frames 1 .. N-1 exactly, in order."""
    runs = _runs(np.asarray(labels))
    changed = True
    while changed and len(runs) > 1:
        changed = False
        for i, r in enumerate(runs):
            if r[2] - r[1] < min_frames:
                j = i - 1 if i > 0 else i + 1
                lo, hi = min(r[1], runs[j][1]), max(r[2], runs[j][2])
                runs[j][1], runs[j][2] = lo, hi
                del runs[i]
                merged: list[list] = []      # join equal neighbours
                for q in runs:
                    if merged and merged[-1][0] == q[0]:
                        merged[-1][2] = q[2]
                    else:
                        merged.append(q)
                runs = merged
                changed = True
                break
    return [Segment(str(lab), int(a), int(b)) for lab, a, b in runs]


def segment_sigmas(motion_covs: np.ndarray, use: np.ndarray, segments: list[Segment]) -> np.ndarray:
    """σ of pitch, heading, roll (deg) and X, Y, Z (mm) per segment (Table I).

    Parameters
    ----------
    motion_covs : array, shape (N, 6, 6)   frame-to-frame covariances, ``rotvec_left``
        (translation m, then rotation rad about the camera's x (pitch), y (heading), z (roll))
    use : array of bool, shape (N,)   frames that count (estimated ones)
    segments : list of Segment

    Returns
    -------
    array, shape (S, 6)   columns :data:`SIGMA_COLUMNS`: RMS over the segment's used frames of
        the per-frame σ; NaN for a segment without a used frame
    """
    C = np.asarray(motion_covs, float)
    var = np.clip(np.diagonal(C, axis1=1, axis2=2), 0.0, None)     # (N, 6)
    scale = np.array([np.degrees(1.0)] * 3 + [1e3] * 3)
    out = np.full((len(segments), 6), np.nan)
    use = np.asarray(use, bool)
    for i, s in enumerate(segments):              # a loop over segments (a handful)
        m = use[s.start:s.stop]
        if m.any():
            v = var[s.start:s.stop][m].mean(0)
            out[i] = np.sqrt(v[[3, 4, 5, 0, 1, 2]]) * scale
    return out
