"""The leaderboard of a batch: one row per sequence and the dataset average (pure; no files).

Per sequence, from its ``report.json``: frames, distance (the ground truth's path length, else
the estimate's), fps (frames per wall second of the run), end-point error (m, % of the path),
frame-to-frame RPE (translation m, rotation deg), ATE RMSE (m, no alignment) and the KITTI
devkit's t_err (%) and r_err (deg/100 m) with their segment count.

The average row weighs as the KITTI devkit does: t_err and r_err are the mean over *all
segments of all sequences* (each 100..800 m segment counts once, so a sequence weighs by its
segment count), which equals the segment-count-weighted mean of the per-sequence figures.
The others are pooled the same way, each over what it is a mean of: frames and distance are
summed; fps is all frames over all run wall time; the end-point % is the summed end-point
errors over the summed ground-truth paths; RPE and ATE are the RMSE over every frame pair /
frame of every sequence (``sqrt(sum n_i rmse_i^2 / sum n_i)``). Failed sequences and those
without ground truth are left out of the figures they lack; the row says over how many.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass, fields

__all__ = ["LeaderRow", "row_from_result", "average", "csv_text", "markdown_text", "COLUMNS"]


@dataclass(frozen=True)
class LeaderRow:
    """One line of the leaderboard (None: undefined or not measured).

    Attributes
    ----------
    sequence : str   the batch item's name ("average" for the dataset row)
    status : str   complete | skipped (kept from an earlier run) | failed | "" (average)
    frames : int or None
    distance_m : float or None   ground-truth path length, else the estimate's, m
    fps : float or None   frames per wall second of the run
    end_point_m, end_point_pct : float or None   end-point error, m and % of the gt path
    rpe_trans_m, rpe_rot_deg : float or None   frame-to-frame RPE RMSE, m / deg
    ate_m : float or None   ATE RMSE without alignment, m
    t_err_pct, r_err_deg_100m : float or None   KITTI devkit metric, % and deg/100 m
    segments : int or None   devkit segments (100..800 m)
    wall_s : float or None   wall time of the run, s
    gt_distance_m : float or None   ground-truth path length, m
    error : str   the one-line error of a failed sequence; for the average, what it pools
    """

    sequence: str
    status: str
    frames: int | None = None
    distance_m: float | None = None
    fps: float | None = None
    end_point_m: float | None = None
    end_point_pct: float | None = None
    rpe_trans_m: float | None = None
    rpe_rot_deg: float | None = None
    ate_m: float | None = None
    t_err_pct: float | None = None
    r_err_deg_100m: float | None = None
    segments: int | None = None
    wall_s: float | None = None
    gt_distance_m: float | None = None
    error: str = ""


COLUMNS = tuple(f.name for f in fields(LeaderRow))


def row_from_result(name: str, status: str, report: dict | None, error: str = "") -> LeaderRow:
    """The row of one sequence from its ``report.json`` content (None when it failed early)."""
    if not report:
        return LeaderRow(name, status, error=error)
    g = report.get("gt") or {}
    return LeaderRow(
        sequence=name, status=status, frames=report.get("frames"),
        distance_m=g.get("gt_distance_m", report.get("distance_m")), fps=report.get("fps"),
        end_point_m=g.get("end_point_error_m"), end_point_pct=g.get("end_point_error_pct"),
        rpe_trans_m=g.get("rpe_trans_rmse_m"), rpe_rot_deg=g.get("rpe_rot_rmse_deg"),
        ate_m=g.get("ate_rmse_m"), t_err_pct=g.get("kitti_t_err_pct"),
        r_err_deg_100m=g.get("kitti_r_err_deg_per_100m"),
        segments=g.get("kitti_segments") if g else None, wall_s=report.get("wall_s"),
        gt_distance_m=g.get("gt_distance_m"), error=error)


def _ok(v) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


def average(rows: list[LeaderRow]) -> LeaderRow:
    """The dataset row (module docstring: weighted as the KITTI devkit weighs)."""
    good = [r for r in rows if r.status != "failed" and r.frames]
    frames = sum(r.frames for r in good)
    dist = sum(r.distance_m for r in good if _ok(r.distance_m))
    wall = sum(r.wall_s for r in good if _ok(r.wall_s))
    gt = [r for r in good if _ok(r.end_point_m) and _ok(r.gt_distance_m) and r.gt_distance_m > 0]
    ep_m = sum(r.end_point_m for r in gt) if gt else None
    gd = sum(r.gt_distance_m for r in gt)
    ep_pct = 100.0 * ep_m / gd if gt else None

    def pooled_rmse(attr: str, n_of) -> float | None:
        rs = [r for r in good if _ok(getattr(r, attr))]
        n = sum(n_of(r) for r in rs)
        if not rs or n <= 0:
            return None
        return math.sqrt(sum(n_of(r) * getattr(r, attr) ** 2 for r in rs) / n)

    seg = [r for r in good if r.segments and _ok(r.t_err_pct) and _ok(r.r_err_deg_100m)]
    n_seg = sum(r.segments for r in seg)
    t_err = sum(r.segments * r.t_err_pct for r in seg) / n_seg if n_seg else None
    r_err = sum(r.segments * r.r_err_deg_100m for r in seg) / n_seg if n_seg else None
    n_failed = len(rows) - len(good)
    note = (f"{len(good)} of {len(rows)} sequences; {len(gt)} with ground truth; {n_seg} "
            f"devkit segments" + (f"; {n_failed} failed" if n_failed else ""))
    return LeaderRow(
        sequence="average", status="", frames=frames, distance_m=dist,
        fps=frames / wall if wall > 0 else None, end_point_m=ep_m, end_point_pct=ep_pct,
        rpe_trans_m=pooled_rmse("rpe_trans_m", lambda r: r.frames - 1),
        rpe_rot_deg=pooled_rmse("rpe_rot_deg", lambda r: r.frames - 1),
        ate_m=pooled_rmse("ate_m", lambda r: r.frames), t_err_pct=t_err, r_err_deg_100m=r_err,
        segments=n_seg, wall_s=wall, gt_distance_m=gd if gt else None, error=note)


def _cell(v, fmt: str) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return format(v, fmt)
    return str(v)


def csv_text(rows: list[LeaderRow], avg: LeaderRow) -> str:
    """leaderboard.csv: :data:`COLUMNS`, the sequences then the ``average`` row; full
    precision (repr of the floats), empty = undefined."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in [*rows, avg]:
        w.writerow({k: ("" if v is None else repr(v) if isinstance(v, float) else v)
                    for k, v in asdict(r).items()})
    return buf.getvalue()


#: (header, attribute, format) of the printed and Markdown tables
TABLE = (("sequence", "sequence", ""), ("status", "status", ""), ("frames", "frames", ""),
         ("distance m", "distance_m", ".1f"), ("fps", "fps", ".2f"),
         ("end point m", "end_point_m", ".3f"), ("end point %", "end_point_pct", ".3f"),
         ("RPE trans m", "rpe_trans_m", ".4f"), ("RPE rot deg", "rpe_rot_deg", ".4f"),
         ("ATE m", "ate_m", ".3f"), ("t_err %", "t_err_pct", ".3f"),
         ("r_err deg/100m", "r_err_deg_100m", ".4f"), ("segments", "segments", ""))


def table_cells(r: LeaderRow) -> list[str]:
    """The printed cells of a row (:data:`TABLE`); undefined figures are ``-``."""
    return [_cell(getattr(r, a), f) or "-" for _, a, f in TABLE]


def markdown_text(rows: list[LeaderRow], avg: LeaderRow, title: str = "") -> str:
    """leaderboard.md: the table, the average in bold, then each failed sequence's error."""
    lines = [f"# {title or 'emse3 batch leaderboard'}", ""]
    lines.append("| " + " | ".join(h for h, _, _ in TABLE) + " |")
    lines.append("|" + "---|" * len(TABLE))
    for r in rows:
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in table_cells(r)) + " |")
    lines.append("| " + " | ".join(f"**{c}**" if c != "-" else c for c in table_cells(avg))
                 + " |")
    lines += ["", f"Average: {avg.error}. t_err and r_err pool every devkit segment of every "
              "sequence (the devkit's weighting); end point % = summed end-point errors over "
              "summed ground-truth paths; RPE and ATE pooled RMSE; fps = all frames over all "
              "run wall time. Distance: the ground truth's path, else the estimate's."]
    failed = [r for r in rows if r.status == "failed"]
    if failed:
        lines += ["", "## Failed", ""] + [f"- `{r.sequence}`: {r.error}" for r in failed]
    return "\n".join(lines) + "\n"
