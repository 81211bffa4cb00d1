"""``emse3 compare``: EM-SE(3) against RANSAC and the OpenCV peer on one real stereo sequence,
or synth sweeps overlaid (:mod:`emse3_cli.compare_synth`).

One pass over the frames (:func:`emse3_cli.commands.run.execute_runs`): each frame is loaded,
matched and triangulated once with the first selector's disparity-offset estimate, the
hypothesis-based selectors receive the same hypotheses (drawn once), and every selector keeps
its own prior, estimate and chained trajectory (so, with the offset fixed, each equals
``emse3 run --selector`` with the same config). Each selector gets a complete run
folder ``DIR/<selector>/``; the comparison is ``DIR/compare.csv``, ``DIR/compare.json``,
``DIR/compare_top.png`` and the paper's figures and tables
(:func:`emse3_cli.compare_report.write_compare_report`), the so(3) frame captured in the same
pass (:class:`emse3_cli.comparison.So3Capture`). A selector's ``fps`` counts the wait for the
shared front end plus its own stages; with the front end prefetched in a thread that wait is
mostly hidden behind the other selectors, so it overstates what the selector reaches alone
(timing.png estimates that). Logs and progress on stderr, the tables on stdout.
"""
from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .. import __version__
from ..errors import UserError, shown
from .run import (ALLOW_BRIDGED_OPTION, CALIB_OPTION, GT_OPTION, OVERWRITE_OPTION,
                  cli_names, print_sequence_notes, sequence_inputs, source_dict, source_options,
                  effective_config_path, enforce_bridged_share, execute_runs, load_run_config,
                  resume_alone)

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console
    from rich.table import Table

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
    ("median_ms_per_frame", "median ms", ".1f", "min"),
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
    from ..select import RUN_SELECTORS
    known = list(RUN_SELECTORS)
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


#: every file of a comparison folder besides the run folders (the up-front name check)
COMPARE_FILES = ("compare.csv", "compare.json", "compare_top.png")


def so3_selector(selectors: list[str]) -> str | None:
    """Whose hypotheses the so(3) figure shows: em (its own EM), else the first other
    hypothesis-based selector (EM-SE(3) is run on its hypotheses at that frame); None for pnp."""
    if "em" in selectors:
        return "em"
    return next((s for s in selectors if s != "pnp"), None)


def execute_compare(sequence: str, selectors: list[str], calib: str | None,
                    config_path: str | None, gt: str | None, out: str | None, fast: bool,
                    err: Console, overwrite: bool = False, od=None,
                    frame: int | None = None, source: dict | None = None) -> dict:
    """Run every selector into ``out/<selector>/`` and write the comparison; returns it as a dict.

    ``out`` is checked before any run (:func:`emse3_cli.io.output.prepare_output_dir`, command
    "compare"); ``overwrite`` replaces an earlier comparison's files there (and, through each
    run, the files of its run folders), never other files. ``od``: an OutputDir the caller
    prepared already (``emse3 demo``, whose sequence lives in its own output folder).
    ``frame``: the frame of so3_ellipsoid.png (default: the largest estimated rotation).
    ``source``: the bag or video options of :func:`emse3_cli.io.sequences.open_sequence`.
    The figures and tables are :func:`emse3_cli.compare_report.write_compare_report`'s.

    Returns
    -------
    dict   ``sequence``, ``out``, ``has_gt``, ``columns`` and ``rows`` (one dict per selector,
        keys ``columns`` + ``run_dir``; undefined figures None) and ``reports`` (each run's
        report dict). Raises UserError for user mistakes.
    """
    from ..io.output import prepare_output_dir
    from ..io.open import open_sequence
    from ..compare.tables import So3Capture
    from ..compare.report import REPORT_FILES
    from ..io.checkpoint import CHECKPOINT_NAME
    load_run_config(config_path, None, fast)        # a bad --config fails before any run
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt, **(source or {}))
    if frame is not None and not 1 <= frame < len(seq):
        raise UserError(f"--frame {frame}: give a frame in 1..{len(seq) - 1} (the sequence has "
                        f"{len(seq)} frames; frame 0 has no motion)")
    outdir = Path(out) if out is not None else Path("emse3_compare") / seq.name
    inputs = sequence_inputs(seq, sequence, calib, effective_config_path(config_path, fast))
    if od is None:
        od = prepare_output_dir(outdir, "compare", inputs, overwrite,
                                writes=(*COMPARE_FILES, *REPORT_FILES, CHECKPOINT_NAME,
                                        *selectors))
    else:
        outdir = od.path
    err.print(f"emse3 {__version__} compare: {shown(seq.name)} ({seq.layout}, {len(seq)} frames), "
              f"selectors {', '.join(selectors)} -> {shown(outdir)}", markup=False, highlight=False)
    if seq.layout in ("rosbag1", "rosbag2", "video"):
        print_sequence_notes(seq, err)
    cfgs = [load_run_config(config_path, sel, fast) for sel in selectors]
    from ..io.results import ResultWriter
    run_ods = [prepare_output_dir(od.subdir(sel), "run", inputs, overwrite,
                                  writes=ResultWriter.FILES) for sel in selectors]
    cap_sel = so3_selector(selectors)
    capture = None if cap_sel is None else So3Capture(
        selectors.index(cap_sel), cap_sel, cfgs[selectors.index(cap_sel)].select, frame)
    from .run import launch_record
    launch = launch_record(od.command, seq, sequence, calib, gt, cfgs)   # compare or demo
    launch.update(selectors=list(selectors), fast=fast, config=config_path, so3_capture=capture)
    return _pass_and_report(seq, od, run_ods, cfgs, selectors, launch, err)


def _pass_and_report(seq, od, run_ods, cfgs, selectors, launch: dict, err: Console,
                     resume=None) -> dict:
    """The shared pass (checkpointed into ``od``; ``resume``: continue one) and the comparison's
    files; see :func:`execute_compare`."""
    from ..compare.tables import csv_value
    from ..io.output import atomic_open, atomic_write_text
    from ..io.results import json_clean
    from ..plots.compare import compare_top_view
    from ..compare.report import write_compare_report
    from ..io.run_folder import read_run_folder
    outdir = od.path
    has_gt = seq.gt_poses is not None
    capture = launch.get("so3_capture")
    fast, config_path = launch.get("fast", False), launch.get("config")
    t_pass = time.perf_counter()
    reports = execute_runs(seq, cfgs, run_ods, err, on_estimate=capture, checkpoint_dir=od,
                           launch=launch, resume=resume, shared_offset=True,
                           resume_hint=f"emse3 {od.command} --resume {shown(outdir)}")
    pass_wall_s = time.perf_counter() - t_pass
    runs = {sel: read_run_folder(outdir / sel) for sel in selectors}   # read once, used twice
    rows = [_row(rep, has_gt) for rep in reports]
    trajectories = {sel: runs[sel].poses for sel in selectors}
    columns = list(BASE_COLUMNS) + (list(GT_COLUMNS) if has_gt else []) + ["run_dir"]
    with atomic_open(od.file("compare.csv"), newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([csv_value(r[c]) for c in columns])
    result = {"emse3_version": __version__,
              "sequence": {"name": seq.name, "layout": seq.layout, "root": str(seq.root),
                           "gt_source": seq.gt_source},
              "out": str(outdir), "has_gt": has_gt, "fast": fast, "config": config_path,
              "columns": columns, "rows": rows}
    atomic_write_text(od.file("compare.json"), json.dumps(json_clean(result), indent=2) + "\n")
    result["reports"] = reports           # each run's report (not in compare.json)
    compare_top_view(trajectories, od.file("compare_top.png"), gt=seq.gt_poses,
                     title=f"{shown(seq.name)}: emse3 compare ({rows[0]['detector']})")
    result["report"] = write_compare_report(
        od, runs, seq.gt_poses, shown(seq.name), rows[0]["detector"],
        so3=None if capture is None else capture.data, pass_wall_s=pass_wall_s)
    result["pass_wall_s"] = pass_wall_s
    for r, srow in zip(rows, result["report"]["summary"]):   # for the printed table
        r["median_ms_per_frame"] = srow["median_ms_per_frame"]
    return result


def resume_compare(out: str, err: Console, command: str = "compare") -> dict | None:
    """``emse3 compare --resume OUT`` (and ``emse3 demo --resume OUT``, ``command`` "demo"):
    continue an interrupted comparison from its checkpoint (every selector, and the so(3)
    capture, as they stood), then write its figures and tables. Returns the result, or None
    when it is complete already."""
    from ..io.checkpoint import CHECKPOINT_NAME, load_checkpoint
    from ..io.output import reopen_output_dir
    from .run import reopen_sequence
    od = reopen_output_dir(out, command)
    folder = od.path
    if not (folder / CHECKPOINT_NAME).exists() and (folder / "compare.json").exists():
        err.print(f"{shown(folder)}: the comparison is complete; nothing to resume",
                  markup=False, highlight=False)
        return None
    launch, state = load_checkpoint(folder / CHECKPOINT_NAME, command)
    seq, cfgs = reopen_sequence(launch, folder)
    selectors = list(launch["selectors"])
    run_ods = [reopen_output_dir(folder / sel, "run") for sel in selectors]
    err.print(f"emse3 {__version__} compare --resume: {shown(seq.name)} from frame "
              f"{state.next_frame} of {len(seq)}, selectors {', '.join(selectors)} -> "
              f"{shown(folder)}", markup=False, highlight=False)
    return _pass_and_report(seq, od, run_ods, cfgs, selectors, launch, err, resume=state)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def compare_table(result: dict) -> Table:
    """The rich table of a comparison; the best value of each scored column in bold green with a *
    (none when all selectors tie)."""
    from rich.table import Table
    rows = result["rows"]
    cols = [c for c in _TABLE if rows and c[0] in rows[0]]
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


def table_std_table(result: dict) -> Table | None:
    """The rich table of Table I per label (table_std.md has it per segment too)."""
    from rich.table import Table
    rep = result.get("report") or {}
    rows = rep.get("table_std_labels") or []
    if not rows:
        return None
    t = Table(title=f"Table I: σ of {rep['table_std_source']}'s motion covariance per label "
                    f"({shown(result['sequence']['name'])})",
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


def _is_synth_folder(p: Path) -> bool:
    from ..io.output import read_manifest
    m = read_manifest(p) if p.is_dir() else None
    return m is not None and m.get("command") == "synth"


@click.command("compare")
@click.argument("sources", nargs=-1, type=click.Path())
@click.option("--selectors", default=None,
              help="Comma-separated motion selectors to compare: em-refine, em, ransac, "
                   "ransac-refine, pnp (OpenCV solvePnPRansac on the same matches) "
                   f"[default: {','.join(DEFAULT_SELECTORS)}].")
@CALIB_OPTION
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="Run configuration YAML shared by every selector (keys of configs/run.yaml; "
                   "its selector key is overridden by each of --selectors).")
@GT_OPTION
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Output folder (created; default emse3_compare/<sequence name>): one run "
                   "folder per selector plus the figures and tables (README.md there lists "
                   "them).")
@click.option("--fast", is_flag=True, default=False,
              help="Fast feature mode for every selector: tracked corners (KLT) instead of SIFT "
                   "(configs/run_fast.yaml unless --config is given).")
@click.option("--frame", type=int, default=None,
              help="Frame of so3_ellipsoid.png (the paper's Fig. 5) [default: the frame with "
                   "the largest estimated rotation].")
@OVERWRITE_OPTION
@click.option("--resume", "resume", type=click.Path(file_okay=False), default=None,
              metavar="OUT", help="Continue the interrupted comparison in folder OUT from its "
              "last checkpoint (give no SOURCES or other options).")
@ALLOW_BRIDGED_OPTION
@source_options
def compare_cmd(sources: tuple, selectors: str | None, calib, config_path, gt, out, fast: bool,
                frame, overwrite: bool, resume: str | None, allow_bridged: bool,
                **source) -> None:
    """Compare EM-SE(3), RANSAC and OpenCV's PnP on one stereo sequence, or overlay synth sweeps.

    SOURCES is one stereo sequence (a folder, a ROS bag or a stereo video, as `emse3 run` reads
    them): one pass over the frames (features and matches once,
    every selector on the same matches) into OUT/<selector>/ (each a complete run folder, as
    `emse3 run` writes it), then the paper's figures and tables in OUT: summary.csv/.md,
    table_std.csv/.md (Table I), trajectories.png (Fig. 4), errors_per_frame.png,
    covariance_vs_error.png (both with ground truth), timing.png, so3_ellipsoid.png (Fig. 5),
    compare.csv/.json. The tables are printed on stdout.

    Or SOURCES are one or more folders written by `emse3 synth`: their sweeps overlaid in the
    paper's Fig. 2 and Fig. 3 with failure-rate and NEES panels (PNG and PDF) and a Markdown
    table in OUT.
    """
    from rich.console import Console
    err = Console(stderr=True)
    out_console = Console()
    if not out_console.is_terminal:
        out_console = Console(width=160)
    if resume is not None:
        resume_alone("a comparison", SOURCES=sources, selectors=selectors, calib=calib,
                     config=config_path, gt=gt, out=out, frame=frame, fast=fast,
                     overwrite=overwrite, **cli_names(source))
        result = resume_compare(resume, err)
        if result is not None:
            print_compare(result, out_console, err)
            enforce_bridged_share(result["reports"], allow_bridged)
        return
    if not sources:
        raise click.UsageError("give a SEQUENCE folder, emse3 synth folders, or --resume OUT")
    paths = [Path(p) for p in sources]
    synth = [_is_synth_folder(p) for p in paths]
    if any(synth):
        if not all(synth):
            bad = next(p for p, s in zip(paths, synth) if not s)
            raise UserError(f"{shown(bad)}: not an emse3 synth folder (compare takes either "
                            "synth folders or one sequence folder, not both)")
        given = [n for n, v in (("--selectors", selectors), ("--calib", calib),
                                ("--config", config_path), ("--gt", gt), ("--frame", frame))
                 if v is not None] + (["--fast"] if fast else []) + [
                     "--" + k.replace("_", "-") for k in cli_names(source_dict(**source))]
        if given:
            raise UserError(f"{given[0]}: applies to a sequence, not to synth folders (drop it)")
        from ..compare.synth import execute_compare_synth
        res = execute_compare_synth(paths, out, overwrite, err)
        out_console.print(res["table"])
        err.print(f"wrote {res['out']}", markup=False, highlight=False)
        return
    if len(paths) > 1:
        raise UserError(f"{shown(paths[1])}: compare takes one sequence folder (several folders "
                        "only when all were written by emse3 synth)")
    names = parse_selectors(selectors if selectors is not None else ",".join(DEFAULT_SELECTORS))
    result = execute_compare(str(paths[0]), names, calib, config_path, gt, out, fast, err,
                             overwrite, frame=frame, source=source_dict(**source))
    print_compare(result, out_console, err)
    enforce_bridged_share(result["reports"], allow_bridged)


def print_compare(result: dict, out_console: Console, err: Console) -> None:
    """The comparison's tables on stdout, its notes and folder on stderr."""
    out_console.print(compare_table(result))
    t1 = table_std_table(result)
    if t1 is not None:
        out_console.print(t1)
    for n in result["report"]["notes"]:
        err.print(f"note: {n}", markup=False, highlight=False)
    err.print(f"wrote {result['out']}", markup=False, highlight=False)
