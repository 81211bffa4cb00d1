"""The compare job: several selectors on one real stereo sequence in one pass (``emse3 compare``,
``emse3 demo``).

One pass over the frames (:func:`emse3_cli.jobs.run.execute_runs`): each frame is loaded,
matched and triangulated once with the first selector's disparity-offset estimate, the
hypothesis-based selectors receive the same hypotheses (drawn once), and every selector keeps
its own prior, estimate and chained trajectory (so, with the offset fixed, each equals
``emse3 run --selector`` with the same config). Each selector gets a complete run
folder ``DIR/<selector>/``; the comparison is ``DIR/compare.csv``, ``DIR/compare.json``,
``DIR/compare_top.png`` and the paper's figures and tables
(:func:`emse3_cli.compare.report.write_compare_report`), the so(3) frame captured in the same
pass (:class:`emse3_cli.compare.tables.So3Capture`). A selector's ``fps`` counts the wait for the
shared front end plus its own stages; with the front end prefetched in a thread that wait is
mostly hidden behind the other selectors, so it overstates what the selector reaches alone
(timing.png estimates that). Synth sweeps are compared by :func:`emse3_cli.jobs.sweep.compare_sweeps`.
"""
from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import UserError, shown
from .progress import SILENT, Reporter
from .resume import launch_record, reopen_sequence
from .run import execute_runs, report_sequence_notes, sequence_inputs

__all__ = ["CompareOutcome", "execute_compare", "resume_compare", "parse_selectors",
           "so3_selector", "DEFAULT_SELECTORS", "BASE_COLUMNS", "GT_COLUMNS", "COMPARE_FILES"]

DEFAULT_SELECTORS = ("em-refine", "em", "ransac", "ransac-refine", "pnp")

#: compare.csv / compare.json columns without ground truth, in order.
BASE_COLUMNS = ("selector", "detector", "frames", "bridged_frames", "fallback_frames",
                "distance_m", "loop_closure_error_m", "loop_closure_error_pct", "fps", "wall_s")
#: columns added when the sequence has ground truth (values from each run's report.json "gt").
GT_COLUMNS = ("end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m", "rpe_rot_rmse_deg",
              "ate_rmse_m", "ate_aligned_rmse_m", "kitti_t_err_pct", "kitti_r_err_deg_per_100m")


@dataclass(frozen=True, eq=False)
class CompareOutcome:
    """A comparison folder the job has written (every run folder, compare.csv / .json,
    compare_top.png, the paper's figures and tables): nothing is left to write.

    Attributes
    ----------
    out : Path   the folder
    sequence : dict   ``name``, ``layout``, ``root``, ``gt_source``
    has_gt : bool   the sequence has ground truth (the GT columns are there)
    columns : tuple of str   compare.csv's columns
    rows : tuple of dict   one per selector: ``columns`` (undefined figures None) plus
        ``median_ms_per_frame`` (from the report's summary, for a printed table)
    runs : tuple of RunOutcome   each selector's run folder
    report : dict   :func:`emse3_cli.compare.report.write_compare_report`'s summary and notes
    pass_wall_s : float   wall time of the shared pass, s
    """

    out: Path
    sequence: dict
    has_gt: bool
    columns: tuple
    rows: tuple
    runs: tuple
    report: dict
    pass_wall_s: float

    @property
    def reports(self) -> list[dict]:
        """Each selector's report.json content (with ``out``)."""
        return [r.report for r in self.runs]


def parse_selectors(text: str) -> list[str]:
    """``a,b,c`` -> names, checked against the selectors the registry offers to ``run``, duplicates
    dropped."""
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


def execute_compare(sequence: str, selectors: list[str], *, calib: str | None = None,
                    config_path: str | None = None, gt: str | None = None,
                    out: str | None = None, fast: bool = False, overwrite: bool = False,
                    od=None, frame: int | None = None, source: dict | None = None,
                    threads: int | None = None, reporter: Reporter = SILENT,
                    window: int | None = None) -> CompareOutcome:
    """Run every selector into ``out/<selector>/`` and write the comparison.

    ``out`` is checked before any run (:func:`emse3_cli.io.output.prepare_output_dir`, command
    "compare"); ``overwrite`` replaces an earlier comparison's files there (and, through each
    run, the files of its run folders), never other files. ``od``: an OutputDir the caller
    prepared already (``emse3 demo``, whose sequence lives in its own output folder).
    ``frame``: the frame of so3_ellipsoid.png (default: the largest estimated rotation).
    ``window``: ``--window K`` for every selector (None: as configured).
    ``source``: the bag or video options of :func:`emse3_cli.io.open.open_sequence`.
    ``threads``: the pass's threads (:func:`emse3_cli.jobs.run.execute_runs`; 1: strictly
    single-threaded); None: the process's own.
    The figures and tables are :func:`emse3_cli.compare.report.write_compare_report`'s.

    Returns
    -------
    CompareOutcome   the written folder. Raises UserError for user mistakes.
    """
    from ..io.output import prepare_output_dir
    from ..io.open import open_sequence
    from ..compare.tables import So3Capture
    from ..compare.report import REPORT_FILES
    from ..io.checkpoint import CHECKPOINT_NAME
    from ..pipeline.config import effective_config_path, load_run_config
    load_run_config(config_path, None, fast, window)   # a bad --config fails before any run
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
    reporter.line(f"emse3 {__version__} compare: {shown(seq.name)} ({seq.layout}, {len(seq)} "
                  f"frames), selectors {', '.join(selectors)} -> {shown(outdir)}")
    if seq.layout in ("rosbag1", "rosbag2", "video"):
        report_sequence_notes(seq, reporter)
    cfgs = [load_run_config(config_path, sel, fast, window) for sel in selectors]
    from ..io.results import ResultWriter
    run_ods = [prepare_output_dir(od.subdir(sel), "run", inputs, overwrite,
                                  writes=ResultWriter.FILES) for sel in selectors]
    cap_sel = so3_selector(selectors)
    capture = None if cap_sel is None else So3Capture(
        selectors.index(cap_sel), cap_sel, cfgs[selectors.index(cap_sel)].select, frame)
    launch = launch_record(od.command, seq, sequence, calib, gt, cfgs)   # compare or demo
    launch.update(selectors=list(selectors), fast=fast, config=config_path, so3_capture=capture)
    return _pass_and_report(seq, od, run_ods, cfgs, selectors, launch, reporter,
                            threads=threads)


def _pass_and_report(seq, od, run_ods, cfgs, selectors, launch: dict, reporter: Reporter,
                     resume=None, threads: int | None = None) -> CompareOutcome:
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
    outcomes = execute_runs(seq, cfgs, run_ods, reporter=reporter, on_estimate=capture,
                            checkpoint_dir=od, launch=launch, resume=resume, shared_offset=True,
                            resume_hint=f"emse3 {od.command} --resume {shown(outdir)}",
                            threads=threads)
    reports = [o.report for o in outcomes]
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
    compare_top_view(trajectories, od.file("compare_top.png"), gt=seq.gt_poses,
                     title=f"{shown(seq.name)}: emse3 compare ({rows[0]['detector']})")
    report = write_compare_report(
        od, runs, seq.gt_poses, shown(seq.name), rows[0]["detector"],
        so3=None if capture is None else capture.data, pass_wall_s=pass_wall_s)
    for r, srow in zip(rows, report["summary"]):   # for a printed table
        r["median_ms_per_frame"] = srow["median_ms_per_frame"]
    return CompareOutcome(Path(outdir), result["sequence"], has_gt, tuple(columns), tuple(rows),
                          tuple(outcomes), report, pass_wall_s)


def resume_compare(out: str, command: str = "compare", reporter: Reporter = SILENT,
                   threads: int | None = None) -> CompareOutcome | None:
    """``emse3 compare --resume OUT`` (and ``emse3 demo --resume OUT``, ``command`` "demo"):
    continue an interrupted comparison from its checkpoint (every selector, and the so(3)
    capture, as they stood), then write its figures and tables. Returns the outcome, or None
    when it is complete already. ``threads``: as :func:`execute_compare`'s."""
    from ..io.checkpoint import CHECKPOINT_NAME, load_checkpoint
    from ..io.output import reopen_output_dir
    od = reopen_output_dir(out, command)
    folder = od.path
    if not (folder / CHECKPOINT_NAME).exists() and (folder / "compare.json").exists():
        reporter.line(f"{shown(folder)}: the comparison is complete; nothing to resume")
        return None
    launch, state = load_checkpoint(folder / CHECKPOINT_NAME, command)
    seq, cfgs = reopen_sequence(launch, folder)
    selectors = list(launch["selectors"])
    run_ods = [reopen_output_dir(folder / sel, "run") for sel in selectors]
    reporter.line(f"emse3 {__version__} compare --resume: {shown(seq.name)} from frame "
                  f"{state.next_frame} of {len(seq)}, selectors {', '.join(selectors)} -> "
                  f"{shown(folder)}")
    return _pass_and_report(seq, od, run_ods, cfgs, selectors, launch, reporter, resume=state,
                            threads=threads)
