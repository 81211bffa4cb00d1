"""``emse3 compare``: EM-SE(3) against RANSAC and the OpenCV peer on one real stereo sequence.

One pass over the frames (:func:`emse3_cli.commands.run.execute_runs`): each frame is loaded,
matched and triangulated once, and every selector estimates its own motion from the same quad
matches, with its own prior, random stream, disparity-offset estimate and chained trajectory
(so each equals ``emse3 run --selector`` with the same config). Each selector gets a complete run
folder ``DIR/<selector>/``; the comparison is ``DIR/compare.csv``, ``DIR/compare.json`` and
``DIR/compare_top.png``. A selector's ``fps`` is what it would reach alone: the shared front end's
time plus its own. Logs and progress on stderr, the comparison table on stdout.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from .. import __version__
from ..errors import UserError
from ..io.output import shown
from .run import (ALLOW_BRIDGED_OPTION, CALIB_OPTION, GT_OPTION, OVERWRITE_OPTION,
                  effective_config_path, enforce_bridged_share, execute_runs, load_run_config)

DEFAULT_SELECTORS = ("em-refine", "em", "ransac", "ransac-refine", "pnp")

#: compare.csv / compare.json columns without ground truth, in order.
BASE_COLUMNS = ("selector", "detector", "frames", "bridged_frames", "fallback_frames",
                "distance_m", "loop_closure_error_m", "loop_closure_error_pct", "fps", "wall_s")
#: columns added when the sequence has ground truth (values from each run's report.json "gt").
GT_COLUMNS = ("end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
              "ate_rmse_m", "ate_aligned_rmse_m", "kitti_t_err_pct", "kitti_r_err_deg_per_100m")

#: table columns: (key, header, format, better: "min" | "max" | None)
_TABLE = (
    ("frames", "frames", "d", None),
    ("bridged_frames", "bridged", "d", "min"),
    ("fallback_frames", "fallback", "d", "min"),
    ("distance_m", "dist m", ".2f", None),
    ("loop_closure_error_pct", "loop %", ".2f", None),
    ("fps", "fps", ".2f", "max"),
    ("end_point_error_m", "end pt m", ".3f", "min"),
    ("end_point_error_pct", "end pt %", ".3f", "min"),
    ("rpe_trans_rmse_m", "RPE t m", ".4f", "min"),
    ("rpe_rot_rmse_deg", "RPE r deg", ".4f", "min"),
    ("ate_rmse_m", "ATE m", ".3f", "min"),
    ("kitti_t_err_pct", "KITTI t %", ".3f", "min"),
    ("kitti_r_err_deg_per_100m", "KITTI r deg/100m", ".4f", "min"),
)


def parse_selectors(text: str) -> list[str]:
    """``a,b,c`` -> names, checked against the selector registry (plus ``pnp``), duplicates dropped."""
    from ..select import REGISTRY
    known = list(REGISTRY) + ["pnp"]
    names: list[str] = []
    for s in (p.strip() for p in text.split(",")):
        if s and s not in names:
            names.append(s)
    if not names:
        raise UserError(f"--selectors is empty; give a comma-separated list of: {', '.join(known)}")
    bad = [s for s in names if s not in known]
    if bad:
        raise UserError(f"--selectors: {', '.join(repr(b) for b in bad)} unknown; known: "
                        f"{', '.join(known)}")
    return names


def _row(rep: dict, has_gt: bool) -> dict:
    row = {
        "selector": rep["selector"], "detector": rep["detector"], "frames": rep["frames"],
        "bridged_frames": rep["bridged_frames"], "fallback_frames": len(rep["fallback_frames"]),
        "distance_m": rep["distance_m"], "loop_closure_error_m": rep["loop_closure_error_m"],
        "loop_closure_error_pct": rep["loop_closure_error_pct"], "fps": rep["fps"],
        "wall_s": rep["wall_s"],
    }
    if has_gt:
        g = rep["gt"] or {}
        row.update({k: g.get(k) for k in GT_COLUMNS})
    row["run_dir"] = rep["out"]
    return row


def _csv_value(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(float(v)) if isinstance(v, float) else str(v)   # repr: round-trips exactly


def execute_compare(sequence: str, selectors: list[str], calib: str | None,
                    config_path: str | None, gt: str | None, out: str | None, fast: bool,
                    err: Console, overwrite: bool = False, od=None) -> dict:
    """Run every selector into ``out/<selector>/`` and write the comparison; returns it as a dict.

    ``out`` is checked before any run (:func:`emse3_cli.io.output.prepare_output_dir`, command
    "compare"); ``overwrite`` replaces an earlier comparison's files there (and, through each
    run, the files of its run folders), never other files. ``od``: an OutputDir the caller
    prepared already (``emse3 demo``, whose sequence lives in its own output folder).

    Returns
    -------
    dict   ``sequence``, ``out``, ``has_gt``, ``columns`` and ``rows`` (one dict per selector,
        keys ``columns`` + ``run_dir``; undefined figures None) and ``reports`` (each run's
        report dict). Raises UserError for user mistakes.
    """
    from ..io.output import atomic_open, atomic_write_text, prepare_output_dir
    from ..io.results import json_clean
    from ..io.sequences import open_sequence
    from ..io.trajectory import read_kitti
    from ..plots_compare import compare_top_view
    load_run_config(config_path, None, fast)        # a bad --config fails before any run
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt)
    outdir = Path(out) if out is not None else Path("emse3_compare") / seq.name
    inputs = [sequence, calib, effective_config_path(config_path, fast), seq.gt_source]
    if od is None:
        od = prepare_output_dir(outdir, "compare", inputs, overwrite,
                                writes=("compare.csv", "compare.json", "compare_top.png",
                                        *selectors))
    else:
        outdir = od.path
    has_gt = seq.gt_poses is not None
    err.print(f"emse3 {__version__} compare: {shown(seq.name)} ({seq.layout}, {len(seq)} frames), "
              f"selectors {', '.join(selectors)} -> {shown(outdir)}", markup=False, highlight=False)
    cfgs = [load_run_config(config_path, sel, fast) for sel in selectors]
    from ..io.results import ResultWriter
    run_ods = [prepare_output_dir(od.subdir(sel), "run", inputs, overwrite,
                                  writes=ResultWriter.FILES) for sel in selectors]
    reports = execute_runs(seq, cfgs, run_ods, err)
    rows, trajectories = [], {}
    for sel, rep in zip(selectors, reports):
        rows.append(_row(rep, has_gt))
        trajectories[sel] = read_kitti(outdir / sel / "poses.txt")
    columns = list(BASE_COLUMNS) + (list(GT_COLUMNS) if has_gt else []) + ["run_dir"]
    with atomic_open(od.file("compare.csv"), newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_value(r[c]) for c in columns])
    result = {"emse3_version": __version__,
              "sequence": {"name": seq.name, "layout": seq.layout, "root": str(seq.root),
                           "gt_source": seq.gt_source},
              "out": str(outdir), "has_gt": has_gt, "fast": fast, "config": config_path,
              "columns": columns, "rows": rows}
    atomic_write_text(od.file("compare.json"), json.dumps(json_clean(result), indent=2) + "\n")
    result["reports"] = reports           # each run's report (not in compare.json)
    compare_top_view(trajectories, od.file("compare_top.png"), gt=seq.gt_poses,
                     title=f"{shown(seq.name)}: emse3 compare ({rows[0]['detector']})")
    return result


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def compare_table(result: dict) -> Table:
    """The rich table of a comparison; the best value of each scored column in bold green with a *
    (none when all selectors tie)."""
    rows = result["rows"]
    cols = [c for c in _TABLE if c[0] in result["columns"]]
    name = shown(result["sequence"]["name"])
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


@click.command("compare")
@click.argument("sequence", type=click.Path())
@click.option("--selectors", default=",".join(DEFAULT_SELECTORS), show_default=True,
              help="Comma-separated motion selectors to compare: em-refine, em, ransac, "
                   "ransac-refine, pnp (OpenCV solvePnPRansac on the same matches).")
@CALIB_OPTION
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="Run configuration YAML shared by every selector (keys of configs/run.yaml; "
                   "its selector key is overridden by each of --selectors).")
@GT_OPTION
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Output folder (created; default emse3_compare/<sequence name>): one run "
                   "folder per selector plus compare.csv, compare.json, compare_top.png.")
@click.option("--fast", is_flag=True, default=False,
              help="Fast feature mode for every selector: tracked corners (KLT) instead of SIFT "
                   "(configs/run_fast.yaml unless --config is given).")
@OVERWRITE_OPTION
@ALLOW_BRIDGED_OPTION
def compare_cmd(sequence: str, selectors: str, calib, config_path, gt, out, fast: bool,
                overwrite: bool, allow_bridged: bool) -> None:
    """Compare EM-SE(3), RANSAC and OpenCV's PnP on one stereo SEQUENCE folder.

    One pass over the frames (features and matches once, every selector on the same matches)
    into OUT/<selector>/ (each a complete run folder, as `emse3 run` writes it), then
    writes OUT/compare.csv and OUT/compare.json (one row per selector: frames, bridged and
    fallback frames, distance, loop closure, fps, and with ground truth end-point error, RPE,
    ATE and the KITTI metric) and OUT/compare_top.png (top view, every trajectory and the
    ground truth). The table is printed on stdout, the best value of each column highlighted.
    """
    err = Console(stderr=True)
    names = parse_selectors(selectors)
    result = execute_compare(sequence, names, calib, config_path, gt, out, fast, err, overwrite)
    out_console = Console()
    if not out_console.is_terminal:
        out_console = Console(width=160)
    out_console.print(compare_table(result))
    err.print(f"wrote {result['out']}", markup=False, highlight=False)
    enforce_bridged_share(result["reports"], allow_bridged)
