"""The numbers and tables of ``emse3 compare`` (numpy; no printing; files only through
:func:`write_csv`).

- :func:`summary_rows`: one row per selector from its ``report.json`` (numbers copied, never
  recomputed, so the tables equal the reports).
- :func:`table_std_rows`: the paper's Table I: σ of pitch, heading, roll (deg) and X, Y, Z (mm)
  of EM-SE(3)'s motion covariance per segment labelled by :mod:`emse3_cli.metrics.segments`.
- :class:`So3Capture`: the hook (:func:`emse3_cli.pipeline.run_trackers` ``on_estimate``) that
  keeps one frame's rotation hypotheses and EM weights in the same pass (the paper's Fig. 5).
- :func:`markdown_table`: rows as a GitHub Markdown table.
- :func:`write_csv`: rows as a CSV file, the one CSV writer (cells by :func:`csv_value`, or
  :func:`csv_value_g10` for the synthetic experiment's files).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..geometry import convert_cov
from ..geometry import quaternion as Q
from ..io.output import atomic_open
from ..metrics.segments import (LABELS, SIGMA_COLUMNS, Segment, SegmentRule, label_frames,
                                motion_profile, segment_sigmas, segments_from_labels)

__all__ = ["SUMMARY_COLUMNS", "SUMMARY_GT_COLUMNS", "summary_rows", "TABLE_STD_COLUMNS",
           "table_std_source", "table_std_rows", "So3Capture", "so3_chart", "markdown_table",
           "fmt_cell", "csv_value", "csv_value_g10", "write_csv"]

#: summary.csv columns without ground truth (times in ms per frame)
SUMMARY_COLUMNS = ("selector", "frames", "bridged_frames", "fallback_frames", "distance_m",
                   "loop_closure_error_m", "loop_closure_error_pct", "mean_ms_per_frame",
                   "median_ms_per_frame")
#: added with ground truth (report.json "gt")
SUMMARY_GT_COLUMNS = ("end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m",
                      "rpe_rot_rmse_deg", "ate_rmse_m", "kitti_t_err_pct",
                      "kitti_r_err_deg_per_100m")


def summary_rows(reports: Sequence[dict], has_gt: bool) -> list[dict]:
    """One dict per report: :data:`SUMMARY_COLUMNS` (+ :data:`SUMMARY_GT_COLUMNS` with ground
    truth).

    ``mean_ms_per_frame`` is ``1000 wall_s / frames`` and ``median_ms_per_frame`` the report's
    ``median_stage_ms["total"]`` (frames after the first); undefined values are None.
    """
    rows = []
    for rep in reports:
        r = {"selector": rep["selector"], "frames": rep["frames"],
             "bridged_frames": rep["bridged_frames"],
             "fallback_frames": len(rep["fallback_frames"]), "distance_m": rep["distance_m"],
             "loop_closure_error_m": rep["loop_closure_error_m"],
             "loop_closure_error_pct": rep["loop_closure_error_pct"],
             "mean_ms_per_frame": 1e3 * rep["wall_s"] / rep["frames"] if rep["frames"] else None,
             "median_ms_per_frame": rep["median_stage_ms"]["total"]}
        if has_gt:
            g = rep.get("gt") or {}
            r.update({k: g.get(k) for k in SUMMARY_GT_COLUMNS})
        rows.append(r)
    return rows


#: table_std.csv columns
TABLE_STD_COLUMNS = ("segment", "label", "first_frame", "last_frame", "frames", "duration_s",
                     "mean_speed_mps") + SIGMA_COLUMNS


def table_std_source(selectors: Sequence[str]) -> str | None:
    """Whose covariance Table I shows: ``em`` (Σ_m, the spread of the inlier hypotheses, as in
    the paper), else ``em-refine`` (the refit's first-order covariance), else None."""
    for s in ("em", "em-refine"):
        if s in selectors:
            return s
    return None


def table_std_rows(motions: np.ndarray, motion_covs: np.ndarray, timestamps: np.ndarray,
                   status: np.ndarray, rule: SegmentRule = SegmentRule()
                   ) -> tuple[list[dict], list[dict]]:
    """Table I per segment and per label.

    Parameters
    ----------
    motions : array, shape (N, 4, 4)   estimated T_prev_curr (frame k-1), metres
    motion_covs : array, shape (N, 6, 6)   their covariances, ``rotvec_left``
    timestamps : array, shape (N,)   s
    status : array of str, shape (N,)   frames with ``"ok"`` count for the σ
    rule : SegmentRule

    Returns
    -------
    (segment rows, label rows)   dicts with :data:`TABLE_STD_COLUMNS`; a label row aggregates
        every segment of that label (``segment`` = "all"), σ as RMS over all its frames.
    """
    prof = motion_profile(motions, timestamps, rule.window_s)
    labels = label_frames(prof, rule)
    segs = segments_from_labels(labels, rule.min_frames)
    use = np.asarray(status) == "ok"
    sig = segment_sigmas(motion_covs, use, segs)
    ts = np.asarray(timestamps, float)

    def row(name, label, frames, s):
        fr = np.asarray(frames)
        return {"segment": name, "label": label, "first_frame": int(fr.min()),
                "last_frame": int(fr.max()), "frames": int(len(fr)),
                "duration_s": float(np.sum(ts[fr] - ts[fr - 1])),
                "mean_speed_mps": float(np.nanmean(prof.speed[fr])),
                **{c: (None if not math.isfinite(v) else float(v))
                   for c, v in zip(SIGMA_COLUMNS, s)}}

    seg_rows = [row(str(i + 1), s.label, np.arange(s.start, s.stop), sig[i])
                for i, s in enumerate(segs)]
    seg_label = np.full(len(ts), "", dtype=object)
    for sg in segs:
        seg_label[sg.start:sg.stop] = sg.label
    label_rows = []
    for lab in LABELS:
        mine = seg_label == lab
        if not mine.any():
            continue
        s6 = segment_sigmas(motion_covs, use & mine, [Segment(lab, 1, len(ts))])[0]
        label_rows.append(row("all", lab, np.flatnonzero(mine), s6))
    return seg_rows, label_rows


class So3Capture:
    """Keeps one frame's rotation hypotheses and EM-SE(3) weights during the pass (Fig. 5).

    Use as ``on_estimate`` of :func:`emse3_cli.pipeline.run_trackers`. Only tracker ``tracker``
    is watched. With ``frame`` given, that frame is kept; else the frame whose estimated rotation
    angle is the largest so far (so the default needs no second pass). When the watched selector
    is ``em`` its own estimate is used; for another hypothesis-based selector EM-SE(3) (the
    paper's, ``select_em`` with the tracker's select config and prior) is run on the same
    hypotheses at that frame only, with its own generator (the tracker's stream is untouched).

    Attributes
    ----------
    data : dict or None   ``frame``, ``selector``, ``em_source`` ("own" | "rerun"),
        ``hyp_quat_wxyz`` (M, 4), ``hyp_trans`` (M, 3) m, ``weights`` (M,) EM inlier
        probabilities, ``mean_quat_wxyz`` (4,), ``mean_trans`` (3,), ``cov`` (6, 6) Σ_m
        ``half_angle_right``, ``angle_deg`` of the watched selector's estimate
    """

    def __init__(self, tracker: int, selector: str, select_config, frame: int | None = None):
        self.tracker, self.selector, self.select_config = tracker, selector, select_config
        self.frame = frame
        self.best = -1.0
        self.data: dict | None = None

    def __call__(self, i: int, k: int, est, hyps, lms, prior) -> None:
        if i != self.tracker or hyps is None or len(hyps) < 2:
            return
        ang = float(np.degrees(est.motion.angle()))
        if self.frame is not None:
            if k != self.frame:
                return
        elif ang <= self.best:
            return
        if est.method == "em" and len(est.weights) == len(hyps):
            em, source = est, "own"
        else:
            from ..select.selectors import select_em
            em, source = select_em(hyps, lms, config=self.select_config, prior=prior,
                                   rng=np.random.default_rng(k)), "rerun"
        cov = convert_cov(em.cov, em.motion.quat_wxyz, em.cov_convention, "half_angle_right")
        self.best = ang
        self.data = {"frame": k, "selector": self.selector, "em_source": source,
                     "hyp_quat_wxyz": np.array(hyps.motions.quat_wxyz),
                     "hyp_trans": np.array(hyps.motions.trans),
                     "weights": np.array(em.weights, float),
                     "mean_quat_wxyz": np.array(em.motion.quat_wxyz),
                     "mean_trans": np.array(em.motion.trans), "cov": np.array(cov),
                     "angle_deg": ang}


def so3_chart(data: dict) -> tuple[np.ndarray, np.ndarray]:
    """Hypotheses in so(3) about the EM mean, in degrees, and the matching covariance.

    ``δ_i = 2 log(q̄* q_i)`` (eq. 3: the EM chart at the mean, half-angle, times 2 to read as a
    rotation vector; components about the camera's x (pitch), y (heading), z (roll) of frame
    k-1) and ``4 Σ_q`` (the rotation block of Σ_m, same scaling), degrees and degrees².

    Returns
    -------
    (delta (M, 3) deg, cov (3, 3) deg²)
    """
    qbar = np.asarray(data["mean_quat_wxyz"], float)
    q = np.asarray(data["hyp_quat_wxyz"], float)
    u = Q.qlog_at(np.broadcast_to(qbar, q.shape), q)
    d = np.degrees(2.0 * u)
    C = 4.0 * np.asarray(data["cov"], float)[3:, 3:] * math.degrees(1.0) ** 2
    return d, C


def fmt_cell(v, fmt: str = ".4g") -> str:
    """A table cell: '' for None / non-finite, ints as they are, floats with ``fmt``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, (bool, np.bool_)):
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return format(float(v), fmt)
    return str(v)


def markdown_table(columns: Sequence[str], rows: Sequence[dict],
                   formats: dict | None = None, headers: dict | None = None) -> str:
    """GitHub Markdown table of ``rows`` (dicts) in ``columns`` order; per-column ``formats``."""
    formats = formats or {}
    headers = headers or {}
    head = [headers.get(c, c) for c in columns]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join("---" if i == 0 else "---:" for i in range(len(columns))) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt_cell(r.get(c), formats.get(c, ".4g"))
                                       for c in columns) + " |")
    return "\n".join(lines) + "\n"


def csv_value(v) -> str:
    """A CSV cell: "" for None / non-finite, floats by repr (round-trips exactly)."""
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return ""
    return repr(float(v)) if isinstance(v, float) else str(v)   # repr: round-trips exactly


def csv_value_g10(v) -> Any:
    """A CSV cell of the synthetic experiment's files: floats with 10 significant digits
    (``nan`` written as such), None as "", anything else as it is."""
    if isinstance(v, float):
        return f"{v:.10g}"
    return v


def write_csv(path: str | Path, columns: Sequence[str], rows: Sequence[dict],
              cell: Callable[[Any], Any] = csv_value) -> None:
    """Write ``rows`` (dicts; other keys ignored, a missing one is None) in ``columns`` order
    under a header row, atomically (``\\r\\n`` line ends, the csv module's default); each value
    through ``cell`` (:func:`csv_value`: exact floats; :func:`csv_value_g10`: 10 digits)."""
    with atomic_open(path, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([cell(r.get(c)) for c in columns])
