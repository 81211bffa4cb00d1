"""What a Dask worker runs for one sequence of a batch (:mod:`.batch`): :func:`run_item` writes
``DIR/<name>/`` through the very code path of ``emse3 run``
(:func:`emse3_cli.jobs.run.execute_run`), so the folder, and its poses byte for byte, equal a
plain ``emse3 run`` of that sequence with the same config; a finished folder
(:func:`finished_report`) is not run again; a failure is returned as the row's one-line error,
never raised. Progress goes to the client as Dask events (:data:`PROGRESS_TOPIC`).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from ..errors import shown
from .failures import describe_error
from .manifest import BatchItem, item_config

__all__ = ["run_item", "finished_report", "PROGRESS_TOPIC"]

#: Dask event topic of per-frame progress (``Worker.log_event``); the client subscribes to it.
PROGRESS_TOPIC = "emse3-batch-progress"
#: Least time between two progress events of one running sequence, s.
PROGRESS_INTERVAL_S = 0.5


def finished_report(run_dir: str | Path, cfg, frames: int) -> dict | None:
    """The report of a finished run folder of this config (status complete, the config's hash,
    ``frames`` frames), else None: what ``batch --resume`` does not run again."""
    import json

    from ..config import to_dict
    from ..io.output import read_manifest as read_out_manifest
    from ..io.results import config_hash
    d = Path(run_dir)
    m = read_out_manifest(d)
    if m is None or m.get("command") != "run":
        return None
    try:
        rep = json.loads((d / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not (isinstance(rep, dict) and rep.get("status") == "complete"
            and rep.get("config_sha256") == config_hash(to_dict(cfg))
            and rep.get("frames") == frames and rep.get("frames_written") == frames
            and (d / "poses.txt").is_file()):
        return None
    rep["out"] = str(d)
    return rep


def _progress_sender(name: str, total: int):
    """on_progress for execute_run: a Dask event (name, frames done, total) at most every
    PROGRESS_INTERVAL_S, and always for the last frame; nothing outside a Dask worker."""
    try:
        from distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):
        return None
    last = [0.0]

    def send(done: int) -> None:
        now = time.monotonic()
        if done < total and now - last[0] < PROGRESS_INTERVAL_S:
            return
        last[0] = now
        try:
            worker.log_event(PROGRESS_TOPIC, {"name": name, "frames": done, "total": total,
                                              "process": _worker_id()})
        except Exception:     # progress is cosmetic: never fail a run over it
            pass
    return send


def _segments(seq, poses) -> dict | None:
    """The devkit's per-segment errors of a run (lists, JSON-able) with each segment's speed,
    or None without ground truth."""
    import numpy as np

    from ..metrics.kitti import kitti_segment_errors, segment_speeds
    if seq.gt_poses is None:
        return None
    seg = kitti_segment_errors(seq.gt_poses, poses)
    dt = float(np.median(np.diff(seq.timestamps))) if len(seq) > 1 else 0.1
    seg["speed_mps"] = segment_speeds(seg, dt)
    return {k: np.asarray(v).tolist() for k, v in seg.items()}


def _worker_id() -> str:
    """host:pid of this process (batch.json's ``worker``)."""
    import os
    import socket
    return f"{socket.gethostname()}:{os.getpid()}"


def _peak_rss_mb(reset: bool = False) -> float | None:
    """This process's peak resident memory (MB) since the last reset (Linux: ``VmHWM``, reset
    by writing 5 to ``/proc/self/clear_refs``); None where the kernel does not tell."""
    try:
        if reset:
            with open("/proc/self/clear_refs", "w") as fh:
                fh.write("5")
        with open("/proc/self/status") as fh:
            kb = next(int(ln.split()[1]) for ln in fh if ln.startswith("VmHWM:"))
    except (OSError, StopIteration, ValueError, IndexError):
        return None
    return kb / 1024.0


def run_item(item: BatchItem, run_dir: str, allow_bridged: bool = False,
             chunks: int = 1, threads: int | None = None) -> dict:
    """Run one item into ``run_dir`` (a Dask task; also callable in-process).

    ``chunks`` > 1: the sequence is run in that many chunks (:mod:`emse3_cli.jobs.chunked`) submitted
    from this task to the same cluster (``distributed.worker_client``). ``threads``: the run's
    threads (``--threads``, :func:`emse3_cli.jobs.run.execute_run`; None: the worker's own,
    OpenCV single-threaded).

    Returns
    -------
    dict   ``name``; ``status``: ``complete`` (run now), ``skipped`` (an earlier complete
        folder of the same config was kept) or ``failed``; ``error`` (one line, failed only);
        ``report`` (report.json's content, None when failed); ``segments`` (the devkit's
        per-segment errors and speeds, None without ground truth); ``wall_s`` of the task;
        ``worker`` (host:pid of the process that ran it) and ``peak_rss_mb`` (that process's
        peak resident memory during the task, MB; None off Linux): batch.json shows both.
    """
    from ..allocator import configure_worker_process
    configure_worker_process()   # one task per worker process and a worker per core
    t0 = time.perf_counter()
    _peak_rss_mb(reset=True)
    row: dict[str, Any] = {"name": item.name, "status": "failed", "error": "", "report": None,
                           "segments": None, "wall_s": 0.0,
                           "worker": _worker_id()}
    try:
        from ..io.open import open_sequence
        from .run import execute_run
        from ..io.trajectory import read_kitti
        cfg = item_config(item)
        seq = open_sequence(item.path, calib_path=item.calib, gt_path=item.gt)
        rep = finished_report(run_dir, cfg, len(seq))
        if rep is not None:
            row["status"] = "skipped"
        else:
            if chunks > 1 and len(seq) > 2:   # the chunks as tasks of this worker's cluster
                from distributed import worker_client

                from .chunked import execute_chunked_run
                with worker_client() as client:
                    rep = execute_chunked_run(item.path, calib=item.calib,
                                              config_path=item.config, gt=item.gt, out=run_dir,
                                              fast=item.fast, overwrite=True, chunks=chunks,
                                              cfg=cfg, client=client, threads=threads).report
            else:
                rep = execute_run(item.path, calib=item.calib, config_path=item.config,
                                  gt=item.gt, out=run_dir, fast=item.fast, overwrite=True,
                                  cfg=cfg, threads=threads,
                                  on_progress=_progress_sender(item.name, len(seq))).report
            row["status"] = "complete"
        row["report"] = rep
        row["segments"] = _segments(seq, read_kitti(Path(run_dir) / "poses.txt"))
        if rep.get("bridged_share_exceeded") and not allow_bridged:
            row["status"] = "failed"
            row["error"] = (f"{shown(run_dir)}: {rep['bridged_frames']} of {rep['frames'] - 1} "
                            f"frames ({100 * rep['bridged_share']:.0f} %) were bridged, more than "
                            f"max_bridged_share {rep['max_bridged_share']:g} (check the images "
                            "and the calibration; --allow-bridged accepts the result)")
    except Exception as e:   # every failure becomes the row's one line; the batch goes on
        known = describe_error(e)
        row["status"] = "failed"
        row["error"] = known[0] if known is not None else (
            f"{type(e).__name__}: {shown(str(e))[:300]}: this is a bug in emse3, please report it")
    row["wall_s"] = time.perf_counter() - t0
    row["peak_rss_mb"] = _peak_rss_mb()
    return row


# ------------------------------------------------------------------------------------------
# the batch, on the client
# ------------------------------------------------------------------------------------------
#: every file a batch folder may hold besides the sequence folders
