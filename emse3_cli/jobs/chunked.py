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

Interrupts (``emse3 run --chunks K``, not a batch's chunks): each finished chunk's result is
checkpointed in ``resume.pkl`` (:class:`ChunkedState`); SIGINT / SIGTERM cancel the chunks
still running, leave report.json ``partial`` and the checkpoint, and ``emse3 run --resume OUT``
runs the missing chunks only (:func:`resume_chunked_run`): the chunks are independent and
deterministic, so the stitched result equals an uninterrupted chunked run's, byte for byte.

No click, no printing: what the job tells goes through a
:class:`~emse3_cli.jobs.progress.Reporter`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from .. import __version__
from ..errors import UserError, shown
from .progress import SILENT, ProgressSpec, Reporter

__all__ = ["execute_chunked_run", "resume_any_run", "resume_chunked_run", "ChunkedState",
           "chunk_ranges", "sub_sequence", "stitch", "run_chunk", "run_chunked", "chunks_record"]


@dataclass(frozen=True, eq=False)
class ChunkedState:
    """What an interrupted chunked run's checkpoint holds: the chunks' ranges and the results
    of those finished (index -> RunResult of :func:`run_chunk`)."""

    ranges: tuple
    pieces: dict = field(default_factory=dict)

    @property
    def next_frame(self) -> int:
        """Frames the finished chunks cover (:class:`~emse3_cli.io.checkpoint.Checkpointer`)."""
        return sum(len(p.frames) for p in self.pieces.values())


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
                source: dict | None = None, threads: int | None = None,
                done: dict | None = None,
                on_piece: Callable | None = None, stop=None):
    """Run the K chunks of an ``n``-frame sequence as Dask tasks on ``client`` and stitch them
    (``source``, ``threads``: the input's bag or video options and each chunk's threads, as
    :func:`run_chunk` takes them).
    ``done``: chunks already finished (index -> RunResult), not run again; ``on_piece(i,
    result)``: called as chunk i finishes; ``stop``: a
    :class:`~emse3_cli.interrupts.StopRequest`, checked while the chunks run (raises
    :class:`~emse3_cli.errors.Interrupted` after the finished chunks were handed over).

    Returns
    -------
    (RunResult, dict)   the stitched run and :func:`chunks_record`.

    Raises
    ------
    UserError   from a chunk (a bad image names its file), re-raised as it was.
    """
    from ..errors import Interrupted
    ranges = chunk_ranges(n, k)
    t0 = time.perf_counter()
    pieces: list = [(done or {}).get(i) for i in range(len(ranges))]
    pending = {i: client.submit(run_chunk, sequence, calib, gt, cfg, a, b, source, threads,
                                  pure=False)
               for i, (a, b) in enumerate(ranges) if pieces[i] is None}
    try:
        while pending:
            for i, f in list(pending.items()):
                if f.done():
                    pieces[i] = f.result()      # a chunk's UserError is raised here
                    del pending[i]
                    if on_piece is not None:
                        on_piece(i, pieces[i])
                    if on_chunk is not None:
                        on_chunk(sum(p is not None for p in pieces))
            if stop is not None and stop.requested and pending:
                raise Interrupted(stop.signum)
            if pending:
                time.sleep(0.05)
    except BaseException:
        client.cancel(list(pending.values()))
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
    (:func:`run_chunk`). Without ``client`` the run
    is resumable: the finished chunks are checkpointed and an interrupted run continues with
    ``emse3 run --resume OUT`` (module docstring); a batch's chunked run is not (the batch
    reruns it).

    Returns
    -------
    RunOutcome   the folder, written when it is returned, and its report
    """
    from pathlib import Path

    from ..io.output import prepare_output_dir
    from ..io.results import ResultWriter
    from ..io.open import open_sequence
    from ..pipeline.config import effective_config_path, load_run_config
    from .resume import absolute, launch_record
    from .run import report_sequence_notes, sequence_inputs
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
    launch = None if client is not None else {
        **launch_record("run", seq, sequence, calib, gt, [cfg]), "chunks": k,
        "scheduler": scheduler, "workers": workers}
    paths = [absolute(p) for p in (sequence, calib, gt)]
    return _chunked_job(seq, cfg, od, k, paths, client, scheduler, workers, reporter, launch, {},
                        threads)


def resume_any_run(out: str, reporter: Reporter = SILENT, threads: int | None = None):
    """``emse3 run --resume OUT``: an interrupted ``--chunks`` run by
    :func:`resume_chunked_run`, any other by :func:`emse3_cli.jobs.run.resume_run`; ``threads``:
    the run's (any: the results do not depend on it)."""
    from pathlib import Path

    from ..io.checkpoint import CHECKPOINT_NAME, load_checkpoint
    from ..io.output import reopen_output_dir
    from .run import resume_run
    folder = Path(out).expanduser()
    ckpt = folder / CHECKPOINT_NAME
    if ckpt.is_file():
        od = reopen_output_dir(folder, "run")     # an emse3 folder before its pickle is read
        launch, state = load_checkpoint(ckpt, "run")
        if launch.get("chunks"):
            return resume_chunked_run(folder, od, launch, state, reporter, threads)
    return resume_run(out, reporter, threads=threads)


def resume_chunked_run(folder, od, launch: dict, state: ChunkedState,
                       reporter: Reporter = SILENT, threads: int | None = None):
    """``emse3 run --resume OUT`` of an interrupted ``--chunks`` run: the chunks its checkpoint
    does not hold are run (on the scheduler or local workers it was started with) and all are
    stitched; the folder then equals an uninterrupted chunked run's."""
    from .resume import reopen_sequence
    seq, cfgs = reopen_sequence(launch, folder)
    k = int(launch["chunks"])
    if tuple(chunk_ranges(len(seq), k)) != tuple(tuple(r) for r in state.ranges):
        raise UserError(f"{shown(folder)}/resume.pkl: its chunks do not split this sequence "
                        "(start the run again with --overwrite)")
    reporter.line(f"emse3 {__version__} run --resume: {shown(seq.name)}, {len(state.pieces)} "
                  f"of {k} chunks done -> {shown(folder)}")
    paths = [launch["sequence"], launch["calib"], launch["gt"]]
    return _chunked_job(seq, cfgs[0], od, k, paths, None, launch.get("scheduler"),
                        launch.get("workers"), reporter, launch, dict(state.pieces), threads)


def _chunked_job(seq, cfg, od, k: int, paths: list, client, scheduler, workers,
                 reporter: Reporter, launch: dict | None, done: dict,
                 threads: int | None = None):
    """Run the chunks ``done`` lacks, stitch, write the folder ``od``; with ``launch`` each
    finished chunk is checkpointed and a signal leaves a resumable partial folder."""
    from contextlib import nullcontext

    from ..cluster import dask_client, n_local_workers
    from ..config import to_dict
    from ..errors import Interrupted
    from ..interrupts import StopRequest, signal_name
    from ..io.checkpoint import CHECKPOINT_NAME, Checkpointer
    from ..io.results import ResultWriter
    from .run import RunOutcome, finish_run, report_bridged_share, report_rectification
    meta = {"sequence": {"name": seq.name, "layout": seq.layout, "root": str(seq.root),
                         "frames": len(seq)}}
    ranges = tuple(chunk_ranges(len(seq), k))
    ckpt = (Checkpointer(od.file(CHECKPOINT_NAME), launch, 0.0) if launch is not None
            else None)
    hint = f"emse3 run --resume {shown(od.path)}"

    def on_piece(i, piece):
        done[i] = piece
        if ckpt is not None:
            ckpt.save(ChunkedState(ranges, dict(done)))

    writer = ResultWriter(od, to_dict(cfg), meta=meta)
    try:
        with StopRequest() as stop:
            ctx = (nullcontext(client) if client is not None else
                   dask_client(scheduler, None if scheduler else
                               n_local_workers(workers, min(k, n_local_workers(0)))))
            with ctx as cl, reporter.progress(ProgressSpec("run", "chunks"), k,
                                              len(done)) as task:
                result, chunks_rec = run_chunked(cl, paths[0], paths[1], paths[2], cfg,
                                                 len(seq), k, seq.timestamps,
                                                 on_chunk=lambda d: task.update(completed=d),
                                                 source=dict(seq.source_options), threads=threads,
                                                 done=done,
                                                 on_piece=on_piece,
                                                 stop=stop if ckpt is not None else None)
            for rec in result.frames:
                writer.frame(rec)
            rep = finish_run(seq, cfg, od, writer, result, "complete",
                             extra={"chunks": chunks_rec})
            if ckpt is not None:
                ckpt.remove()
        report_bridged_share(cfg, rep, reporter)
        report_rectification(rep, seq, reporter)
    except Interrupted as e:
        if ckpt is None:
            raise
        writer.close()
        ckpt.save(ChunkedState(ranges, dict(done)))
        writer.write_report({"interrupted_by": signal_name(e.signum), "resume": hint,
                             "chunks_done": sorted(done), "chunks_total": k}, "partial")
        raise Interrupted(e.signum, f"{signal_name(e.signum)}: {len(done)} of {k} chunks "
                          f"done and checkpointed in {shown(od.path)} (status partial); resume "
                          f"with: {hint}") from None
    except BaseException as e:
        writer.fail(shown(str(e)) if isinstance(e, UserError) else f"{type(e).__name__}: {e}")
        raise
    finally:
        writer.close()
    return RunOutcome(od.path, rep)
