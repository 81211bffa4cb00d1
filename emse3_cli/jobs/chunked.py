"""One long sequence over many workers: ``emse3 run --chunks K`` (and ``emse3 batch --chunks K``).

The job is :func:`execute_chunked_run`; the pieces below it are pure apart from the Dask tasks.

Frame-to-frame odometry is sequential only through the tracker's state: the constant-velocity
prior and the disparity-offset estimate (and the previous frame's features, which the chunk
extracts again). So the frames are split into K ranges that share one frame with the next
(:func:`chunk_ranges`: ``[0, b1], [b1, b2], ..., [b_{K-1}, N-1]``), each range is an ordinary
run of the pipeline (:func:`emse3_cli.pipeline.run_sequence`, a Dask task) on that slice of
the sequence (:func:`sub_sequence`), and the pieces are chained (:func:`stitch`).

The seams (documented in report.json ``chunks``): chunk i > 0 starts at its first frame
``b_i`` with the identity, *no* constant-velocity prior (its first motion, frame ``b_i + 1``,
starts EM from the robust seed as frame 1 of a run does) and the disparity offset at the
config's start value (its estimate converges again within the chunk from that chunk's frames
alone). Frame ``b_i`` is the last frame of chunk i-1 and the first of chunk i: its pose and
record come from chunk i-1; chunk i's poses ``T_bi_k`` are mapped into the world by
``T_world_k = T_world_bi @ T_bi_k`` and their covariances by the first-order composition
(:func:`emse3_cli.trajectory.compose_cov`, ``rotvec_left``): the chunk's own chained
covariance is the relative pose's, independent of ``T_world_bi``'s, so the stitched
covariances equal chaining every motion covariance from frame 0 (tested). Chunk 0 is exactly
the first ``b_1 + 1`` frames of the sequential run (same seed, same state): its poses are the
sequential run's, byte for byte; every later frame differs only through the seams.

No click, no printing: what the job tells goes through a
:class:`~emse3_cli.jobs.progress.Reporter`.
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable

import numpy as np

from .. import __version__
from ..errors import UserError, shown
from .progress import SILENT, ProgressSpec, Reporter

__all__ = ["execute_chunked_run", "chunk_ranges", "sub_sequence", "stitch", "run_chunk",
           "run_chunked", "chunks_record"]


def chunk_ranges(n: int, k: int) -> list[tuple[int, int]]:
    """K frame ranges ``(first, last)`` (inclusive) over ``n`` frames, consecutive ranges
    sharing one frame, the ``n - 1`` motions split as evenly as possible.

    ``k`` larger than ``n - 1`` gives ``n - 1`` ranges (one motion each).

    Raises
    ------
    ValueError   n < 2 or k < 1
    """
    if n < 2 or k < 1:
        raise ValueError(f"chunk_ranges: need n >= 2 frames and k >= 1, got n={n}, k={k}")
    k = min(int(k), n - 1)
    b = [round(i * (n - 1) / k) for i in range(k + 1)]
    return [(b[i], b[i + 1]) for i in range(k)]


def sub_sequence(seq, first: int, last: int):
    """Frames ``first..last`` (inclusive) of a Sequence as a Sequence of their own: the same
    calibration, the frames' own timestamps, the ground truth relative to frame ``first``."""
    gt = None
    if seq.gt_poses is not None:
        g = np.asarray(seq.gt_poses)
        gt = np.linalg.inv(g[first]) @ g[first:last + 1]
    from ..io.frames import FrameRange, ImageFiles
    frames = (ImageFiles(seq.left[first:last + 1], seq.right[first:last + 1])
              if isinstance(seq.frames, ImageFiles) else FrameRange(seq.frames, first, last + 1))
    return replace(seq, frames=frames, timestamps=np.asarray(seq.timestamps)[first:last + 1],
                   gt_poses=gt)


def run_chunk(sequence: str, calib: str | None, gt: str | None, cfg, first: int, last: int,
              source: dict | None = None, threads: int | None = None):
    """One chunk (a Dask task): open the sequence on the worker (with ``source``, the bag or
    video options of :func:`~emse3_cli.io.open.open_sequence`), run frames first..last
    with ``threads`` threads (:func:`emse3_cli.jobs.run.execute_runs`; None: the worker's).

    Returns
    -------
    RunResult   of the slice: poses ``T_first_k``, its own chained covariances, wall time.
    """
    from ..allocator import configure_worker_process, limit_threads
    from ..io.open import open_sequence
    from ..pipeline import run_trackers
    configure_worker_process()       # one worker process per core already
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt, **(source or {}))
    with limit_threads(threads):
        return run_trackers(sub_sequence(seq, first, last), [cfg], threads=threads)[0]


def stitch(pieces: list, ranges: list[tuple[int, int]], timestamps, wall_s: float):
    """Chain the chunks' results into one RunResult over the whole sequence (module docstring).

    Parameters
    ----------
    pieces : list of RunResult   chunk i over frames ``ranges[i]``, poses relative to its first
    ranges : list of (first, last)   :func:`chunk_ranges`
    timestamps : array, shape (N,)   s, the whole sequence's
    wall_s : float   wall time of the chunked pass, s

    Returns
    -------
    RunResult   records re-indexed to the sequence, poses ``T_world_cam`` and covariances in
        the world (frame 0), motions and motion covariances as the chunks estimated them.
    """
    from ..pipeline import RunResult
    from ..trajectory import compose_cov
    n = ranges[-1][1] + 1
    if len(pieces) != len(ranges) or ranges[0][0] != 0:
        raise ValueError("stitch: one piece per range, the first starting at frame 0")
    poses = np.zeros((n, 4, 4))
    pcovs = np.zeros((n, 6, 6))
    mcovs = np.zeros((n, 6, 6))
    recs: list = [None] * n
    first0 = pieces[0].frames[0]
    recs[0] = first0
    poses[0] = np.eye(4)
    for res, (a, b) in zip(pieces, ranges):
        if len(res.frames) != b - a + 1:
            raise ValueError(f"stitch: chunk {a}..{b} returned {len(res.frames)} frames")
        G, C = poses[a].copy(), pcovs[a].copy()
        for j in range(1, b - a + 1):
            r = res.frames[j]
            k = a + j
            P = G @ r.pose
            PC = compose_cov(G, C, r.pose, r.pose_cov)
            recs[k] = replace(r, index=k, pose=P, pose_cov=PC)
            poses[k], pcovs[k], mcovs[k] = P, PC, r.motion_cov
    cfg = pieces[0].config
    ts = np.asarray(timestamps, float)[:n].copy()
    return RunResult(tuple(recs), poses, pcovs, mcovs, ts, wall_s,
                     n / wall_s if wall_s > 0 else 0.0, cfg)


def chunks_record(ranges: list[tuple[int, int]], pieces: list) -> dict:
    """report.json's ``chunks``: K, the ranges, the seam frames and each chunk's wall time."""
    return {"k": len(ranges), "ranges": [list(r) for r in ranges],
            "seams": [a for a, _ in ranges[1:]],
            "chunk_wall_s": [float(p.wall_s) for p in pieces],
            "seam_note": "each chunk after the first starts at its seam frame without the "
                         "constant-velocity prior and with the disparity offset at its start "
                         "value; the seam frame's pose comes from the chunk before"}


def run_chunked(client, sequence: str, calib: str | None, gt: str | None, cfg, n: int, k: int,
                timestamps, on_chunk: Callable[[int], None] | None = None,
                source: dict | None = None, threads: int | None = None):
    """Run the K chunks of an ``n``-frame sequence as Dask tasks on ``client`` and stitch them
    (``source``, ``threads``: the input's bag or video options and each chunk's threads, as
    :func:`run_chunk` takes them).

    Returns
    -------
    (RunResult, dict)   the stitched run and :func:`chunks_record`.

    Raises
    ------
    UserError   from a chunk (a bad image names its file), re-raised as it was.
    """
    from distributed import as_completed
    ranges = chunk_ranges(n, k)
    t0 = time.perf_counter()
    futs = [client.submit(run_chunk, sequence, calib, gt, cfg, a, b, source, threads,
                          pure=False) for a, b in ranges]
    index = {f.key: i for i, f in enumerate(futs)}
    pieces: list = [None] * len(ranges)
    try:
        for f in as_completed(futs):
            pieces[index[f.key]] = f.result()      # a chunk's UserError is raised here
            if on_chunk is not None:
                on_chunk(sum(p is not None for p in pieces))
    except BaseException:
        client.cancel(futs)
        raise
    if any(p is None for p in pieces):     # pragma: no cover - as_completed yields every one
        raise UserError("a chunk returned nothing (run again)")
    result = stitch(pieces, ranges, timestamps, time.perf_counter() - t0)
    return result, chunks_record(ranges, pieces)


def execute_chunked_run(sequence: str, *, chunks: int, calib: str | None = None,
                        config_path: str | None = None, gt: str | None = None,
                        out: str | None = None, selector: str | None = None, fast: bool = False,
                        overwrite: bool = False, cfg=None, client=None,
                        scheduler: str | None = None, workers: int | None = None,
                        source: dict | None = None, threads: int | None = None,
                        reporter: Reporter = SILENT):
    """``emse3 run --chunks K``: the sequence split into K overlapping frame ranges run as
    parallel Dask tasks and chained (module docstring), written as the folder ``emse3 run``
    writes (report.json adds ``chunks``: ranges, seams, each chunk's wall time).

    The other arguments are :func:`emse3_cli.jobs.run.execute_run`'s. ``client``: a Dask
    client to use (``batch`` passes its worker's); else one is made for ``scheduler`` or a
    LocalCluster of ``workers`` (default: K, at most the cores). ``source``: the bag or video
    options (the chunks reopen the input with them on the workers). ``threads``: each chunk's
    (:func:`run_chunk`). Not resumable: an
    interrupted chunked run is run again with ``--overwrite``.

    Returns
    -------
    RunOutcome   the folder, written when it is returned, and its report
    """
    from contextlib import nullcontext
    from pathlib import Path

    from ..config import to_dict
    from ..io.output import prepare_output_dir
    from ..io.results import ResultWriter
    from ..io.open import open_sequence
    from ..pipeline.config import effective_config_path, load_run_config
    from ..cluster import dask_client, n_local_workers
    from .resume import absolute
    from .run import (RunOutcome, finish_run, report_bridged_share, report_rectification,
                      report_sequence_notes, sequence_inputs)
    if cfg is None:
        cfg = load_run_config(config_path, selector, fast)
    if cfg.window.frames:
        raise UserError(f"window.frames {cfg.window.frames}: the window refines frames across "
                        "the chunks' seams; run without --chunks, or set window.frames to 0")
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt, **(source or {}))
    if len(seq) < 2:
        raise UserError(f"{shown(sequence)}: {len(seq)} frame; --chunks needs at least 2")
    outdir = Path(out) if out is not None else Path("emse3_run") / seq.name
    inputs = sequence_inputs(seq, sequence, calib, effective_config_path(config_path, fast))
    od = prepare_output_dir(outdir, "run", inputs, overwrite, writes=ResultWriter.FILES)
    k = len(chunk_ranges(len(seq), chunks))
    reporter.line(f"emse3 {__version__} run: {shown(seq.name)} ({seq.layout}, {len(seq)} "
                  f"frames) -> {shown(outdir)} in {k} chunks")
    report_sequence_notes(seq, reporter)
    meta = {"sequence": {"name": seq.name, "layout": seq.layout, "root": str(seq.root),
                         "frames": len(seq)}}
    writer = ResultWriter(od, to_dict(cfg), meta=meta)
    paths = [absolute(p) for p in (sequence, calib, gt)]
    try:
        ctx = (nullcontext(client) if client is not None else
               dask_client(scheduler, None if scheduler else
                           n_local_workers(workers, min(k, n_local_workers(0)))))
        with ctx as cl, reporter.progress(ProgressSpec("run", "chunks"), k) as task:
            result, chunks_rec = run_chunked(cl, paths[0], paths[1], paths[2], cfg,
                                             len(seq), k, seq.timestamps,
                                             on_chunk=lambda d: task.update(completed=d),
                                             source=dict(seq.source_options), threads=threads)
        for rec in result.frames:
            writer.frame(rec)
        rep = finish_run(seq, cfg, od, writer, result, "complete", extra={"chunks": chunks_rec})
        report_bridged_share(cfg, rep, reporter)
        report_rectification(rep, seq, reporter)
    except BaseException as e:
        writer.fail(shown(str(e)) if isinstance(e, UserError) else f"{type(e).__name__}: {e}")
        raise
    finally:
        writer.close()
    return RunOutcome(od.path, rep)
