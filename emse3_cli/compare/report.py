"""The figures and tables of ``emse3 compare`` on a real sequence, from the selectors' run folders.

:func:`write_compare_report` writes, into the comparison folder (an
:class:`~emse3_cli.io.output.OutputDir`, every file atomic):

- ``trajectories.png``: top view of every selector and the ground truth (Fig. 4), end points
  magnified;
- ``errors_per_frame.png`` (ground truth only): frame-to-frame translation / rotation error and
  the position drift;
- ``timing.png``: time per frame per selector and per stage;
- ``so3_ellipsoid.png`` + ``so3_frame.npz``: Fig. 5 for one frame
  (:class:`~emse3_cli.compare.tables.So3Capture`);
- ``covariance_vs_error.png`` (ground truth only): estimated σ against the actual error per axis;
- ``table_std.csv`` / ``.md``: Table I per segment (:mod:`emse3_cli.metrics.segments`);
- ``summary.csv`` / ``.md``: per selector, the numbers of its report.json;
- ``README.md``: what each file shows.

Without ground truth the ground-truth figures and columns are left out and a note says so.
"""
from __future__ import annotations

import numpy as np

from ..io.output import OutputDir, atomic_save_npz, atomic_write_text
from ..io.run_folder import RunFolder
from ..metrics.segments import SegmentRule
from .tables import (SUMMARY_COLUMNS, SUMMARY_GT_COLUMNS, TABLE_STD_COLUMNS, markdown_table,
                     so3_chart, summary_rows, table_std_rows, table_std_source, write_csv)

__all__ = ["REPORT_FILES", "write_compare_report", "NO_GT_NOTE"]

#: every file the report may write (for the up-front name check of prepare_output_dir)
REPORT_FILES = ("trajectories.png", "errors_per_frame.png", "timing.png", "so3_ellipsoid.png",
                "so3_frame.npz", "covariance_vs_error.png", "table_std.csv", "table_std.md",
                "summary.csv", "summary.md", "README.md")

NO_GT_NOTE = ("no ground truth: errors_per_frame.png, covariance_vs_error.png and the "
              "ground-truth columns of summary (end point, RPE, ATE, KITTI) are left out")

_SUMMARY_HEAD = {"selector": "selector", "frames": "frames", "bridged_frames": "bridged",
                 "fallback_frames": "fallback", "distance_m": "distance m",
                 "loop_closure_error_m": "loop m", "loop_closure_error_pct": "loop %",
                 "mean_ms_per_frame": "mean ms/frame", "median_ms_per_frame": "median ms/frame",
                 "end_point_error_m": "end pt m", "end_point_error_pct": "end pt %",
                 "rpe_trans_rmse_m": "RPE t m", "rpe_rot_rmse_deg": "RPE r deg",
                 "ate_rmse_m": "ATE m", "kitti_t_err_pct": "KITTI t %",
                 "kitti_r_err_deg_per_100m": "KITTI r deg/100m"}
_SUMMARY_FMT = {"distance_m": ".2f", "loop_closure_error_m": ".3f",
                "loop_closure_error_pct": ".3f", "mean_ms_per_frame": ".1f",
                "median_ms_per_frame": ".1f", "end_point_error_m": ".3f",
                "end_point_error_pct": ".3f", "rpe_trans_rmse_m": ".4f",
                "rpe_rot_rmse_deg": ".4f", "ate_rmse_m": ".3f", "kitti_t_err_pct": ".3f",
                "kitti_r_err_deg_per_100m": ".4f"}
_STD_HEAD = {"pitch_deg": "pitch deg", "heading_deg": "heading deg", "roll_deg": "roll deg",
             "x_mm": "X mm", "y_mm": "Y mm", "z_mm": "Z mm", "first_frame": "first",
             "last_frame": "last", "duration_s": "s", "mean_speed_mps": "m/s"}
_STD_FMT = {"duration_s": ".1f", "mean_speed_mps": ".2f", "pitch_deg": ".4f",
            "heading_deg": ".4f", "roll_deg": ".4f", "x_mm": ".2f", "y_mm": ".2f", "z_mm": ".2f"}


def _cov_meaning(selector: str) -> str:
    if selector == "em":
        return ("EM-SE(3)'s Σ_m (eq. 13): the spread of the inlier 6-point hypotheses, as in the "
                "paper's Table I (not the uncertainty of the mean)")
    return (f"{selector}'s covariance: the first-order covariance of the HEIV refit on the inlier "
            "landmarks (run `compare` with `em` among the selectors for the paper's Σ_m)")


def write_compare_report(od: OutputDir, runs: dict[str, RunFolder], gt: np.ndarray | None,
                         name: str, detector: str, so3: dict | None = None,
                         pass_wall_s: float | None = None,
                         rule: SegmentRule = SegmentRule()) -> dict:
    """Write the figures and tables (module docstring) of the runs of one sequence.

    Parameters
    ----------
    od : OutputDir   the comparison folder
    runs : dict selector -> RunFolder   in the comparison's order
    gt : array, shape (N, 4, 4), optional   ground truth (world = camera 0)
    name, detector : str   the sequence's name and the feature detector (titles)
    so3 : dict, optional   :attr:`emse3_cli.compare.tables.So3Capture.data`
    pass_wall_s : float, optional   wall time of the whole shared pass, s
    rule : SegmentRule

    Returns
    -------
    dict   ``summary`` (rows), ``summary_columns``, ``table_std`` (segment rows),
        ``table_std_labels`` (label rows), ``table_std_source``, ``notes`` (list of str),
        ``files`` (names written)
    """
    from ..plots import compare as PC
    from ..plots import covariance as PCOV
    has_gt = gt is not None
    notes: list[str] = []
    files: list[str] = []
    if not has_gt:
        notes.append(NO_GT_NOTE)
    sels = list(runs)
    label = f"{name} ({detector}, {len(next(iter(runs.values())).poses)} frames)"
    poses = {s: r.poses for s, r in runs.items()}

    PC.trajectories_figure(poses, od.file("trajectories.png"), gt=gt,
                           title=f"{label}: trajectories of every selector, one shared pass")
    files.append("trajectories.png")
    if has_gt:
        PC.errors_per_frame_figure(poses, gt, od.file("errors_per_frame.png"),
                                   title=f"{label}: errors against the ground truth")
        files.append("errors_per_frame.png")
        used = {s: (r.poses, r.motion_covs, r.status == "ok") for s, r in runs.items()}
        PCOV.covariance_vs_error_figure(
            used, gt, od.file("covariance_vs_error.png"),
            title=f"{label}: estimated σ against actual error, per frame and axis",
            note="each selector's own covariance (em: Σ_m, the spread of the inlier hypotheses; "
                 "refined and pnp: first-order); against a noisy ground truth (e.g. KITTI's) the "
                 "error includes the ground truth's own noise")
        files.append("covariance_vs_error.png")
    n_frames = len(next(iter(runs.values())).poses)
    PC.timing_figure({s: r.timings_ms for s, r in runs.items()}, od.file("timing.png"),
                     title=f"{label}: time per frame",
                     pass_ms_per_frame=None if pass_wall_s is None
                     else 1e3 * pass_wall_s / max(n_frames, 1))
    files.append("timing.png")

    if so3 is not None:
        atomic_save_npz(od.file("so3_frame.npz"), **{k: np.asarray(v) for k, v in so3.items()},
                        convention=np.array("cov: Sigma_m of EM-SE(3), half_angle_right; "
                                            "quaternions w, x, y, z; T_prev_curr of the frame"))
        files.append("so3_frame.npz")
        d, C = so3_chart(so3)
        k = so3["frame"]
        how = ("EM-SE(3) of the em run" if so3["em_source"] == "own" else
               f"EM-SE(3) run on {so3['selector']}'s hypotheses of this frame")
        PCOV.so3_ellipsoid_figure(
            d, C, so3["weights"], od.file("so3_ellipsoid.png"),
            title=f"{label}: frame {k}, rotation hypotheses in so(3) (paper Fig. 5)",
            note=f"{how}; frame rotation {so3['angle_deg']:.2f} deg; δ = 2 log(q̄* q_i) "
                 "(eq. 3), Σ = 4 Σ_q (Σ_m's rotation block, eq. 13)")
        files.append("so3_ellipsoid.png")
    else:
        notes.append("no so3_ellipsoid.png: no hypothesis-based selector (em, em-refine, ransac, "
                     "ransac-refine) was compared, or --frame names a frame it did not estimate")

    # Table I
    src = table_std_source(sels)
    seg_rows, lab_rows = [], []
    if src is not None:
        r = runs[src]
        seg_rows, lab_rows = table_std_rows(r.motions, r.motion_covs, r.timestamps, r.status, rule)
        write_csv(od.file("table_std.csv"), ("kind",) + TABLE_STD_COLUMNS,
                   [{"kind": "segment", **x} for x in seg_rows]
                   + [{"kind": "label", **x} for x in lab_rows])
        md = [f"# Table I: standard deviations per segment, {label}", "",
              f"Covariance: {_cov_meaning(src)}; per segment the root mean square of the "
              "per-frame σ over its estimated (not bridged) frames. Pitch, heading, roll: rotation "
              "about the camera's x (right), y (down), z (forward) axes; X, Y, Z along them.", "",
              f"Segments: labelled from the estimated motion of `{src}` (no ground truth used): "
              f"{rule.text()}.", "", "## Per label (every segment of the label)", "",
              markdown_table(("label", "frames", "duration_s", "mean_speed_mps",
                              *TABLE_STD_COLUMNS[7:]), lab_rows, _STD_FMT, _STD_HEAD),
              "## Per segment", "",
              markdown_table(TABLE_STD_COLUMNS, seg_rows, _STD_FMT, _STD_HEAD)]
        atomic_write_text(od.file("table_std.md"), "\n".join(md))
        files += ["table_std.csv", "table_std.md"]
    else:
        notes.append("no table_std: neither em nor em-refine was compared")

    # summary
    reports = [r.report for r in runs.values()]
    rows = summary_rows(reports, has_gt)
    cols = SUMMARY_COLUMNS + (SUMMARY_GT_COLUMNS if has_gt else ())
    write_csv(od.file("summary.csv"), cols, rows)
    md = [f"# emse3 compare: {label}", "",
          "One row per selector; every number is copied from that selector's `report.json` "
          "(`<selector>/report.json`). mean ms/frame = wall_s / frames, median ms/frame = "
          "median_stage_ms.total over frames 1..N-1: the wait for the shared front end plus the "
          "selector's own stages; in a shared pass the front end (prefetched in a thread) is "
          "mostly hidden behind the other selectors, so these underestimate a run alone "
          "(alone a frame takes about the longer of the front end and the selector's own "
          "stages: timing.png)." + (
              " End point: distance to the ground truth's final position (% of its path); RPE: "
              "frame-to-frame RMSE; ATE: RMSE without alignment; KITTI: devkit metric over "
              "100-800 m segments (n/a on shorter paths)." if has_gt else ""), "",
          markdown_table(cols, rows, _SUMMARY_FMT, _SUMMARY_HEAD)]
    if pass_wall_s is not None:
        md += [f"The whole shared pass (every selector) took {pass_wall_s:.1f} s "
               f"({1e3 * pass_wall_s / max(n_frames, 1):.0f} ms/frame).", ""]
    if notes:
        md += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    atomic_write_text(od.file("summary.md"), "\n".join(md))
    files += ["summary.csv", "summary.md"]
    atomic_write_text(od.file("README.md"), _readme(has_gt, so3 is not None, src))
    files.append("README.md")
    return {"summary": rows, "summary_columns": list(cols), "table_std": seg_rows,
            "table_std_labels": lab_rows, "table_std_source": src, "notes": notes, "files": files}


def _readme(has_gt: bool, so3: bool, src: str | None) -> str:
    lines = [
        "# emse3 compare results", "",
        "Every selector ran in one pass over the frames (shared features and matches); each has a "
        "complete `emse3 run` folder `<selector>/` (its own README.md describes it).", "",
        "- `summary.csv` / `summary.md`: per selector: frames, bridged and fallback frames, "
        "distance, loop closure (m, %), mean and median time per frame"
        + (", end-point error, RPE, ATE, KITTI metric" if has_gt else "")
        + "; the numbers of each `<selector>/report.json`.",
        "- `compare.csv` / `compare.json`: the same per-selector figures with fps and wall time "
        "(compare.json also names the sequence and the config).",
        "- `trajectories.png`: top view (x right, z forward of camera 0, metres) of every "
        "selector" + (" and the ground truth" if has_gt else "") + "; right: the end points "
        "magnified, with each end point's distance to " + ("the ground truth's end." if has_gt
                                                           else "the start (loop closure)."),
    ]
    if has_gt:
        lines += [
            "- `errors_per_frame.png`: per frame, the translation (mm) and rotation (deg) error "
            "of each selector's frame-to-frame motion (log scale, running median), and the "
            "drift |p_est(k) - p_gt(k)| (m).",
            "- `covariance_vs_error.png`: per frame and axis (x, y, z mm; pitch, heading, roll "
            "deg), the selector's estimated σ against its actual error; points below the solid "
            "line are within 1σ, below the dashed within 3σ (honest: ~68 % and ~99.7 %)."]
    lines += [
        "- `timing.png`: left, each selector's own stages per frame (ms) against the shared "
        "front end's median (load + extract, prefetched in a thread) and the whole pass's wall "
        "time per frame; right, the median per stage.",
    ]
    if so3:
        lines += ["- `so3_ellipsoid.png`: the paper's Fig. 5 for one frame (`--frame`, default the "
                  "largest rotation): the rotation hypotheses relative to the EM mean (deg), "
                  "coloured by EM weight, with the 1σ and 3σ ellipsoids of EM's rotation "
                  "covariance, in 3-D and in three projections; `so3_frame.npz` holds the data."]
    if src:
        lines += [f"- `table_std.csv` / `table_std.md`: the paper's Table I from `{src}`'s "
                  "covariance: σ of pitch, heading, roll (deg) and X, Y, Z (mm) per segment "
                  "(accelerating, braking, cornering, cruising, standing; the rule is in "
                  "table_std.md) and per label."]
    if not has_gt:
        lines += ["", f"Note: {NO_GT_NOTE}."]
    return "\n".join(lines) + "\n"
