"""The tables the commands print on stdout (rich), each from a job's outcome."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

from ..errors import shown

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.table import Table


def run_table(rep: dict) -> Table:
    """A run's figures (report.json's)."""
    from rich.table import Table
    t = Table(title=f"emse3 run: {shown(rep.get('sequence', {}).get('name', ''))} "
                    f"({rep['selector']}, {rep['detector']})")
    t.add_column("figure")
    t.add_column("value", justify="right")

    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    t.add_row("frames (bridged)", f"{rep['frames']} ({rep['bridged_frames']})")
    t.add_row("distance travelled (est.)", f"{rep['distance_m']:.3f} m")
    t.add_row("loop closure error", f"{rep['loop_closure_error_m']:.3f} m "
                                    f"({f(rep['loop_closure_error_pct'], '.2f')} %)")
    t.add_row("speed", f"{rep['fps']:.2f} frames/s")
    r = rep.get("rectification") or {}
    if r.get("vertical_disparity_px") is not None:
        t.add_row("vertical disparity y_l - y_r", f"{r['vertical_disparity_px']:+.2f} px "
                  f"(spread {r['vertical_disparity_spread_px']:.2f} px)")
    if r.get("epipolar_rejected_share") is not None:
        t.add_row("quads off their row (dropped)", f"{100 * r['epipolar_rejected_share']:.1f} %")
    g = rep.get("gt")
    if g:
        t.add_section()
        t.add_row("end-point error", f"{g['end_point_error_m']:.3f} m "
                                     f"({f(g['end_point_error_pct'], '.3f')} %)")
        t.add_row("RPE trans / rot RMSE", f"{f(g['rpe_trans_rmse_m'], '.4f')} m / "
                                          f"{f(g['rpe_rot_rmse_deg'], '.4f')} deg")
        t.add_row("ATE RMSE (no alignment)", f"{g['ate_rmse_m']:.3f} m")
        t.add_row("KITTI t_err / r_err", f"{f(g['kitti_t_err_pct'], '.3f')} % / "
                                         f"{f(g['kitti_r_err_deg_per_100m'], '.4f')} deg/100m")
    return t


#: table columns: (key, header, format, better: "min" | "max" | None)
_TABLE = (
    ("frames", "frames", "d", None),
    ("bridged_frames", "bridged", "d", "min"),
    ("fallback_frames", "fallback", "d", "min"),
    ("distance_m", "dist m", ".2f", None),
    ("loop_closure_error_pct", "loop %", ".2f", None),
    ("fps", "fps", ".2f", "max"),
    ("median_ms_per_frame", "median ms", ".1f", "min"),
    ("end_point_error_m", "end pt m", ".3f", "min"),
    ("end_point_error_pct", "end pt %", ".3f", "min"),
    ("rpe_trans_rmse_m", "RPE t m", ".4f", "min"),
    ("rpe_rot_rmse_deg", "RPE r deg", ".4f", "min"),
    ("ate_rmse_m", "ATE m", ".3f", "min"),
    ("kitti_t_err_pct", "KITTI t %", ".3f", "min"),
    ("kitti_r_err_deg_per_100m", "KITTI r deg/100m", ".4f", "min"),
)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def compare_table(result) -> Table:
    """The rich table of a comparison; the best value of each scored column in bold green with a *
    (none when all selectors tie)."""
    from rich.table import Table
    rows = result.rows
    cols = [c for c in _TABLE if rows and c[0] in rows[0]]
    name = shown(result.sequence["name"])
    t = Table(title=f"emse3 compare: {name} ({rows[0]['detector'] if rows else ''})",
              caption="* best value of the column (bold green)")
    t.add_column("selector")
    for _, head, _, _ in cols:
        t.add_column(head, justify="right")
    best = {}
    for key, _, _, better in cols:
        vals = [r[key] for r in rows if _finite(r[key])]
        if better and len(rows) > 1 and vals and min(vals) != max(vals):   # ties: no winner
            best[key] = min(vals) if better == "min" else max(vals)
    for r in rows:
        cells = [r["selector"]]
        for key, _, fmt, _ in cols:
            v = r[key]
            s = "n/a" if not _finite(v) else format(v, fmt)
            if key in best and _finite(v) and v == best[key]:
                s = f"[bold green]{s}*[/]"
            cells.append(s)
        t.add_row(*cells)
    return t


def table_std_table(result) -> Table | None:
    """The rich table of Table I per label (table_std.md has it per segment too)."""
    from rich.table import Table
    rep = result.report or {}
    rows = rep.get("table_std_labels") or []
    if not rows:
        return None
    t = Table(title=f"Table I: σ of {rep['table_std_source']}'s motion covariance per label "
                    f"({shown(result.sequence['name'])})",
              caption="pitch, heading, roll: about the camera's x, y, z; per segment in "
                      "table_std.md (with the labelling rule)")
    heads = (("label", None), ("frames", "d"), ("pitch deg", ".4f"), ("heading deg", ".4f"),
             ("roll deg", ".4f"), ("X mm", ".2f"), ("Y mm", ".2f"), ("Z mm", ".2f"))
    for h, _ in heads:
        t.add_column(h, justify="left" if h == "label" else "right")
    keys = ("label", "frames", "pitch_deg", "heading_deg", "roll_deg", "x_mm", "y_mm", "z_mm")
    for r in rows:
        t.add_row(*["n/a" if r[k] is None else (r[k] if f is None else format(r[k], f))
                    for k, (_, f) in zip(keys, heads)])
    return t


def loop_table(result) -> Table:
    """The paper's metric per selector: loop closure (m, %), and the ground-truth figures."""
    from rich.table import Table
    t = Table(title=f"emse3 demo: {result.sequence['name']} (rendered loop, exact ground "
                    "truth)", caption="loop closure: distance between the first and last "
                                      "estimated position, % of the estimated distance")
    for head in ("selector", "loop closure m", "loop closure %", "end point %", "RPE t m",
                 "RPE r deg", "ATE m", "KITTI t %", "KITTI r deg/100m", "fps"):
        t.add_column(head, justify="left" if head == "selector" else "right")

    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    for r in result.rows:
        t.add_row(r["selector"], f(r["loop_closure_error_m"], ".3f"),
                  f(r["loop_closure_error_pct"], ".3f"), f(r.get("end_point_error_pct"), ".3f"),
                  f(r.get("rpe_trans_rmse_m"), ".4f"), f(r.get("rpe_rot_rmse_deg"), ".4f"),
                  f(r.get("ate_rmse_m"), ".3f"), f(r.get("kitti_t_err_pct"), ".3f"),
                  f(r.get("kitti_r_err_deg_per_100m"), ".4f"), f(r["fps"], ".2f"))
    return t


def synth_table(summary: Sequence[dict], default: str) -> Table:
    """A sweep's summary.csv, the default selector starred."""
    from rich.table import Table
    t = Table(title="emse3 synth: mean over trials (eq. 21, 22)", show_lines=False)
    for col, just in (("selector", "left"), ("outliers %", "right"), ("trans %", "right"),
                      ("rot %", "right"), ("trans med %", "right"), ("rot med %", "right"),
                      ("fail %", "right"), ("NEES mean", "right"), ("NEES<95", "right"),
                      ("ms med", "right")):
        t.add_column(col, justify=just)
    prev = None
    for r in summary:
        if prev is not None and r["selector"] != prev:
            t.add_section()
        prev = r["selector"]
        name = f"{r['selector']}*" if r["selector"] == default else r["selector"]
        t.add_row(name, f"{100 * r['outlier_ratio']:.0f}", f"{r['trans_err_mean_pct']:.3g}",
                  f"{r['rot_err_mean_pct']:.3g}", f"{r['trans_err_median_pct']:.3g}",
                  f"{r['rot_err_median_pct']:.3g}", f"{100 * r['failure_rate']:.1f}",
                  f"{r['nees_mean']:.3g}", f"{r['nees_frac_below_95']:.2f}",
                  f"{r['time_ms_median']:.2f}")
    t.caption = f"* default selector ({default})"
    return t


def batch_table(rows, avg) -> Table:
    """The leaderboard: a row per sequence (failed ones red), the average in bold."""
    from rich.table import Table

    from ..metrics.leaderboard import TABLE, table_cells
    t = Table(title="emse3 batch leaderboard")
    for h, _, f in TABLE:
        t.add_column(h, justify="left" if not f and h in ("sequence", "status") else "right")
    for r in rows:
        t.add_row(*table_cells(r), style="red" if r.status == "failed" else None)
    t.add_section()
    t.add_row(*table_cells(avg), style="bold")
    t.caption = f"average: {avg.error} (devkit-weighted; leaderboard.md says how)"
    return t


def sweeps_table(res) -> Table:
    """The overlaid synth sweeps (:class:`emse3_cli.jobs.sweep.SweepsCompared`), a section per
    sweep and selector; the first two columns (sweep, selector) left-aligned."""
    from rich.table import Table
    t = Table(title=res.title)
    for i, c in enumerate(res.columns):
        t.add_column(c, justify="left" if i < 2 else "right")
    prev = None
    for key, cells in res.cells:
        if prev is not None and key != prev:
            t.add_section()
        prev = key
        t.add_row(*cells)
    return t
