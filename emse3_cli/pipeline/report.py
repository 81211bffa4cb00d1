"""What a run reports: the per-frame records, the result of a pass, and ``report.json``'s figures.

:class:`FrameRecord` (one per frame, written to frames.csv as it is done), :class:`RunResult`
(a finished or partial pass of one tracker) and :func:`build_report` (the figures of
report.json, with the ground-truth evaluation when the sequence has one). No files here.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import RunConfig
from .frontend import rectification_summary

__all__ = ["STAGES", "FrameRecord", "RunResult", "build_report", "skipped_files_record",
           "SKIPPED_NAMES_SHOWN", "UNREADABLE", "unreadable_record"]

#: names of skipped OS and editor files report.json lists (the count is always complete)
SKIPPED_NAMES_SHOWN = 20

#: Stages timed per frame, in order (milliseconds in ``FrameRecord.timings_ms``), plus ``total``.
STAGES = ("load", "extract", "match", "landmarks", "hypotheses", "select")


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """What happened at one frame.

    Attributes
    ----------
    index : int   frame number (0-based, in the sequence)
    timestamp : float   s
    status : str   ``"first"`` (frame 0), ``"ok"`` (estimated) or ``"bridged"`` (prediction used)
    reason : str   why a frame was bridged ("" otherwise)
    n_left, n_right : int   features detected in the left / right image
    n_stereo : int   stereo matches of this frame
    n_matches : int   quad matches with frame k-1 (= landmarks before depth gating)
    n_landmarks : int   landmark pairs given to the estimator
    n_hypotheses : int   hypotheses drawn (0 for pnp)
    n_inliers : int   inlier landmarks of the estimate
    iterations : int   EM (or selector) iterations
    p_inlier : float   EM inlier mixing weight p_I (eq. 14); NaN-free: -1 when not reported
    method : str   the selector's method string
    motion : array, shape (4, 4)   T_prev_curr (identity at frame 0), metres
    motion_cov : array, shape (6, 6)   its covariance, ``"rotvec_left"`` (frame k-1)
    pose : array, shape (4, 4)   T_world_cam[k]
    pose_cov : array, shape (6, 6)   its covariance, ``"rotvec_left"`` (world = camera 0)
    timings_ms : dict   ms per stage of :data:`STAGES` and ``total``
    disparity_offset_px : float   the disparity offset applied to this frame's quads, px
    disparity_offset_sigma_px : float   its standard deviation (OffsetEstimator.sigma), px
    disparity_offset_converged : bool   the offset estimate had converged (OffsetEstimator)
    stereo_dy_px, stereo_dy_spread_px : float   median and robust spread of y_l - y_r over this
        frame's stereo matches, px (:func:`emse3_cli.stereo.vertical_disparity`; nan: too few)
    n_epipolar_rejected : int   quads with frame k-1 dropped off their row
        (:func:`emse3_cli.stereo.epipolar_gate`), before ``n_matches``
    """

    index: int
    timestamp: float
    status: str
    reason: str
    n_left: int
    n_right: int
    n_stereo: int
    n_matches: int
    n_landmarks: int
    n_hypotheses: int
    n_inliers: int
    iterations: int
    p_inlier: float
    method: str
    motion: np.ndarray
    motion_cov: np.ndarray
    pose: np.ndarray
    pose_cov: np.ndarray
    timings_ms: dict = field(default_factory=dict)
    disparity_offset_px: float = 0.0
    disparity_offset_sigma_px: float = 0.0
    disparity_offset_converged: bool = False
    stereo_dy_px: float = float("nan")
    stereo_dy_spread_px: float = float("nan")
    n_epipolar_rejected: int = 0


@dataclass(frozen=True, eq=False)
class RunResult:
    """A finished run.

    Attributes
    ----------
    frames : tuple of FrameRecord, length N   one per input frame
    poses : array, shape (N, 4, 4)   T_world_cam, frame 0 = I
    pose_covs, motion_covs : array, shape (N, 6, 6)   ``"rotvec_left"``
    timestamps : array, shape (N,)   s
    wall_s : float   wall time of the whole run, s
    fps : float   frames per wall second
    config : RunConfig
    window_motion_covs : array, shape (N, 6, 6), optional   with ``window.frames`` > 0: the
        window smoother's marginal covariance of each motion T_prev_curr[k], ``"rotvec_left"``
        (``poses`` are then the smoothed ones, ``motion_covs`` EM-SE(3)'s)
    window : dict, optional   the smoother's settings and cost (report.json's ``window``)
    """

    frames: tuple
    poses: np.ndarray
    pose_covs: np.ndarray
    motion_covs: np.ndarray
    timestamps: np.ndarray
    wall_s: float
    fps: float
    config: RunConfig
    window_motion_covs: np.ndarray | None = None
    window: dict | None = None

    @property
    def n_bridged(self) -> int:
        return sum(f.status == "bridged" for f in self.frames)


def build_report(result: RunResult, seq=None) -> dict:
    """The figures of ``report.json`` (JSON-serialisable; undefined figures are None).

    Parameters
    ----------
    result : RunResult
    seq : Sequence, optional   for the name, layout and ground truth (``gt_poses`` (N, 4, 4))

    Returns
    -------
    dict   ``frames``, ``bridged_frames``, ``bridged`` (frame, reason), ``unreadable_frames``
        (:func:`unreadable_record`), ``distance_m`` (estimated path length, m),
        ``loop_closure_error_m`` / ``_pct`` (final vs first position; % of distance travelled),
        ``fps``, ``selector``, ``wall_s``, ``median_stage_ms``, and ``gt`` (from
        :func:`metrics.evaluate.evaluate`: end point, RPE, ATE without alignment, KITTI devkit metric)
        when ground truth exists, else None; with a sequence whose image folders held
        operating-system or editor files (``Sequence.skipped_files``), ``skipped_files`` (how
        many) and ``skipped_file_names`` (the first :data:`SKIPPED_NAMES_SHOWN`, relative to the
        sequence's root): :func:`skipped_files_record`, absent when none were skipped.
    """
    from ..chi2 import CHI2_6_95
    from ..metrics.motion import frame_motion_nees
    from ..metrics.evaluate import evaluate
    from ..metrics.trajectory import loop_closure_error, path_length
    lc_m, lc_pct = loop_closure_error(result.poses)
    frames = result.frames
    stages = STAGES + ("total",)
    med = {s: float(np.median([f.timings_ms.get(s, 0.0) for f in frames[1:]])) if len(frames) > 1
           else 0.0 for s in stages}
    rep = {
        "frames": len(frames),
        "bridged_frames": result.n_bridged,
        "bridged": [{"frame": f.index, "reason": f.reason} for f in frames
                    if f.status == "bridged"],
        "fallback_frames": [f.index for f in frames if f.reason.startswith("fallback")],
        **unreadable_record(frames),
        "distance_m": path_length(result.poses),
        "loop_closure_error_m": lc_m,
        "loop_closure_error_pct": lc_pct,
        "fps": result.fps,
        "wall_s": result.wall_s,
        "selector": result.config.selector,
        "detector": result.config.matcher.detector,
        "median_stage_ms": med,
        "disparity_offset_px": frames[-1].disparity_offset_px if frames else 0.0,
        "disparity_offset_sigma_px": frames[-1].disparity_offset_sigma_px if frames else 0.0,
        "disparity_offset_converged_frame": next((f.index for f in frames
                                                  if f.disparity_offset_converged), None),
        "disparity_offset_estimated": result.config.estimate_disparity_offset,
        "median_inliers": float(np.median([f.n_inliers for f in frames[1:]])) if len(frames) > 1
        else 0.0,
        "rectification": rectification_summary(frames, result.config.matcher),
        "gt": None,
    }
    if result.window is not None:
        rep["window"] = dict(result.window)
    if seq is not None:
        rep["sequence"] = {"name": seq.name, "layout": seq.layout, "root": str(seq.root)}
        rep.update(skipped_files_record(seq))
        if seq.gt_poses is not None:
            gt = seq.gt_poses[:len(result.poses)]     # all of it, or a partial run's frames
            ev = evaluate(gt, result.poses)
            ne = frame_motion_nees(gt, result.poses, result.motion_covs)
            ok = np.array([f.status == "ok" for f in result.frames[1:]], bool)
            ne = ne[ok & np.isfinite(ne)]
            ev["motion_nees_mean"] = float(ne.mean()) if len(ne) else None
            ev["motion_nees_median"] = float(np.median(ne)) if len(ne) else None
            ev["motion_nees_below_95_share"] = float(np.mean(ne < CHI2_6_95)) if len(ne) else None
            rep["gt"] = {k: ev[k] for k in (
                "end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m",
                "rpe_rot_rmse_deg", "ate_rmse_m", "kitti_t_err_pct", "kitti_r_err_deg_per_100m",
                "ate_aligned_rmse_m", "kitti_segments", "gt_distance_m", "motion_nees_mean",
                "motion_nees_median", "motion_nees_below_95_share", "t_dir_offset_yaw_deg",
                "t_dir_offset_pitch_deg")}
            rep["gt"]["source"] = seq.gt_source
    return rep


#: the reason of a frame bridged because its images could not be read (:mod:`.passes`)
UNREADABLE = "unreadable: "


def unreadable_record(frames) -> dict:
    """report.json's ``unreadable_frames``: the frames whose images could not be read and were
    bridged (their reasons are in ``bridged``), absent when there are none (so a clean run's
    report keeps its keys)."""
    bad = [f.index for f in frames if f.reason.startswith(UNREADABLE)]
    return {"unreadable_frames": bad} if bad else {}


def skipped_files_record(seq) -> dict:
    """report.json's ``skipped_files`` (count) and ``skipped_file_names`` (the first
    :data:`SKIPPED_NAMES_SHOWN`) of a sequence's OS and editor files (``Sequence.skipped_files``;
    a sequence without the attribute, e.g. the rendered one in memory, has none); {} when
    there are none, so the report of a clean folder keeps its keys."""
    skipped = tuple(getattr(seq, "skipped_files", ()) or ())
    if not skipped:
        return {}
    return {"skipped_files": len(skipped),
            "skipped_file_names": [str(x) for x in skipped[:SKIPPED_NAMES_SHOWN]]}
