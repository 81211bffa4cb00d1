"""The run job: a stereo sequence in, a self-describing run folder out (``emse3 run``).

Thin over :func:`emse3_cli.pipeline.run_trackers` (one tracker; ``compare`` and ``demo`` run
several in one pass through :func:`execute_runs`); the folder is written by
:class:`emse3_cli.io.results.ResultWriter` as the run goes, checkpointed, and left valid on a
signal (status partial) or an error (status failed). What the job tells goes through a
:class:`~emse3_cli.jobs.progress.Reporter`; it never prints.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from .. import __version__
from ..errors import RunFailed, UserError, shown
from .progress import SILENT, ProgressSpec, Reporter
from .resume import launch_record, reopen_sequence

__all__ = ["RunOutcome", "execute_run", "execute_runs", "resume_run", "check_bridged_share",
           "sequence_inputs", "report_sequence_notes", "skipped_files_line",
           "rectification_warning", "checkpoint_interval_s", "CHECKPOINT_INTERVAL_S"]

#: Least time between two checkpoints of a running pass, s (``EMSE3_CHECKPOINT_INTERVAL_S``
#: overrides it; 0 checkpoints every frame).
CHECKPOINT_INTERVAL_S = 10.0
#: report.json's rectification band_loss_share above which a run warns
RECTIFICATION_WARN_SHARE = 0.05


@dataclass(frozen=True, eq=False)
class RunOutcome:
    """A run folder the job has written: rows and poses as the run went, the final files
    (poses.txt, trajectory_tum.txt, covariances.npz, trajectory_top.png, report.json) at its
    end; nothing is left to write when it is returned.

    Attributes
    ----------
    out : Path   the folder
    report : dict   report.json's content, plus ``out`` (the folder as a string)
    """

    out: Path
    report: dict

    @property
    def bridged_share_exceeded(self) -> bool:
        """More frames than the config's ``max_bridged_share`` were bridged."""
        return bool(self.report.get("bridged_share_exceeded"))


def checkpoint_interval_s() -> float:
    """:data:`CHECKPOINT_INTERVAL_S`, or ``EMSE3_CHECKPOINT_INTERVAL_S`` when it is set."""
    import os
    v = os.environ.get("EMSE3_CHECKPOINT_INTERVAL_S")
    if v is None:
        return CHECKPOINT_INTERVAL_S
    try:
        x = float(v)
    except ValueError:
        x = -1.0
    if not x >= 0:
        raise UserError(f"EMSE3_CHECKPOINT_INTERVAL_S={v!r}: not a number of seconds >= 0 "
                        "(unset it, or give e.g. 10)")
    return x


def _calib_line(seq) -> str:
    c = seq.calib
    return (f"calibration: f {c.f:.4f} px, cx {c.cx:.4f} px, cy {c.cy:.4f} px, baseline "
            f"{c.baseline:.6f} m, size {c.width}x{c.height} px (from {shown(seq.calib_source)}"
            f"{', rectified by emse3' if seq.rectifier is not None else ''})")


def rectification_warning(rect: dict | None, calib_source) -> str | None:
    """The one-line warning for a stereo pair whose matches sit off the rectified row
    (report.json's ``rectification``), else None: when the epipolar band loses more than
    :data:`RECTIFICATION_WARN_SHARE` of the true matches at the measured median and spread, or
    when the median is beyond half the band. The second catches offsets near or beyond the
    band, where only the matches inside it are seen and the loss they imply is understated."""
    if not rect or rect.get("vertical_disparity_px") is None:
        return None
    med, band = rect["vertical_disparity_px"], rect["epipolar_band_px"]
    loss = rect["band_loss_share"]
    if loss <= RECTIFICATION_WARN_SHARE and abs(med) <= band / 2:
        return None
    return (f"the stereo matches lie {med:+.2f} px off the rectified row (y_l - y_r; spread "
            f"{rect['vertical_disparity_spread_px']:.2f} px) in a {band:g} px epipolar band, "
            f"which then loses at least {100 * loss:.0f} % of the true matches: check the "
            f"rectification of the calibration ({shown(calib_source)}) or widen "
            "matcher.epipolar_band_px")


def report_bridged_share(cfg, rep: dict, reporter: Reporter) -> None:
    """The loud warning of a run that bridged more frames than ``cfg.max_bridged_share``."""
    if not rep["bridged_share_exceeded"]:
        return
    reporter.alarm(f"{cfg.selector}: {rep['bridged_frames']} of the "
                   f"{rep['frames'] - 1} frames after the first ({100 * rep['bridged_share']:.0f} "
                   "%) were bridged with the constant-velocity prediction, more than "
                   f"max_bridged_share {cfg.max_bridged_share:g}: this trajectory is mostly "
                   "a guess")


def report_rectification(rep: dict, seq, reporter: Reporter) -> None:
    """:func:`rectification_warning` of a run's report, if any, as a warning."""
    w = rectification_warning(rep.get("rectification"), seq.calib_source)
    if w is not None:
        reporter.warning(w)


def report_sequence_notes(seq, reporter: Reporter) -> None:
    """The calibration line, its warnings and the input's notes (unpaired bag frames, ...)."""
    from ..io.calibration import calibration_warnings
    reporter.line(_calib_line(seq))
    for w in list(calibration_warnings(seq.calib, seq.calib_source)) + list(seq.notes):
        reporter.warning(w)
    line = skipped_files_line(seq)
    if line is not None:
        reporter.line(line)


def skipped_files_line(seq) -> str | None:
    """The one line telling how many operating-system and editor files (``Sequence.
    skipped_files``: ``._*``, ``.DS_Store``, ``Thumbs.db``, ...) the image folders held and
    were skipped (not frames), with the first one's name; None when there were none."""
    skipped = tuple(getattr(seq, "skipped_files", ()) or ())
    if not skipped:
        return None
    n = len(skipped)
    return (f"skipped {n} operating-system or editor file{'s' if n > 1 else ''} in the image "
            f"folders (not frames, e.g. {shown(skipped[0])}; listed in report.json)")


def sequence_inputs(seq, sequence: str, calib: str | None, config: str | None) -> list:
    """Every path a run on ``seq`` reads (for the output-overlap check): the sequence (folder,
    bag or video), a right video, the calibration, the config and a ground-truth file."""
    right = seq.source_options.get("right_video")
    gt = seq.gt_source if seq.gt_source and Path(seq.gt_source).exists() else None
    return [sequence, right, calib, config, gt]


def execute_run(sequence: str, *, calib: str | None = None, config_path: str | None = None,
                gt: str | None = None, out: str | None = None, selector: str | None = None,
                fast: bool = False, overwrite: bool = False, source: dict | None = None,
                cfg=None, on_progress=None, threads: int | None = None,
                reporter: Reporter = SILENT,
                window: int | None = None) -> RunOutcome:
    """Open, run, write: ``emse3 run``. Raises UserError for user mistakes.

    ``calib``, ``config_path``, ``gt``, ``selector``, ``fast``: as ``emse3 run``'s options;
    ``out``: the folder (default ``emse3_run/<sequence name>``). ``source``: the bag or video
    options of :func:`emse3_cli.io.open.open_sequence` (``left_topic``, ``right_topic``,
    ``gt_topic``, ``stamp_tolerance_s``, ``stereo_layout``, ``right_video``; None values
    ignored). ``cfg``: the resolved RunConfig to use instead of reading ``config_path``
    (``emse3 batch`` applies a manifest's overrides; ``config_path`` still counts as an input).
    ``on_progress``: called with the number of frames done after each frame (``batch``'s
    cluster-wide progress). ``threads``: the threads of the run (``--threads``; 1: strictly
    single-threaded, :func:`execute_runs`); None: the process's own.
    ``window``: ``--window K`` (``window.frames``; None: as configured).

    The output folder is checked before anything is written (:func:`prepare_output_dir`):
    ``overwrite`` replaces an earlier run's files there (only those). report.json says
    ``"status": "partial"`` while the run goes, ``"complete"`` at the end and ``"failed"`` when
    it stops on an error. More bridged frames than ``max_bridged_share`` raise the reporter's
    alarm and set ``bridged_share_exceeded``; the caller decides what that means
    (:func:`check_bridged_share`).

    Returns
    -------
    RunOutcome   the written folder and its report
    """
    from ..io.output import prepare_output_dir
    from ..io.results import ResultWriter
    from ..io.open import open_sequence
    from ..pipeline.config import effective_config_path, load_run_config
    if cfg is None:
        cfg = load_run_config(config_path, selector, fast, window)
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt, **(source or {}))
    outdir = Path(out) if out is not None else Path("emse3_run") / seq.name
    inputs = sequence_inputs(seq, sequence, calib, effective_config_path(config_path, fast))
    od = prepare_output_dir(outdir, "run", inputs, overwrite, writes=ResultWriter.FILES)
    reporter.line(f"emse3 {__version__} run: {shown(seq.name)} ({seq.layout}, {len(seq)} "
                  f"frames) -> {shown(outdir)}")
    report_sequence_notes(seq, reporter)
    reporter.line(f"selector {cfg.selector}, features {cfg.matcher.detector}, "
                  f"{cfg.hypotheses} hypotheses, ground truth: {shown(seq.gt_source or 'none')}"
                  + (f", window {cfg.window.frames} frames (not resumable)"
                     if cfg.window.frames else ""))
    launch = launch_record("run", seq, sequence, calib, gt, [cfg])
    return execute_runs(seq, [cfg], [od], reporter=reporter, checkpoint_dir=od, launch=launch,
                        resume_hint=f"emse3 run --resume {shown(outdir)}",
                        on_progress=on_progress, threads=threads)[0]


def resume_run(out: str, reporter: Reporter = SILENT, threads: int | None = None) -> RunOutcome:
    """``emse3 run --resume OUT``: continue an interrupted run from its checkpoint; returns the
    outcome (that of the finished run when there is nothing left to do). ``threads``: as
    :func:`execute_run`'s (the results do not depend on it, so it may differ from the start's)."""
    import json
    from ..io.checkpoint import CHECKPOINT_NAME, load_checkpoint
    from ..io.output import reopen_output_dir
    folder = Path(out).expanduser()
    od = reopen_output_dir(folder, "run")
    rep_path = folder / "report.json"
    try:
        rep = json.loads(rep_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        rep = {}
    if rep.get("status") == "complete" and not (folder / CHECKPOINT_NAME).exists():
        reporter.line(f"{shown(folder)}: the run is complete; nothing to resume")
        rep["out"] = str(folder)
        return RunOutcome(folder, rep)
    launch, state = load_checkpoint(folder / CHECKPOINT_NAME, "run")
    if launch.get("chunks"):
        raise UserError(f"{shown(folder)}: holds a chunked run (resume it with emse3 run "
                        "--resume, which is emse3_cli.jobs.chunked.resume_any_run)")
    seq, cfgs = reopen_sequence(launch, folder)
    reporter.line(f"emse3 {__version__} run --resume: {shown(seq.name)} from frame "
                  f"{state.next_frame} of {len(seq)} -> {shown(folder)}")
    return execute_runs(seq, cfgs, [od], reporter=reporter, checkpoint_dir=od, launch=launch,
                        resume=state, resume_hint=f"emse3 run --resume {shown(folder)}",
                        threads=threads)[0]


def execute_runs(seq, cfgs: list, ods: list, *, reporter: Reporter = SILENT,
                 checkpoint_dir=None, launch: dict | None = None, resume=None,
                 resume_hint: str = "", checkpoint_interval: float | None = None,
                 on_estimate=None, shared_offset: bool = False,
                 on_progress=None, threads: int | None = None) -> tuple[RunOutcome, ...]:
    """Run one or more configs over ``seq`` in one pass (shared front end,
    :func:`emse3_cli.pipeline.run_trackers`), each into its own prepared run folder
    (:class:`~emse3_cli.io.output.OutputDir`); returns each folder's :class:`RunOutcome`.

    Every folder is exactly what ``emse3 run`` writes, rows and poses written as the run goes;
    on an error every folder is marked failed.

    With ``checkpoint_dir`` (an OutputDir) and ``launch`` (how the run was started, see
    :mod:`emse3_cli.io.checkpoint`), a checkpoint is saved there every
    ``checkpoint_interval`` s (default :func:`checkpoint_interval_s`), on an error and on
    SIGINT / SIGTERM; the latter stop at the next
    frame boundary, write a valid partial result into every folder (report.json status
    ``partial``, the final files for the frames done) and raise
    :class:`~emse3_cli.errors.Interrupted` with ``resume_hint`` (the command that resumes).
    ``resume`` (a :class:`~emse3_cli.pipeline.PassState`) continues a checkpointed pass. ``on_estimate``: the read-only hook of
    :func:`~emse3_cli.pipeline.run_trackers` (``compare``'s so(3) figure); ``shared_offset``:
    the first config's disparity-offset estimate drives every run (``compare``);
    ``on_progress``: called with the number of frames done after each frame; ``threads``:
    OpenCV's and the BLAS threads during the pass (:func:`emse3_cli.allocator.limit_threads`),
    and with 1 no thread of the pass's own (:func:`~emse3_cli.pipeline.run_trackers`): a
    strictly single-threaded run; None: the process's settings and the configs' ``prefetch``
    (the results do not depend on it); ``reporter``: the progress bar and the warnings
    (:mod:`emse3_cli.jobs.progress`).
    """
    from ..allocator import limit_threads
    from ..config import to_dict
    from ..errors import Interrupted
    from ..interrupts import StopRequest, signal_name
    from ..io.checkpoint import CHECKPOINT_NAME, Checkpointer
    from ..io.results import ResultWriter
    from ..pipeline import run_trackers
    from ..pipeline.report import UNREADABLE
    writers = []
    meta = {"sequence": {"name": seq.name, "layout": seq.layout, "root": str(seq.root),
                         "frames": len(seq)}}
    reps = []
    ckpt = None
    if any(c.window.frames for c in cfgs):    # the window's smoother is not checkpointed:
        checkpoint_dir, resume_hint = None, ""   # not resumable (jobs.resume.refuse_windowed)
    if checkpoint_dir is not None:
        ckpt = Checkpointer(checkpoint_dir.file(CHECKPOINT_NAME), launch or {},
                            checkpoint_interval_s() if checkpoint_interval is None
                            else checkpoint_interval)
    done0 = 0 if resume is None else resume.next_frame
    stop = StopRequest()
    state: dict = {}
    try:
        with stop:
            for i, (cfg, od) in enumerate(zip(cfgs, ods)):
                recs = None if resume is None else resume.trackers[i]["records"]
                writers.append(ResultWriter(od, to_dict(cfg), meta=meta, records=recs))
            names = ", ".join(c.selector for c in cfgs)
            spec = ProgressSpec("run", names if len(cfgs) > 1 else "", "frames",
                                ("{fps} fps", "{status}"), remaining=True)
            with reporter.progress(spec, len(seq), done0, fps="-", status="") as task:
                nb0 = [] if resume is None else [sum(r.status == "bridged" for r in t["records"])
                                                 for t in resume.trackers]
                state.update(n=0, bridged=nb0 or [0] * len(cfgs), saved=None)
                last = len(cfgs) - 1

                def on_frame(i, rec):
                    writers[i].frame(rec)
                    if i == 0 and rec.reason.startswith(UNREADABLE):
                        reporter.warning(f"frame {rec.index}: {rec.reason[len(UNREADABLE):]}; "
                                         "bridged (listed in frames.csv and report.json)")
                    state["bridged"][i] += rec.status == "bridged"
                    if i != last:
                        return
                    state["n"] += 1
                    fps = state["n"] / max(time.perf_counter() - t_start, 1e-9)
                    nb = sum(state["bridged"])
                    task.update(advance=1, fps=f"{fps:.1f}",
                                status=f"{nb} bridged" if nb else "")
                    if on_progress is not None:
                        on_progress(done0 + state["n"])

                def on_boundary(k, make_state):
                    state["make"] = make_state
                    if stop.requested:
                        st = make_state()
                        state["saved"] = st
                        if ckpt is not None:
                            ckpt.save(st)
                        raise Interrupted(stop.signum)
                    if ckpt is not None and ckpt.maybe(make_state):
                        for w in writers:    # report.json says how far the run got
                            w.write_report({"checkpoint_frames": ckpt.frames_saved}, "partial")

                t_start = time.perf_counter()
                with limit_threads(threads):
                    results = run_trackers(seq, list(cfgs), on_frame=on_frame, resume=resume,
                                           on_boundary=on_boundary, on_estimate=on_estimate,
                                           shared_offset=shared_offset, threads=threads)
            for cfg, od, writer, result in zip(cfgs, ods, writers, results):
                reps.append(finish_run(seq, cfg, od, writer, result, "complete"))
            if ckpt is not None:
                ckpt.remove()
    except Interrupted as e:
        msg = _stop_partial(e, seq, cfgs, ods, writers, state.get("saved"), ckpt, resume_hint)
        raise Interrupted(e.signum, msg) from None
    except Exception as e:
        if ckpt is not None and state.get("make") is not None and not reps:
            try:
                ckpt.save(state["make"]())     # an error after a frame: resumable from there
            except Exception:
                pass
        for writer in writers[len(reps):]:
            try:
                writer.fail(shown(str(e)) if isinstance(e, UserError)
                            else f"{type(e).__name__}: {e}")
            except OSError:   # the full disk that stopped the run: its own error says why
                pass
        raise
    finally:
        for writer in writers:
            writer.close()
    if stop.requested:      # a signal during the final writes: they were finished first
        raise Interrupted(stop.signum, f"{signal_name(stop.signum)} after the last frame: "
                          f"{'; '.join(shown(od.path) for od in ods)} complete")
    for cfg, rep in zip(cfgs, reps):
        report_bridged_share(cfg, rep, reporter)
    if reps:              # the same stereo matches for every config of the pass: warn once
        report_rectification(reps[0], seq, reporter)
    return tuple(RunOutcome(Path(rep["out"]), rep) for rep in reps)


def _stop_partial(e, seq, cfgs, ods, writers, st, ckpt, resume_hint: str) -> str:
    """Leave every folder of a pass stopped by a signal valid (:func:`execute_runs`); returns
    the line that says so. ``st``: the pass's state saved at the frame boundary it stopped at
    (its partial results are written), or None (a second signal: report.json says how far the
    files and the checkpoint got)."""
    from ..interrupts import signal_name
    from ..pipeline import results_from_state
    where = "; ".join(shown(od.path) for od in ods)
    if st is not None:             # a clean stop at a frame boundary: the partial results
        for cfg, od, writer, result in zip(cfgs, ods, writers,
                                           results_from_state(seq, cfgs, st)):
            finish_run(seq, cfg, od, writer, result, "partial",
                       extra={"interrupted_by": signal_name(e.signum), "resume": resume_hint})
        msg = (f"{signal_name(e.signum)} after frame {st.next_frame - 1} of {len(seq)}: "
               f"{where} {'holds' if len(ods) == 1 else 'hold'} a valid partial result "
               f"(status partial, {st.next_frame} frames)")
    else:
        saved = ckpt.frames_saved if ckpt is not None else 0
        for writer in writers:     # how far the files and the checkpoint got
            writer.close()
            writer.write_report({"checkpoint_frames": saved,
                                 "interrupted_by": signal_name(e.signum),
                                 "resume": resume_hint if saved else ""}, "partial")
        msg = (f"{e}: {where} partial; the checkpoint covers {saved} frames"
               if saved else f"{e}: {where} partial, no checkpoint yet")
    if resume_hint and (st is not None or (ckpt is not None and ckpt.frames_saved)):
        msg += f"; resume with: {resume_hint}"
    return msg


def finish_run(seq, cfg, od, writer, result, status: str, extra: dict | None = None) -> dict:
    """The final files of one run folder (poses, covariances, top view, report.json ``status``)."""
    import numpy as np
    from ..pipeline import build_report
    from ..plots.run import trajectory_top_view
    od.claim("poses.txt", "trajectory_tum.txt", "covariances.npz", "trajectory_top.png")
    rep = build_report(result, seq)
    share = rep["bridged_frames"] / max(rep["frames"] - 1, 1)   # frame 0: not estimated
    rep.update(bridged_share=share, max_bridged_share=cfg.max_bridged_share,
               bridged_share_exceeded=bool(share > cfg.max_bridged_share), **(extra or {}))
    writer.finish(result)
    trajectory_top_view(result.poses, od.file("trajectory_top.png"), gt=seq.gt_poses,
                        bridged=np.array([f.status == "bridged" for f in result.frames]),
                        title=f"{shown(seq.name)}: {cfg.selector} ({cfg.matcher.detector})"
                              + (f", first {len(result.frames)} frames" if status == "partial"
                                 else ""))
    rep = writer.write_report(rep, status)
    rep["out"] = str(od.path)
    return rep


def check_bridged_share(reports: list[dict], allow_bridged: bool) -> None:
    """RunFailed (exit 1) when a run bridged more than its max_bridged_share, unless allowed."""
    bad = [r for r in reports if r.get("bridged_share_exceeded")]
    if bad and not allow_bridged:
        r = bad[0]
        raise RunFailed(f"{shown(r['out'])}: {r['bridged_frames']} of {r['frames'] - 1} frames "
                        f"({100 * r['bridged_share']:.0f} %) were bridged, more than "
                        f"max_bridged_share {r['max_bridged_share']:g} (check the images and the "
                        "calibration; pass --allow-bridged to accept the result)")
