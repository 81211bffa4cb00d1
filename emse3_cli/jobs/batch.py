"""The batch job (``emse3 batch``): many sequences, each an ``emse3 run`` folder, on a Dask
cluster, and the leaderboard.

- :func:`~emse3_cli.jobs.batch_task.run_item` (:mod:`.batch_task`): the task a Dask worker runs
  for one item (:class:`~emse3_cli.jobs.manifest.BatchItem`). It writes ``DIR/<name>/``
  through the very code path of ``emse3 run`` (:func:`emse3_cli.jobs.run.execute_run`), so the
  folder, and its poses byte for byte, equal a plain ``emse3 run`` of that sequence with the
  same config. A
  finished folder (``report.json`` complete, same config hash, every frame) is not run again.
  A failure is returned as the row's one-line error, never raised: the other sequences go on.
- :func:`execute_batch` (:func:`run_batch` for items found already): every item on the
  cluster, then :mod:`emse3_cli.metrics.leaderboard` turns
  the returned rows into the table, written with the devkit's plots into the folder:
  ``<name>/`` per sequence, ``leaderboard.csv`` / ``.md``, ``errors_vs_length.png`` /
  ``errors_vs_speed.png``, ``batch.json`` (how it was started, status, each sequence's
  outcome), ``README.md``.

No click, no printing here; errors a user can fix are :class:`~emse3_cli.errors.UserError`.
"""
from __future__ import annotations

import time
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import RunFailed, UserError, shown
from .failures import describe_error, write_status
from .batch_task import PROGRESS_TOPIC, run_item
from .manifest import item_config
from .progress import SILENT, ProgressSpec, Reporter

__all__ = ["BatchOutcome", "execute_batch", "run_batch", "resume_batch", "batch_launch",
           "check_failed", "BATCH_FILES"]



@dataclass(frozen=True, eq=False)
class BatchOutcome:
    """A batch folder the job has written (every run folder, the leaderboard, the devkit's
    plots, batch.json complete): nothing is left to write.

    Attributes
    ----------
    out : Path   the folder
    rows : tuple of LeaderRow   one per sequence, in the batch's order
    average : LeaderRow   the devkit-weighted average
    wall_s : float   the batch's wall time, s
    frames_done : int   frames run now (kept and failed sequences not counted)
    counts : dict   status (complete, skipped, failed) -> number of sequences
    """

    out: Path
    rows: tuple
    average: Any
    wall_s: float
    frames_done: int
    counts: dict


# ------------------------------------------------------------------------------------------
# one sequence, on a worker
# ------------------------------------------------------------------------------------------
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
  was started (`emse3 batch --resume DIR` reads it) and each sequence's status and error, and
  for a sequence a worker ran: `worker` (host:pid), `wall_s`, `peak_rss_mb` (the worker
  process's peak resident memory while it ran the sequence, MB; null where unknown) and
  `lost_workers` (workers that died while running it; Dask ran it again from the start).
- `.emse3.json`: the manifest of the files and folders emse3 wrote.
"""


def _write_status(od, launch: dict, status: str, rows: dict, items) -> None:
    seqs = [{"name": it.name, "path": it.path,
             "status": rows[it.name]["status"] if it.name in rows else "pending",
             "error": rows.get(it.name, {}).get("error", ""),
             **{k: rows[it.name][k] for k in ("worker", "peak_rss_mb", "wall_s", "lost_workers")
                if k in rows.get(it.name, {})}} for it in items]
    write_status(od, STATUS_NAME, {"command": "batch", "status": status,
                                   "emse3_version": __version__, "launch": launch,
                                   "sequences": seqs})


def execute_batch(source: str, out: str, *, config: str | None = None, fast: bool = False,
                  selector: str | None = None, workers: int | None = None,
                  scheduler: str | None = None, allow_bridged: bool = False, chunks: int = 1,
                  overwrite: bool = False, threads: int | None = None,
                  reporter: Reporter = SILENT) -> BatchOutcome:
    """``emse3 batch SOURCE --out OUT``: every sequence of the dataset root or manifest
    ``source`` (:func:`emse3_cli.jobs.manifest.discover`) into ``out``, checked and prepared
    first (``overwrite`` replaces an earlier batch there), on a LocalCluster of ``workers`` or
    the cluster at ``scheduler`` (:func:`run_batch`). ``config``, ``fast``, ``selector``: every
    sequence's (a manifest's own win); ``allow_bridged``: a mostly bridged sequence does not
    fail; ``chunks``: each sequence in that many chunks; ``threads``: each run's threads
    (:func:`run_item`)."""
    from ..io.output import prepare_output_dir
    from .manifest import discover
    if selector is not None:
        from ..pipeline.config import load_run_config
        load_run_config(None, selector, False)          # an unknown selector: one line now
    if config is not None:      # as the workers will see it, whatever their folder
        config = str(Path(config).expanduser().resolve())
    items = discover(source, config, fast, selector)
    inputs = [source, config] + [p for it in items for p in it.inputs]
    od = prepare_output_dir(out, "batch", inputs, overwrite,
                            writes=BATCH_FILES + tuple(it.name for it in items))
    launch = batch_launch(source, config, fast, selector, workers, scheduler, allow_bridged,
                          chunks, threads)
    return run_batch(od, items, launch, reporter)


def run_batch(od, items, launch: dict, reporter: Reporter = SILENT) -> BatchOutcome:
    """Run ``items`` on the cluster ``launch`` (:func:`batch_launch`) names into the prepared
    folder ``od`` (:func:`emse3_cli.io.output.prepare_output_dir`, command "batch"); write
    the leaderboard and plots.

    Each sequence is one Dask task (:func:`run_item`); finished folders of the
    same config are kept (``skipped``). Progress (done / running / failed sequences, frames per
    wall second over the cluster) and each failed sequence's error through ``reporter``. SIGINT / SIGTERM stop the batch (the running
    sequences' folders stay partial) with :class:`~emse3_cli.errors.Interrupted`.
    """
    import threading

    import numpy as np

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
    ran_on: dict[str, set] = {}        # name -> the workers its progress came from
    lock = threading.Lock()

    def on_event(event) -> None:
        msg = event[1] if isinstance(event, tuple) and len(event) == 2 else event
        if isinstance(msg, dict) and msg.get("name") in run_dirs:
            with lock:
                if msg["name"] not in rows:
                    live[msg["name"]] = int(msg.get("frames", 0))
                    ran_on.setdefault(msg["name"], set()).add(msg.get("process"))

    for it in items:       # a bad config or override fails its sequence here, not on a worker
        try:
            item_config(it)
        except UserError as e:
            rows[it.name] = {"name": it.name, "status": "failed", "report": None,
                             "segments": None, "error": describe_error(e)[0]}
            reporter.error(f"{it.name}: {rows[it.name]['error']}")
    todo = [it for it in items if it.name not in rows]
    where = launch.get("scheduler") or f"a LocalCluster of {launch['workers']} workers"
    reporter.line(f"emse3 {__version__} batch: {len(items)} sequences on {where} -> "
                  f"{shown(od.path)}")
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
                                      int(launch.get("chunks") or 1), launch.get("threads"),
                                      pure=False,
                                      key=f"emse3-batch-{i}-{it.name}"): it.name
                        for i, it in enumerate(items) if it in todo}
            pending = set(futs)
            spec = ProgressSpec("batch", fields=("sequences, {running} running, {failed} failed, "
                                                 "{fps} frames/s",))
            with reporter.progress(spec, len(items), running=0, failed=0, fps="-") as task:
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
                            lost = sorted(ran_on.get(name, set()) - {row.get("worker"), None})
                        if lost:      # Dask gave the task of a dead worker to another one
                            row["lost_workers"] = lost
                            reporter.warning(f"{name}: its worker {', '.join(lost)} was lost "
                                             f"mid-sequence; Dask ran it again on "
                                             f"{row.get('worker')} (the folder from the start)")
                        if row["status"] == "complete":
                            frames_done += int(row["report"]["frames"])
                        _write_status(od, launch, "partial", rows, items)
                        if row["status"] == "failed":
                            reporter.error(f"{name}: {row['error']}")
                    if stop.requested:
                        raise Interrupted(stop.signum)
                    with lock:
                        running = len(live)
                        n_frames = frames_done + sum(live.values())
                    fps = n_frames / max(time.perf_counter() - t0, 1e-9)
                    task.update(completed=len(rows), running=running,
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
    counts = {s: sum(r["status"] == s for r in rows.values())
              for s in ("complete", "skipped", "failed")}
    return BatchOutcome(od.path, tuple(lrows), avg, wall, frames_done, counts)


def batch_launch(source: str, config: str | None, fast: bool, selector: str | None,
                 workers: int | None, scheduler: str | None, allow_bridged: bool,
                 chunks: int = 1, threads: int | None = None) -> dict:
    """How a batch is started (batch.json's ``launch``; ``--resume`` reads it): absolute paths,
    the cluster (a scheduler's address, or the local workers), the run options (``threads``
    only when given)."""
    from ..cluster import n_local_workers
    extra = {} if threads is None else {"threads": int(threads)}
    return {"source": str(Path(source).expanduser().resolve()),
            "config": None if config is None else str(Path(config).expanduser().resolve()),
            "fast": fast, "selector": selector, "scheduler": scheduler,
            "workers": None if scheduler else n_local_workers(workers),
            "allow_bridged": allow_bridged, "chunks": chunks, **extra}


def check_failed(lrows, folder) -> None:
    """RunFailed (exit 1) naming the failed sequences, when any failed."""
    bad = [r for r in lrows if r.status == "failed"]
    if bad:
        names = ", ".join(r.sequence for r in bad[:5]) + (", ..." if len(bad) > 5 else "")
        raise RunFailed(f"{len(bad)} of {len(lrows)} sequences failed ({names}; their errors "
                        "are in the table and leaderboard.md; fix them and run emse3 batch "
                        f"--resume {shown(folder)})")


def resume_batch(folder: str, reporter: Reporter = SILENT) -> BatchOutcome:
    """``emse3 batch --resume DIR``: the batch as it was started; finished sequences are kept."""
    import json

    from .manifest import discover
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
    return run_batch(od, items, launch, reporter)
