"""``emse3 batch``: every sequence of a dataset (or a manifest) on a Dask cluster, and the
leaderboard (thin over :mod:`emse3_cli.batch`, :mod:`emse3_cli.leaderboard`,
:mod:`emse3_cli.cluster`).

The folder: ``<name>/`` per sequence (an ``emse3 run`` folder), ``leaderboard.csv`` / ``.md``,
``errors_vs_length.png`` / ``errors_vs_speed.png`` (the devkit's plots over every segment),
``batch.json`` (how it was started, status, each sequence's outcome), ``README.md``.
"""
from __future__ import annotations

import json
import time
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .. import __version__
from ..errors import RunFailed, UserError, shown
from .run import (ALLOW_BRIDGED_OPTION, OVERWRITE_OPTION, dask_options, local_or_remote,
                  resume_alone)

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console

#: every file a batch folder may hold besides the sequence folders
BATCH_FILES = ("batch.json", "leaderboard.csv", "leaderboard.md", "errors_vs_length.png",
               "errors_vs_speed.png", "README.md")
STATUS_NAME = "batch.json"

README_TEXT = """# emse3 batch results

- `<sequence>/`: one folder per sequence, exactly what `emse3 run` writes (its own README.md
  lists the files); `emse3 run --config <sequence>/config_resolved.yaml` reproduces it.
- `leaderboard.csv`: per sequence (rows in the batch's order) and `average`: status (complete,
  skipped = kept from an earlier run of the same config, failed), frames, distance_m (ground
  truth's path, else the estimate's, m), fps (frames per wall second of that run), end_point_m /
  end_point_pct, rpe_trans_m / rpe_rot_deg (frame-to-frame RMSE), ate_m (RMSE, no alignment),
  t_err_pct / r_err_deg_100m (KITTI devkit, 100..800 m segments), segments, wall_s,
  gt_distance_m, error (a failed sequence's one line; the average's: what it pools). Empty:
  undefined (no ground truth, path shorter than 100 m).
- The average weighs as the KITTI devkit: t_err, r_err over all segments of all sequences; end
  point % = summed end-point errors / summed ground-truth paths; RPE, ATE pooled RMSE.
- `leaderboard.md`: the same table; `errors_vs_length.png`, `errors_vs_speed.png`: the devkit's
  plots (mean translation and rotation error against segment length and against speed, every
  segment of every sequence pooled; a point needs 3 segments).
- `batch.json`: status (partial while running or after an interrupt, complete), how the batch
  was started (`emse3 batch --resume DIR` reads it) and each sequence's status and error.
- `.emse3.json`: the manifest of the files and folders emse3 wrote.
"""


def _write_status(od, launch: dict, status: str, rows: dict, items) -> None:
    from ..io.output import atomic_write_text
    from ..io.results import json_clean
    seqs = [{"name": it.name, "path": it.path,
             "status": rows[it.name]["status"] if it.name in rows else "pending",
             "error": rows.get(it.name, {}).get("error", "")} for it in items]
    doc = {"command": "batch", "status": status, "emse3_version": __version__,
           "launch": launch, "sequences": seqs}
    atomic_write_text(od.file(STATUS_NAME), json.dumps(json_clean(doc), indent=2) + "\n")


def _print_table(rows, avg) -> None:
    from rich.console import Console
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
    out = Console()
    if not out.is_terminal:
        out = Console(width=170)
    out.print(t)


def execute_batch(od, items, launch: dict, err: Console) -> list:
    """Run ``items`` on the cluster ``launch`` names into the prepared folder ``od``; write
    the leaderboard and plots; returns the LeaderRows (sequence order).

    Each sequence is one Dask task (:func:`emse3_cli.batch.run_item`); finished folders of the
    same config are kept (``skipped``). Progress (done / running / failed sequences, frames per
    wall second over the cluster) on ``err``. SIGINT / SIGTERM stop the batch (the running
    sequences' folders stay partial) with :class:`~emse3_cli.errors.Interrupted`.
    """
    import threading

    import numpy as np
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..batch import PROGRESS_TOPIC, run_item
    from ..cluster import dask_client
    from ..errors import Interrupted
    from ..interrupts import StopRequest, signal_name
    from ..io.output import atomic_write_text
    from ..metrics.leaderboard import average, csv_text, markdown_text, row_from_result
    from ..plots.devkit import DEVKIT_FIGURES, devkit_figures
    run_dirs = {it.name: od.subdir(it.name) for it in items}
    od.claim(*BATCH_FILES)
    atomic_write_text(od.file("README.md"), README_TEXT)
    rows: dict[str, dict] = {}
    _write_status(od, launch, "partial", rows, items)
    live: dict[str, int] = {}          # name -> frames done (running sequences)
    lock = threading.Lock()

    def on_event(event) -> None:
        msg = event[1] if isinstance(event, tuple) and len(event) == 2 else event
        if isinstance(msg, dict) and msg.get("name") in run_dirs:
            with lock:
                if msg["name"] not in rows:
                    live[msg["name"]] = int(msg.get("frames", 0))

    from ..batch import item_config
    from ..cli import describe_error
    for it in items:       # a bad config or override fails its sequence here, not on a worker
        try:
            item_config(it)
        except UserError as e:
            rows[it.name] = {"name": it.name, "status": "failed", "report": None,
                             "segments": None, "error": describe_error(e)[0]}
            err.print(f"emse3: error: {it.name}: {rows[it.name]['error']}", style="red",
                      markup=False, highlight=False, soft_wrap=True)
    todo = [it for it in items if it.name not in rows]
    where = launch.get("scheduler") or f"a LocalCluster of {launch['workers']} workers"
    err.print(f"emse3 {__version__} batch: {len(items)} sequences on {where} -> "
              f"{shown(od.path)}", markup=False, highlight=False)
    stop = StopRequest()
    t0 = time.perf_counter()
    frames_done = 0
    try:
        with stop, (dask_client(launch.get("scheduler"), launch.get("workers")) if todo
                    else nullcontext()) as client:
            futs = {}
            if todo:
                client.subscribe_topic(PROGRESS_TOPIC, on_event)
                # absolute paths: a remote worker's working folder is not ours
                futs = {client.submit(run_item, it, str(run_dirs[it.name].resolve()),
                                      bool(launch.get("allow_bridged")),
                                      int(launch.get("chunks") or 1), pure=False,
                                      key=f"emse3-batch-{i}-{it.name}"): it.name
                        for i, it in enumerate(items) if it in todo}
            pending = set(futs)
            with Progress(TextColumn("[bold]batch[/]"), BarColumn(), MofNCompleteColumn(),
                          TextColumn("sequences, {task.fields[running]} running, "
                                     "{task.fields[failed]} failed, {task.fields[fps]} frames/s"),
                          TimeElapsedColumn(), console=err) as prog:
                task = prog.add_task("batch", total=len(items), running=0, failed=0, fps="-")
                while pending:
                    time.sleep(0.25)
                    done = {f for f in pending if f.done()}
                    pending -= done
                    for f in done:
                        name = futs[f]
                        try:
                            row = f.result()
                        except Exception as e:     # the worker died (killed, out of memory)
                            row = {"name": name, "status": "failed", "report": None,
                                   "segments": None, "error": f"{shown(run_dirs[name])}: the "
                                   f"Dask task failed ({type(e).__name__}: {e}; run it alone "
                                   "with emse3 run to see why)"}
                        with lock:
                            rows[name] = row
                            live.pop(name, None)
                        if row["status"] == "complete":
                            frames_done += int(row["report"]["frames"])
                        _write_status(od, launch, "partial", rows, items)
                        if row["status"] == "failed":
                            err.print(f"emse3: error: {name}: {row['error']}", style="red",
                                      markup=False, highlight=False, soft_wrap=True)
                    if stop.requested:
                        raise Interrupted(stop.signum)
                    with lock:
                        running = len(live)
                        n_frames = frames_done + sum(live.values())
                    fps = n_frames / max(time.perf_counter() - t0, 1e-9)
                    prog.update(task, completed=len(rows), running=running,
                                failed=sum(r["status"] == "failed" for r in rows.values()),
                                fps=f"{fps:.1f}" if n_frames else "-")
    except Interrupted as e:
        _write_status(od, launch, "partial", rows, items)
        hint = f"emse3 batch --resume {shown(od.path)}"
        raise Interrupted(e.signum, f"{signal_name(e.signum)}: {len(rows)} of {len(items)} "
                          f"sequences finished in {shown(od.path)} (batch.json partial); resume "
                          f"with: {hint}") from None
    wall = time.perf_counter() - t0
    lrows = [row_from_result(it.name, rows[it.name]["status"], rows[it.name]["report"],
                             rows[it.name].get("error", "")) for it in items]
    avg = average(lrows)
    atomic_write_text(od.file("leaderboard.csv"), csv_text(lrows, avg))
    title = f"emse3 batch: {shown(launch.get('source', ''))}"
    atomic_write_text(od.file("leaderboard.md"), markdown_text(lrows, avg, title))
    segs = [rows[it.name]["segments"] for it in items if rows[it.name].get("segments")]
    cat = {k: np.concatenate([np.asarray(s[k], float) for s in segs]) if segs else np.zeros(0)
           for k in ("length_m", "t_err", "r_err", "speed_mps")}
    devkit_figures(cat["length_m"], cat["t_err"], cat["r_err"], cat["speed_mps"],
                   {n: od.file(n) for n in DEVKIT_FIGURES}, title=Path(launch["source"]).name)
    _write_status(od, launch, "complete", rows, items)
    _print_table(lrows, avg)
    n_ran = sum(r["status"] == "complete" for r in rows.values())
    err.print(f"wrote {shown(od.path)} in {wall:.1f} s: {n_ran} run, "
              f"{sum(r['status'] == 'skipped' for r in rows.values())} kept, "
              f"{sum(r['status'] == 'failed' for r in rows.values())} failed; "
              f"{frames_done} frames at {frames_done / max(wall, 1e-9):.2f} frames per wall "
              "second", markup=False, highlight=False)
    return lrows


def _launch(source: str, config: str | None, fast: bool, selector: str | None,
            workers: int | None, scheduler: str | None, allow_bridged: bool,
            chunks: int = 1) -> dict:
    from ..cluster import n_local_workers
    return {"source": str(Path(source).expanduser().resolve()),
            "config": None if config is None else str(Path(config).expanduser().resolve()),
            "fast": fast, "selector": selector, "scheduler": scheduler,
            "workers": None if scheduler else n_local_workers(workers),
            "allow_bridged": allow_bridged, "chunks": chunks}


def _check_failed(lrows, folder) -> None:
    """RunFailed (exit 1) naming the failed sequences, when any failed."""
    bad = [r for r in lrows if r.status == "failed"]
    if bad:
        names = ", ".join(r.sequence for r in bad[:5]) + (", ..." if len(bad) > 5 else "")
        raise RunFailed(f"{len(bad)} of {len(lrows)} sequences failed ({names}; their errors "
                        "are in the table and leaderboard.md; fix them and run emse3 batch "
                        f"--resume {shown(folder)})")


def resume_batch(folder: str, err: Console) -> list:
    """``emse3 batch --resume DIR``: the batch as it was started; finished sequences are kept."""
    from ..batch import discover
    from ..io.output import reopen_output_dir
    od = reopen_output_dir(folder, "batch")
    try:
        doc = json.loads((od.path / STATUS_NAME).read_text(encoding="utf-8"))
        launch = doc["launch"]
        source = launch["source"]
    except (OSError, ValueError, KeyError, TypeError):
        raise UserError(f"{shown(od.path / STATUS_NAME)}: missing or unreadable, so the batch "
                        "cannot be resumed (start it again with --overwrite)") from None
    items = discover(source, launch.get("config"), bool(launch.get("fast")),
                     launch.get("selector"))
    return execute_batch(od, items, launch, err)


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
def batch_cmd(source, out, workers, scheduler, config_path, fast, selector, overwrite,
              resume, allow_bridged, chunks) -> None:
    """Run every sequence of SOURCE and write the KITTI-style leaderboard.

    SOURCE is a dataset root (a KITTI odometry folder with sequences/NN and poses/, a folder of
    EuRoC, KITTI raw, generic or rendered sequences; found up to 4 levels down) or a YAML
    manifest listing sequences with their calibration, ground truth and config overrides
    (configs/batch_example.yaml). Each sequence becomes OUT/<name>/, exactly the folder
    `emse3 run` writes. Runs on a local Dask cluster, or on --scheduler ADDRESS.

    A sequence that fails is reported in the table with its error and the others go on; the
    exit code is then 1. `emse3 batch --resume OUT` finishes an interrupted batch.
    """
    from rich.console import Console
    err = Console(stderr=True)
    if resume is not None:
        resume_alone("a batch", SOURCE=source, out=out, workers=workers, scheduler=scheduler,
                     config=config_path, fast=fast, selector=selector, overwrite=overwrite,
                     allow_bridged=allow_bridged, chunks=None if chunks == 1 else chunks)
        _check_failed(resume_batch(resume, err), resume)
        return
    if source is None:
        raise click.UsageError("give a SOURCE dataset folder or manifest (or --resume OUT)")
    if out is None:
        raise click.UsageError("Missing option '--out' (or --resume OUT).")
    local_or_remote(scheduler, workers, "the batch")
    from ..batch import discover
    from ..io.output import prepare_output_dir
    if selector is not None:
        from .run import load_run_config
        load_run_config(None, selector, False)          # an unknown selector: one line now
    if config_path is not None:      # as the workers will see it, whatever their folder
        config_path = str(Path(config_path).expanduser().resolve())
    items = discover(source, config_path, fast, selector)
    inputs = [source, config_path] + [p for it in items for p in it.inputs]
    od = prepare_output_dir(out, "batch", inputs, overwrite,
                            writes=BATCH_FILES + tuple(it.name for it in items))
    launch = _launch(source, config_path, fast, selector, workers, scheduler, allow_bridged,
                     chunks)
    _check_failed(execute_batch(od, items, launch, err), od.path)
