"""``emse3 compare``: EM-SE(3) against RANSAC and the OpenCV peer on one real stereo sequence
(:func:`emse3_cli.jobs.compare.execute_compare`), or synth sweeps overlaid
(:func:`emse3_cli.jobs.sweep.compare_sweeps`). Logs and progress on stderr, the tables on
stdout.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..errors import UserError, shown
from ..jobs.compare import (DEFAULT_SELECTORS, CompareOutcome, execute_compare,
                            parse_selectors, resume_compare)
from ..jobs.run import check_bridged_share
from ..jobs.sweep import compare_sweeps, is_synth_folder
from .console import RichReporter, stdout_console
from .options import (ALLOW_BRIDGED_OPTION, CALIB_OPTION, GT_OPTION, OVERWRITE_OPTION,
                      THREADS_OPTION, WINDOW_OPTION, cli_names, resume_alone, source_dict,
                      source_options)
from .tables import compare_table, sweeps_table, table_std_table

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console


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
@WINDOW_OPTION
@OVERWRITE_OPTION
@click.option("--resume", "resume", type=click.Path(file_okay=False), default=None,
              metavar="OUT", help="Continue the interrupted comparison in folder OUT from its "
              "last checkpoint (give no SOURCES or other options).")
@ALLOW_BRIDGED_OPTION
@source_options
@THREADS_OPTION
def compare_cmd(sources: tuple, selectors: str | None, calib, config_path, gt, out, fast: bool,
                frame, window: int | None, overwrite: bool, resume: str | None,
                allow_bridged: bool, threads: int | None, **source) -> None:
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
    rp = RichReporter()
    if resume is not None:
        resume_alone("a comparison", SOURCES=sources, selectors=selectors, calib=calib,
                     config=config_path, gt=gt, out=out, frame=frame, fast=fast,
                     window=window, overwrite=overwrite, **cli_names(source))
        result = resume_compare(resume, reporter=rp, threads=threads)   # results equal
        if result is not None:
            print_compare(result, rp.console)
            check_bridged_share(result.reports, allow_bridged)
        return
    if not sources:
        raise click.UsageError("give a SEQUENCE folder, emse3 synth folders, or --resume OUT")
    paths = [Path(p) for p in sources]
    if any(is_synth_folder(p) for p in paths):
        given = [n for n, v in (("--selectors", selectors), ("--calib", calib),
                                ("--config", config_path), ("--gt", gt), ("--frame", frame),
                                ("--threads", threads), ("--window", window))
                 if v is not None] + (["--fast"] if fast else []) + [
                     "--" + k.replace("_", "-") for k in cli_names(source_dict(**source))]
        res = compare_sweeps(paths, out, overwrite, rp, sequence_options=given)
        stdout_console(160).print(sweeps_table(res))
        rp.line(f"wrote {res.out}")
        return
    if len(paths) > 1:
        raise UserError(f"{shown(paths[1])}: compare takes one sequence folder (several folders "
                        "only when all were written by emse3 synth)")
    names = parse_selectors(selectors if selectors is not None else ",".join(DEFAULT_SELECTORS))
    result = execute_compare(str(paths[0]), names, calib=calib, config_path=config_path, gt=gt,
                             out=out, fast=fast, overwrite=overwrite, frame=frame,
                             source=source_dict(**source), threads=threads, reporter=rp, window=window)
    print_compare(result, rp.console)
    check_bridged_share(result.reports, allow_bridged)


def print_compare(result: CompareOutcome, err: Console) -> None:
    """The comparison's tables on stdout, its notes and folder on stderr."""
    out_console = stdout_console(160)
    out_console.print(compare_table(result))
    t1 = table_std_table(result)
    if t1 is not None:
        out_console.print(t1)
    for n in result.report["notes"]:
        err.print(f"note: {n}", markup=False, highlight=False)
    err.print(f"wrote {result.out}", markup=False, highlight=False)
