"""``emse3 run``: a stereo sequence folder, bag or video in, a self-describing result folder out.

Parses, calls one job (:func:`emse3_cli.jobs.run.execute_run`, ``--chunks``
:func:`emse3_cli.jobs.chunked.execute_chunked_run`, ``--resume``
:func:`emse3_cli.jobs.chunked.resume_any_run`) and prints: logs and progress on stderr, the summary
table on stdout.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import click

from ..errors import shown
from ..jobs.run import check_bridged_share, execute_run
from .console import stdout_console
from .options import (ALLOW_BRIDGED_OPTION, CALIB_OPTION, GT_OPTION, OVERWRITE_OPTION,
                      THREADS_OPTION, WINDOW_OPTION, cli_names, dask_options, local_or_remote,
                      resume_alone, source_dict, source_options)
from .tables import run_table

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console


def print_summary(rep: dict, err: Console) -> None:
    """A run's table on stdout, its bridged frames and its folder on stderr."""
    stdout_console(110).print(run_table(rep))
    for b in rep.get("bridged", [])[:10]:
        err.print(f"[yellow]frame {b['frame']} bridged[/]: {b['reason']}")
    err.print(f"wrote {shown(rep['out'])}", markup=False, highlight=False)


@click.command("run")
@click.argument("sequence", type=click.Path(), required=False)
@CALIB_OPTION
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="Run configuration YAML (keys of configs/run.yaml; omitted keys keep the "
                   "defaults, which equal configs/run.yaml).")
@GT_OPTION
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Output folder (created; default emse3_run/<sequence name>).")
@click.option("--selector", default=None,
              help="Motion selector: em-refine (default), em, ransac, ransac-refine, or pnp "
                   "(OpenCV solvePnPRansac on the same matches).")
@click.option("--fast", is_flag=True, default=False,
              help="Fast feature mode: tracked corners (KLT) instead of SIFT (configs/run_fast.yaml unless "
                   "--config is given).")
@WINDOW_OPTION
@OVERWRITE_OPTION
@click.option("--resume", "resume", type=click.Path(file_okay=False), default=None,
              metavar="OUT", help="Continue the interrupted run in folder OUT from its last "
              "checkpoint (give no SEQUENCE or other options): the poses equal an uninterrupted "
              "run's.")
@ALLOW_BRIDGED_OPTION
@source_options
@click.option("--chunks", type=click.IntRange(min=1), default=1, show_default=True,
              help="Split the frames into K ranges overlapping by one frame, run them as "
                   "parallel Dask tasks and chain them into one trajectory (seams in "
                   "report.json; not resumable).")
@dask_options("the chunks (with --chunks)", "With --chunks: worker processes of the local Dask "
              "cluster (default K, at most the cores; 0: all cores).")
@THREADS_OPTION
def run_cmd(sequence: str | None, calib, config_path, gt, out, selector, fast: bool,
            window: int | None, overwrite: bool, resume: str | None, allow_bridged: bool,
            chunks: int, workers: int | None, scheduler: str | None, threads: int | None,
            **source) -> None:
    """Estimate the trajectory of a stereo SEQUENCE with EM-SE(3).

    SEQUENCE is a KITTI odometry sequence (sequences/XX), a KITTI raw drive (..._sync), an
    EuRoC sequence (mav0/cam0, cam1; rectified on the fly), a folder with left/, right/ and
    calib.yaml, a ROS bag (ROS 1 .bag, ROS 2 .db3 / .mcap or bag folder; calibration from
    CameraInfo) or a stereo video (--stereo-layout or --right-video, with --calib). Writes
    poses.txt (KITTI), trajectory_tum.txt, covariances.npz, frames.csv, report.json,
    config_resolved.yaml and trajectory_top.png to --out.

    Ctrl-C (SIGINT) or SIGTERM stops at the end of the current frame with a valid partial
    result (exit 130 / 143); `emse3 run --resume OUT` continues it.
    """
    from .console import RichReporter
    rp = RichReporter()
    if resume is not None:
        resume_alone("a run", SEQUENCE=sequence, calib=calib, config=config_path, gt=gt, out=out,
                     selector=selector, fast=fast, window=window, overwrite=overwrite,
                     chunks=None if chunks == 1 else chunks, workers=workers,
                     scheduler=scheduler, **cli_names(source))
        from ..jobs.chunked import resume_any_run
        outcome = resume_any_run(resume, rp, threads=threads)     # threads: any, results equal
    elif sequence is None:
        raise click.UsageError("give a SEQUENCE folder, bag or video (or --resume OUT)")
    elif chunks > 1:
        from ..jobs.chunked import execute_chunked_run
        if window:
            raise click.UsageError("--window refines frames across chunk seams; drop --chunks "
                                   "or --window")
        local_or_remote(scheduler, workers, "the chunks")
        outcome = execute_chunked_run(sequence, chunks=chunks, calib=calib,
                                      config_path=config_path, gt=gt, out=out, selector=selector,
                                      fast=fast, overwrite=overwrite, scheduler=scheduler,
                                      workers=workers, source=source_dict(**source),
                                      threads=threads, reporter=rp)
    elif workers is not None or scheduler is not None:
        raise click.UsageError("--workers and --scheduler run chunks; give --chunks K (K > 1)")
    else:
        outcome = execute_run(sequence, calib=calib, config_path=config_path, gt=gt, out=out,
                              selector=selector, fast=fast, overwrite=overwrite,
                              source=source_dict(**source), threads=threads, reporter=rp, window=window)
    print_summary(outcome.report, rp.console)
    check_bridged_share([outcome.report], allow_bridged)
