"""``emse3 batch``: every sequence of a dataset (or a manifest) on a Dask cluster, and the
leaderboard (the job: :func:`emse3_cli.jobs.batch.execute_batch`; ``--resume``:
:func:`~emse3_cli.jobs.batch.resume_batch`). Progress on stderr, the leaderboard on stdout.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import click

from ..errors import shown
from ..jobs.batch import BatchOutcome, check_failed, execute_batch, resume_batch
from .console import RichReporter, stdout_console
from .options import (ALLOW_BRIDGED_OPTION, OVERWRITE_OPTION, THREADS_OPTION, dask_options,
                      local_or_remote, resume_alone)
from .tables import batch_table

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console


@click.command("batch")
@click.argument("source", type=click.Path(), required=False)
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Output folder (created): one run folder per sequence, leaderboard.csv/.md, "
                   "the devkit's plots.")
@dask_options("the sequences", "Worker processes of the local Dask cluster "
              "(default and 0: all cores). Results do not depend on it.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="Run configuration YAML for every sequence (a manifest's own config wins).")
@click.option("--fast", is_flag=True, default=False,
              help="Fast feature mode (KLT) for every sequence, as emse3 run --fast.")
@click.option("--selector", default=None,
              help="Motion selector for every sequence, as emse3 run --selector.")
@OVERWRITE_OPTION
@click.option("--resume", "resume", type=click.Path(file_okay=False), default=None,
              metavar="OUT", help="Finish the batch in folder OUT as it was started (give no "
              "SOURCE or other option): complete sequences of the same config are kept.")
@ALLOW_BRIDGED_OPTION
@click.option("--chunks", type=click.IntRange(min=1), default=1, show_default=True,
              help="Run each sequence in K chunks of frames on the cluster, as emse3 run "
                   "--chunks (for a few long sequences on many workers).")
@THREADS_OPTION
def batch_cmd(source, out, workers, scheduler, config_path, fast, selector, overwrite,
              resume, allow_bridged, chunks, threads) -> None:
    """Run every sequence of SOURCE and write the KITTI-style leaderboard.

    SOURCE is a dataset root (a KITTI odometry folder with sequences/NN and poses/, a folder of
    EuRoC, KITTI raw, generic or rendered sequences; found up to 4 levels down) or a YAML
    manifest listing sequences with their calibration, ground truth and config overrides
    (configs/batch_example.yaml). Each sequence becomes OUT/<name>/, exactly the folder
    `emse3 run` writes. Runs on a local Dask cluster, or on --scheduler ADDRESS.

    A sequence that fails is reported in the table with its error and the others go on; the
    exit code is then 1. `emse3 batch --resume OUT` finishes an interrupted batch.
    """
    rp = RichReporter()
    if resume is not None:
        resume_alone("a batch", SOURCE=source, out=out, workers=workers, scheduler=scheduler,
                     config=config_path, fast=fast, selector=selector, overwrite=overwrite,
                     allow_bridged=allow_bridged, chunks=None if chunks == 1 else chunks,
                     threads=threads)
        _finish(resume_batch(resume, rp), resume, rp.console)
        return
    if source is None:
        raise click.UsageError("give a SOURCE dataset folder or manifest (or --resume OUT)")
    if out is None:
        raise click.UsageError("Missing option '--out' (or --resume OUT).")
    local_or_remote(scheduler, workers, "the batch")
    o = execute_batch(source, out, config=config_path, fast=fast, selector=selector,
                      workers=workers, scheduler=scheduler, allow_bridged=allow_bridged,
                      chunks=chunks, overwrite=overwrite, threads=threads, reporter=rp)
    _finish(o, o.out, rp.console)

def _finish(o: BatchOutcome, folder, err: Console) -> None:
    """The leaderboard on stdout and what was done on stderr; exit 1 when a sequence failed."""
    stdout_console(170).print(batch_table(o.rows, o.average))
    err.print(f"wrote {shown(o.out)} in {o.wall_s:.1f} s: {o.counts['complete']} run, "
              f"{o.counts['skipped']} kept, {o.counts['failed']} failed; "
              f"{o.frames_done} frames at {o.frames_done / max(o.wall_s, 1e-9):.2f} frames per "
              "wall second", markup=False, highlight=False)
    check_failed(o.rows, folder)
