"""The pass: one walk over a sequence for one or several trackers sharing the front end
(after a look-ahead over the first frames that sets the disparity offset, :func:`_look_ahead`).

:func:`run_trackers` loads, extracts and matches each frame once (:mod:`.frontend`; frame k+1
is prefetched in a worker thread while frame k is estimated), then every :class:`~.tracker.Tracker`
estimates its own motion from the same raw quads. :class:`PassState` is where a pass stands
after a finished frame, what ``--resume`` restores; :func:`results_from_state` the partial
results it holds. :func:`run_sequence` is the one-tracker pass ``emse3 run`` makes.

A frame whose images cannot be had mid-run (:class:`~emse3_cli.errors.FrameUnreadable`: a
truncated or empty file, a damaged bag message or video frame, an image of another size) does
not stop the pass: every tracker bridges it (:meth:`Tracker.unreadable`, reason
``unreadable: <the reader's message>``), and the next frame, having no previous features to
match, is bridged too (reason ``no features of frame k-1 (unreadable)``); the frame after that
is matched and estimated again. A damaged frame 0 is bridged from the identity the same way:
the trajectory's origin is then frame 1's camera (poses 0 and 1 both the identity).
No printing and no files here: progress goes through the ``on_frame`` callback.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Callable

from ..errors import FrameUnreadable
from ..features import FrameFeatures, carry_forward
from .config import RunConfig
from .frontend import frame_counts, load_and_extract, match_pair
from .report import FrameRecord, RunResult
from .tracker import Tracker

__all__ = ["PassState", "run_trackers", "run_sequence", "results_from_state"]


@dataclass(frozen=True, eq=False)
class PassState:
    """Where a pass over a sequence stands after a finished frame: what ``--resume`` restores.

    Attributes
    ----------
    next_frame : int   the first frame still to do (frames 0 .. next_frame-1 are done)
    prev_feat : FrameFeatures or None   frame next_frame-1's features (matched against the next
        frame; None when that frame was unreadable)
    trackers : list of dict   :meth:`Tracker.state` of each tracker, in config order
    front_ms : float   shared front-end time so far, ms
    wall_s : float   wall time of the pass so far, s
    """

    next_frame: int
    prev_feat: FrameFeatures
    trackers: list
    front_ms: float
    wall_s: float


_OFFSET_KEYS = ("estimate_disparity_offset", "disparity_offset_px", "disparity_offset_step_px",
                "disparity_offset_prior_sigma_px", "disparity_offset_max_px",
                "disparity_offset_min_disparity_px", "disparity_offset_max_depth_baselines",
                "disparity_offset_max_chi2_dof", "disparity_offset_lookahead_frames",
                "disparity_offset_segment_frames")


def _same_offset_settings(a: RunConfig, b: RunConfig) -> bool:
    return all(getattr(a, k) == getattr(b, k) for k in _OFFSET_KEYS)


def run_trackers(seq, configs: list[RunConfig],
                 on_frame: Callable[[int, FrameRecord], None] | None = None,
                 resume: PassState | None = None,
                 on_boundary: Callable[[int, Callable[[], PassState]], None] | None = None,
                 on_estimate: Callable | None = None,
                 shared_offset: bool = False, threads: int | None = None) -> list[RunResult]:
    """One pass over a sequence for several trackers (e.g. selectors) sharing the front end.

    Each frame is loaded, its features extracted and matched to frame k-1 once (with the
    matcher of ``configs[0]``; all configs must have the same ``matcher``), then every tracker
    (:class:`Tracker`) estimates its own motion from the same raw quad matches. A tracker's
    records equal those of ``run_sequence`` with its config alone, but for one thing: a matcher
    that starts its temporal tracks from a prediction (KLT, ``predict_tracks``) takes it from the
    first tracker's motion, so the others' records can differ slightly from their runs alone.

    Before frame 0, a tracker with ``disparity_offset_lookahead_frames`` N > 0 (and its own
    offset estimate) gets the offset its first N frames settle at (:func:`_look_ahead`, a first
    pass), so those frames are chained with it; a resumed pass does not look ahead again (its
    trackers' states hold the look-ahead).

    Parameters
    ----------
    seq : Sequence   (or any object with ``calib``, ``timestamps`` (N,), ``__len__`` and
        ``load(i) -> (left, right)`` uint8 (H, W))
    configs : list of RunConfig
    on_frame : callable(tracker index, FrameRecord), optional   called as each record is done
    resume : PassState, optional   continue after ``resume.next_frame - 1`` (a checkpoint of the
        same configs over the same sequence): the results equal those of an uninterrupted pass
    on_boundary : callable(k, state), optional   called after every tracker finished frame k,
        with a function returning the :class:`PassState` to continue from (for checkpoints);
        an exception it raises (an interrupt) ends the pass there
    on_estimate : callable(tracker index, k, estimate, hypotheses, landmarks, prior), optional
        read-only hook on every accepted estimate (:class:`Tracker`); results do not change
    shared_offset : bool   the first tracker's disparity-offset estimate (from its inliers) is
        the offset of every tracker whose offset settings equal its own; with it all of them
        triangulate the same landmarks and the hypothesis-based ones draw the same hypotheses,
        computed once per frame (the paper's comparison). Without it each tracker estimates
        its own offset, and landmarks and hypotheses are still computed once wherever the
        offsets agree (always, when the offset is fixed).
    threads : int, optional   1: the pass starts no thread (no prefetch, the left and right
        images detected one after the other, whatever ``prefetch`` and
        ``matcher.parallel_detect`` say; the caller sets OpenCV's and the BLAS threads,
        :func:`emse3_cli.allocator.limit_threads`); None or more: as the configs say. The
        results do not depend on it.

    Returns
    -------
    list of RunResult, one per config. With one config ``wall_s`` is the pass's wall time; with
    several it is the shared front end's time plus the tracker's own (what a run of that tracker
    alone would have taken, without the other trackers).
    """
    if not configs:
        raise ValueError("run_trackers needs at least one config")
    mc = configs[0].matcher
    if any(c.matcher != mc for c in configs[1:]):
        raise ValueError("trackers sharing a front end need the same matcher config")
    calib = seq.calib
    n = len(seq)
    windows = [_window(c, calib, n) for c in configs]
    if resume is not None and any(w is not None for w in windows):
        raise ValueError("a windowed pass (window.frames > 0) cannot be resumed")
    trackers = [Tracker(c, calib, n, _estimate_hook(on_estimate, i, windows[i]))
                for i, c in enumerate(configs)]
    follows = [shared_offset and i > 0 and _same_offset_settings(c, configs[0])
               for i, c in enumerate(configs)]
    prev_feat: FrameFeatures | None = None
    front_ms = 0.0
    start, wall0 = 0, 0.0
    run_t0 = time.perf_counter()
    ahead: dict = {}
    if resume is not None:
        if len(resume.trackers) != len(trackers):
            raise ValueError(f"checkpoint of {len(resume.trackers)} trackers, {len(trackers)} given")
        for tr, st in zip(trackers, resume.trackers):
            tr.restore(st)
        start, prev_feat = resume.next_frame, resume.prev_feat
        front_ms, wall0 = resume.front_ms, resume.wall_s
    else:
        ahead, front_ms = _look_ahead(seq, trackers, follows, mc, threads)

    def boundary(k: int, feat: FrameFeatures, front: float) -> None:
        if on_boundary is not None:
            on_boundary(k, lambda: PassState(k + 1, feat, [tr.state() for tr in trackers],
                                             front_ms + front,
                                             wall0 + time.perf_counter() - run_t0))

    walked = _walk(seq, trackers, follows, mc, start, n, prev_feat, on_frame, boundary, ahead,
                   windows=windows, threads=threads)
    front_ms += walked
    results = _results(trackers, seq.timestamps, wall0 + time.perf_counter() - run_t0, front_ms)
    return [r if w is None else smoothed(r, w) for r, w in zip(results, windows)]


def _walk(seq, trackers: list, follows: list, mc, start: int, stop: int,
          prev_feat: FrameFeatures | None, on_frame: Callable | None,
          boundary: Callable | None, ahead: dict | None = None,
          keep: dict | None = None, windows: list | None = None,
          threads: int | None = None) -> float:
    """Frames ``start`` .. ``stop``-1 through the front end and every tracker; returns the front
    end's time, ms. ``ahead``: frame -> (features, raw matches, epipolar count, load, extract,
    match ms) of a look-ahead whose front end did not depend on its trackers (descriptor
    kinds), used instead of doing it again; ``keep`` receives them. ``boundary(k, prev_feat,
    front ms so far)`` after every frame (checkpoints)."""
    ahead = ahead or {}
    windows = windows or [None] * len(trackers)
    prefetch = trackers[0].cfg.prefetch and threads != 1
    mc_front = replace(mc, parallel_detect=False) if threads == 1 else mc   # detection in line
    front_ms = 0.0

    def front(i: int):
        """Load and extract frame i: (features, load ms, extract ms); the FrameUnreadable
        instead of the features when the frame is unreadable."""
        a = time.perf_counter()
        try:
            return load_and_extract(seq, i, mc_front)
        except FrameUnreadable as e:
            return e, (time.perf_counter() - a) * 1e3, 0.0

    todo = [i for i in range(start, stop) if i not in ahead]   # ascending
    queued = 0                                                 # todo[queued]: in the worker
    # frame k+1 is loaded and extracted in a worker thread while frame k is estimated (OpenCV
    # releases the GIL); results are identical to the sequential order
    pool = ThreadPoolExecutor(max_workers=1) if prefetch and len(todo) > 1 else None
    nxt = pool.submit(front, todo[0]) if pool is not None else None
    tk = time.perf_counter()
    try:
        for k in range(start, stop):  # a loop over frames
            t: dict[str, float] = {}
            cached = ahead.get(k)
            if cached is not None:
                feat, t["load"], t["extract"] = cached[0], cached[3], cached[4]
            elif pool is not None:
                feat, t["load"], t["extract"] = nxt.result()     # frame todo[queued] == k
                queued += 1
                if queued < len(todo):
                    nxt = pool.submit(front, todo[queued])
            else:
                feat, t["load"], t["extract"] = front(k)
            ts = float(seq.timestamps[k])
            bad = isinstance(feat, FrameUnreadable)
            if bad or (k > 0 and prev_feat is None):   # no matches to be had: bridged
                why = (f"unreadable: {feat}" if bad
                       else f"no features of frame {k - 1} (unreadable)")
                feat = None if bad else feat
                now = time.perf_counter()
                t["total"] = (now - tk) * 1e3
                front_ms += t["total"]
                tk = now
                counts = frame_counts(feat) if feat is not None else {}
                for i, tr in enumerate(trackers):
                    rec = tr.unreadable(k, ts, why, counts, dict(t))
                    if on_frame is not None:
                        on_frame(i, rec)
                prev_feat = feat
                if boundary is not None:
                    boundary(k, feat, front_ms)
                continue
            counts = frame_counts(feat)
            if k == 0:
                now = time.perf_counter()
                t["total"] = (now - tk) * 1e3
                front_ms += t["total"]
                tk = now
                for i, tr in enumerate(trackers):
                    rec = tr.first(ts, counts, dict(t))
                    if on_frame is not None:
                        on_frame(i, rec)
                prev_feat = feat
                if keep is not None:
                    keep[k] = (feat, None, None, t["load"], t["extract"], 0.0)
                if boundary is not None:
                    boundary(k, feat, front_ms)
                continue
            t2 = time.perf_counter()
            if cached is not None:
                raw_matches, n_off_row, t["match"] = cached[1], cached[2], cached[5]
            else:
                # the matcher's prediction is the first tracker's (predict_tracks)
                raw_matches, n_off_row = match_pair(prev_feat, feat, mc,
                                                    trackers[0].matcher_prediction())
            if keep is not None:
                keep[k] = (feat, raw_matches, n_off_row, t["load"], t["extract"],
                           (time.perf_counter() - t2) * 1e3)
            if n_off_row is not None:
                counts["n_epipolar_rejected"] = n_off_row
            now = time.perf_counter()
            if cached is None:
                t["match"] = (now - t2) * 1e3
            t["front"] = (now - tk) * 1e3        # wall time since the previous frame's end
            front_ms += t["front"]
            cache: dict = {}                     # landmarks and hypotheses of this frame
            lead = trackers[0]                   # its offset as it stands before frame k
            lead_offset = lead.offset_in_use() if any(follows) else None
            for i, tr in enumerate(trackers):
                rec = tr.step(k, ts, raw_matches, counts, dict(t), shared=cache,
                              offset=lead_offset if follows[i] else None)
                if windows[i] is not None:
                    windows[i].add_frame(k, rec.motion, rec.motion_cov)
                if on_frame is not None:
                    on_frame(i, rec)
            tk = time.perf_counter()
            prev_feat = carry_forward(feat, raw_matches, mc)   # feat, or tracks going on
            if boundary is not None:
                boundary(k, prev_feat, front_ms)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return front_ms


def _look_ahead(seq, trackers: list, follows: list, mc,
                threads: int | None = None) -> tuple[dict, float]:
    """The disparity offset from the first frames, before chaining
    (``disparity_offset_lookahead_frames`` N > 0, with ``estimate_disparity_offset``, for each
    tracker with its own estimate): a first pass of fresh trackers over frames 0 .. N-1 learns
    the offset online, then each tracker starts from that evidence (:meth:`Tracker.hold_offset`):
    its frames 0 .. N-1 are chained with the offset settled at N (the early frames are solved
    again with it, their evidence counted once) and it learns on from frame N.

    Returns the first pass's front end per frame (for :func:`_walk`'s ``ahead``) when it does
    not depend on the trackers (descriptor kinds; KLT's tracks start from a tracker's motion
    prediction and are made again), and its front-end time, ms."""
    need = [i for i, tr in enumerate(trackers) if not follows[i]
            and tr.cfg.estimate_disparity_offset and tr.cfg.disparity_offset_lookahead_frames > 0]
    if not need:
        return {}, 0.0
    n = len(seq)
    until = {i: min(trackers[i].cfg.disparity_offset_lookahead_frames, n) for i in need}
    first = [Tracker(trackers[i].cfg, seq.calib, n) for i in need]
    settled: dict = {}

    def snapshot(k: int, feat, front: float) -> None:
        for j, i in enumerate(need):
            if until[i] == k + 1:
                settled[i] = first[j].offset.state()

    keep = {} if mc.detector != "klt" else None
    front_ms = _walk(seq, first, [False] * len(first), mc, 0, max(until.values()), None, None,
                     snapshot, None, keep, threads=threads)
    for i in need:
        trackers[i].hold_offset(settled[i], until[i])
    return keep or {}, front_ms


def _window(cfg: RunConfig, calib, n: int):
    """The tracker's window smoother (:mod:`.window`), None when ``window.frames`` is 0."""
    if cfg.window.frames == 0:
        return None
    from .window import WindowSmoother
    return WindowSmoother(cfg.window, calib, n)


def _estimate_hook(on_estimate: Callable | None, i: int, window) -> Callable | None:
    """Tracker i's ``on_estimate``: the pass's hook and, with a window, its observations."""
    if window is None:
        return None if on_estimate is None else (lambda *a: on_estimate(i, *a))
    from .window import FrameObservations

    def hook(k, est, hyps, lms, prior):
        window.observe(FrameObservations.from_landmarks(lms, est.inliers))
        if on_estimate is not None:
            on_estimate(i, k, est, hyps, lms, prior)
    return hook


def smoothed(result: RunResult, window) -> RunResult:
    """``result`` with the window's poses (each as it left the window; pose_covs stay the
    chained frame-to-frame ones) and its marginal motion covariances (``window_motion_covs``)."""
    from dataclasses import replace
    poses, covs = window.finish(len(result.poses))
    return replace(result, poses=poses, window_motion_covs=covs, window=window.summary())


def _results(trackers: list, timestamps, wall_s: float, front_ms: float) -> list[RunResult]:
    """Each tracker's RunResult; with one tracker ``wall_s`` is its wall time, with several the
    shared front end's time plus its own (what a run of that tracker alone would have taken)."""
    if len(trackers) == 1:
        return [trackers[0].result(timestamps, wall_s)]
    return [tr.result(timestamps, (front_ms + tr.own_ms) * 1e-3) for tr in trackers]


def run_sequence(seq, config: RunConfig = RunConfig(),
                 on_frame: Callable[[FrameRecord], None] | None = None) -> RunResult:
    """Estimate the trajectory of a stereo sequence (module docstring): :func:`run_trackers`
    with one tracker.

    Parameters
    ----------
    seq : emse3_cli.io.sequence.Sequence   (or any object with ``calib``, ``timestamps`` (N,),
        ``__len__`` and ``load(i) -> (left, right)`` uint8 (H, W))
    config : RunConfig
    on_frame : callable, optional   called with each :class:`FrameRecord` as soon as it is done
        (for writing results as they go and for progress)

    Returns
    -------
    RunResult   one record per frame; poses and covariances finite everywhere.

    Raises
    ------
    UserError   from the matcher (size mismatch); an unreadable frame is bridged (module
        docstring), not raised.
    """
    cb = None if on_frame is None else (lambda i, rec: on_frame(rec))
    return run_trackers(seq, [config], cb)[0]


def results_from_state(seq, configs: list[RunConfig], state: PassState) -> list[RunResult]:
    """The (partial) results a checkpointed pass holds: frames 0 .. next_frame-1 of each tracker."""
    trackers = []
    for cfg, st in zip(configs, state.trackers):
        trackers.append(Tracker(cfg, seq.calib, len(seq)))
        trackers[-1].restore(st)
    return _results(trackers, seq.timestamps, state.wall_s, state.front_ms)
