"""``emse3 run``: a stereo sequence folder in, a self-describing result folder out.

Thin over :func:`emse3_cli.pipeline.run_trackers` (one tracker; ``compare`` and ``demo`` run
several in one pass through :func:`execute_runs`); the folder is written by
:class:`emse3_cli.io.results.ResultWriter` as the run goes. Logs and progress on stderr, the
summary table on stdout.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .. import __version__
from ..errors import RunFailed, UserError, shown

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console
    from rich.table import Table

REPO_ROOT = Path(__file__).resolve().parents[2]
#: Least time between two checkpoints of a running pass, s (``EMSE3_CHECKPOINT_INTERVAL_S``
#: overrides it; 0 checkpoints every frame).
CHECKPOINT_INTERVAL_S = 10.0


def checkpoint_interval_s() -> float:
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


def load_run_config(config_path: str | None, selector: str | None, fast: bool):
    """RunConfig from code defaults or a YAML (``--config``), then ``--fast`` and ``--selector``
    (:func:`emse3_cli.run_config.load_run_config`, imported here on use: start-up time)."""
    from ..pipeline.config import load_run_config as _load
    return _load(config_path, selector, fast)


def _calib_line(seq) -> str:
    c = seq.calib
    return (f"calibration: f {c.f:.4f} px, cx {c.cx:.4f} px, cy {c.cy:.4f} px, baseline "
            f"{c.baseline:.6f} m, size {c.width}x{c.height} px (from {shown(seq.calib_source)}"
            f"{', rectified by emse3' if seq.rectifier is not None else ''})")


def _summary_table(rep: dict) -> Table:
    from rich.table import Table
    t = Table(title=f"emse3 run: {shown(rep.get('sequence', {}).get('name', ''))} "
                    f"({rep['selector']}, {rep['detector']})")
    t.add_column("figure")
    t.add_column("value", justify="right")

    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    t.add_row("frames (bridged)", f"{rep['frames']} ({rep['bridged_frames']})")
    t.add_row("distance travelled (est.)", f"{rep['distance_m']:.3f} m")
    t.add_row("loop closure error", f"{rep['loop_closure_error_m']:.3f} m "
                                    f"({f(rep['loop_closure_error_pct'], '.2f')} %)")
    t.add_row("speed", f"{rep['fps']:.2f} frames/s")
    r = rep.get("rectification") or {}
    if r.get("vertical_disparity_px") is not None:
        t.add_row("vertical disparity y_l - y_r", f"{r['vertical_disparity_px']:+.2f} px "
                  f"(spread {r['vertical_disparity_spread_px']:.2f} px)")
    if r.get("epipolar_rejected_share") is not None:
        t.add_row("quads off their row (dropped)", f"{100 * r['epipolar_rejected_share']:.1f} %")
    g = rep.get("gt")
    if g:
        t.add_section()
        t.add_row("end-point error", f"{g['end_point_error_m']:.3f} m "
                                     f"({f(g['end_point_error_pct'], '.3f')} %)")
        t.add_row("RPE trans / rot RMSE", f"{f(g['rpe_trans_rmse_m'], '.4f')} m / "
                                          f"{f(g['rpe_rot_rmse_deg'], '.4f')} deg")
        t.add_row("ATE RMSE (no alignment)", f"{g['ate_rmse_m']:.3f} m")
        t.add_row("KITTI t_err / r_err", f"{f(g['kitti_t_err_pct'], '.3f')} % / "
                                         f"{f(g['kitti_r_err_deg_per_100m'], '.4f')} deg/100m")
    return t


#: report.json's rectification band_loss_share above which ``emse3 run`` warns
RECTIFICATION_WARN_SHARE = 0.05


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


def print_bridged_warning(cfg, rep: dict, err: Console) -> None:
    """The loud warning of a run that bridged more frames than ``cfg.max_bridged_share``."""
    if not rep["bridged_share_exceeded"]:
        return
    err.rule("[bold red]WARNING[/]", style="red")
    err.print(f"emse3: warning: {cfg.selector}: {rep['bridged_frames']} of the "
              f"{rep['frames'] - 1} frames after the first ({100 * rep['bridged_share']:.0f} %) "
              "were bridged with the constant-velocity prediction, more than "
              f"max_bridged_share {cfg.max_bridged_share:g}: this trajectory is mostly "
              "a guess", style="bold red", markup=False, highlight=False, soft_wrap=True)
    err.rule(style="red")


def print_rectification_warning(rep: dict, seq, err: Console) -> None:
    """Print :func:`rectification_warning` of a run's report, if any, as one line."""
    w = rectification_warning(rep.get("rectification"), seq.calib_source)
    if w is not None:
        err.print(f"emse3: warning: {w}", style="bold yellow", markup=False, highlight=False,
                  soft_wrap=True)


def effective_config_path(config_path: str | None, fast: bool) -> str | None:
    """The YAML a run reads (:func:`emse3_cli.run_config.effective_config_path`)."""
    from ..pipeline.config import effective_config_path as _effective
    return _effective(config_path, fast)


def execute_run(sequence: str, calib: str | None, config_path: str | None, gt: str | None,
                out: str | None, selector: str | None, fast: bool, err: Console,
                overwrite: bool = False, source: dict | None = None, cfg=None,
                on_progress=None) -> dict:
    """Open, run, write; returns the report dict. Raises UserError for user mistakes.

    ``source``: the bag or video options of :func:`emse3_cli.io.sequences.open_sequence`
    (``left_topic``, ``right_topic``, ``gt_topic``, ``stamp_tolerance_s``, ``stereo_layout``,
    ``right_video``; None values ignored). ``cfg``: the resolved RunConfig to use instead of
    reading ``config_path`` (``emse3 batch`` applies a manifest's overrides; ``config_path``
    still counts as an input). ``on_progress``: called with the number of frames done after
    each frame (``batch``'s cluster-wide progress).

    The output folder is checked before anything is written (:func:`prepare_output_dir`):
    ``overwrite`` replaces an earlier run's files there (only those). report.json says
    ``"status": "partial"`` while the run goes, ``"complete"`` at the end and ``"failed"`` when
    it stops on an error. More bridged frames than ``max_bridged_share`` print a loud warning and
    set ``bridged_share_exceeded``; the caller decides the exit code (:func:`enforce_bridged_share`).
    """
    from ..io.output import prepare_output_dir
    from ..io.results import ResultWriter
    from ..io.open import open_sequence
    if cfg is None:
        cfg = load_run_config(config_path, selector, fast)
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt, **(source or {}))
    outdir = Path(out) if out is not None else Path("emse3_run") / seq.name
    inputs = sequence_inputs(seq, sequence, calib, effective_config_path(config_path, fast))
    od = prepare_output_dir(outdir, "run", inputs, overwrite, writes=ResultWriter.FILES)
    err.print(f"emse3 {__version__} run: {shown(seq.name)} ({seq.layout}, {len(seq)} frames) -> "
              f"{shown(outdir)}", markup=False, highlight=False)
    print_sequence_notes(seq, err)
    err.print(f"selector {cfg.selector}, features {cfg.matcher.detector}, "
              f"{cfg.hypotheses} hypotheses, ground truth: {shown(seq.gt_source or 'none')}",
              markup=False)
    launch = launch_record("run", seq, sequence, calib, gt, [cfg])
    return execute_runs(seq, [cfg], [od], err, checkpoint_dir=od, launch=launch,
                        resume_hint=f"emse3 run --resume {shown(outdir)}",
                        on_progress=on_progress)[0]


def execute_chunked_run(sequence: str, calib: str | None, config_path: str | None,
                        gt: str | None, out: str | None, selector: str | None, fast: bool,
                        err: Console, overwrite: bool = False, *, chunks: int, cfg=None,
                        client=None, scheduler: str | None = None,
                        workers: int | None = None, source: dict | None = None) -> dict:
    """``emse3 run --chunks K``: the sequence split into K overlapping frame ranges run as
    parallel Dask tasks and chained (:mod:`emse3_cli.chunks`), written as the folder
    ``emse3 run`` writes (report.json adds ``chunks``: ranges, seams, each chunk's wall time).

    ``client``: a Dask client to use (``batch`` passes its worker's); else one is made for
    ``scheduler`` or a LocalCluster of ``workers`` (default: K, at most the cores). ``source``:
    the bag or video options, as :func:`execute_run` takes them (the chunks reopen the input
    with them on the workers). Not resumable: an interrupted chunked run is run again with
    ``--overwrite``.
    """
    from contextlib import nullcontext

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..chunks import chunk_ranges, run_chunked
    from ..cluster import dask_client, n_local_workers
    from ..config import to_dict
    from ..io.output import prepare_output_dir
    from ..io.results import ResultWriter
    from ..io.open import open_sequence
    if cfg is None:
        cfg = load_run_config(config_path, selector, fast)
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt, **(source or {}))
    if len(seq) < 2:
        raise UserError(f"{shown(sequence)}: {len(seq)} frame; --chunks needs at least 2")
    outdir = Path(out) if out is not None else Path("emse3_run") / seq.name
    inputs = sequence_inputs(seq, sequence, calib, effective_config_path(config_path, fast))
    od = prepare_output_dir(outdir, "run", inputs, overwrite, writes=ResultWriter.FILES)
    k = len(chunk_ranges(len(seq), chunks))
    err.print(f"emse3 {__version__} run: {shown(seq.name)} ({seq.layout}, {len(seq)} frames) -> "
              f"{shown(outdir)} in {k} chunks", markup=False, highlight=False)
    print_sequence_notes(seq, err)
    meta = {"sequence": {"name": seq.name, "layout": seq.layout, "root": str(seq.root),
                         "frames": len(seq)}}
    writer = ResultWriter(od, to_dict(cfg), meta=meta)
    absolute = [_absolute(p) for p in (sequence, calib, gt)]
    try:
        ctx = (nullcontext(client) if client is not None else
               dask_client(scheduler, None if scheduler else n_local_workers(workers, min(k, n_local_workers(0)))))
        with ctx as cl, Progress(TextColumn("[bold]run[/] chunks"), BarColumn(),
                                 MofNCompleteColumn(), TimeElapsedColumn(), console=err) as prog:
            task = prog.add_task("chunks", total=k)
            result, chunks_rec = run_chunked(cl, absolute[0], absolute[1], absolute[2], cfg,
                                             len(seq), k, seq.timestamps,
                                             on_chunk=lambda d: prog.update(task, completed=d),
                                             source=dict(seq.source_options))
        for rec in result.frames:
            writer.frame(rec)
        rep = _finish_run(seq, cfg, od, writer, result, "complete", extra={"chunks": chunks_rec})
        print_bridged_warning(cfg, rep, err)
        print_rectification_warning(rep, seq, err)
    except BaseException as e:
        writer.fail(shown(str(e)) if isinstance(e, UserError) else f"{type(e).__name__}: {e}")
        raise
    finally:
        writer.close()
    return rep


def sequence_inputs(seq, sequence: str, calib: str | None, config: str | None) -> list:
    """Every path a run on ``seq`` reads (for the output-overlap check): the sequence (folder,
    bag or video), a right video, the calibration, the config and a ground-truth file."""
    right = seq.source_options.get("right_video")
    gt = seq.gt_source if seq.gt_source and Path(seq.gt_source).exists() else None
    return [sequence, right, calib, config, gt]


def print_sequence_notes(seq, err: Console) -> None:
    """The calibration line, its warnings and the input's notes (unpaired bag frames, ...)."""
    from ..io.calibration import calibration_warnings
    err.print(_calib_line(seq), markup=False, highlight=False)
    for w in list(calibration_warnings(seq.calib, seq.calib_source)) + list(seq.notes):
        err.print(f"emse3: warning: {w}", style="bold yellow", markup=False, highlight=False,
                  soft_wrap=True)


def launch_record(command: str, seq, sequence: str, calib: str | None, gt: str | None,
                  cfgs: list) -> dict:
    """How a run was started, for its checkpoint (:mod:`emse3_cli.io.checkpoint`): absolute
    input paths, the frame source's options (bag topics, video layout), every resolved config,
    the frame count, the frame times' digest and the calibration values."""
    from ..config import to_dict
    return {"command": command, "sequence": _absolute(sequence), "calib": _absolute(calib),
            "gt": _absolute(gt), "source": dict(seq.source_options),
            "configs": [to_dict(cfg) for cfg in cfgs], "frames": len(seq),
            "times_sha256": _times_digest(seq), "calib_values": _calib_values(seq.calib)}


def _absolute(p) -> str | None:
    """A given path as an absolute string (None stays None)."""
    return None if p is None else str(Path(p).expanduser().resolve())


def _times_digest(seq) -> str:
    """SHA-256 of the frame times (float64 bytes): another recording of the same length and
    calibration is told apart."""
    import hashlib
    import numpy as np
    return hashlib.sha256(np.ascontiguousarray(seq.timestamps, np.float64).tobytes()).hexdigest()


def _calib_values(c) -> list:
    """The rectified calibration as plain numbers (f, cx, cy, baseline, width, height)."""
    return [float(c.f), float(c.cx), float(c.cy), float(c.baseline), int(c.width), int(c.height)]


def reopen_sequence(launch: dict, where: Path):
    """Open the sequence of a checkpoint's launch record again and check it did not change.

    Returns (sequence, configs). Raises UserError naming ``where`` when the frames or the
    calibration differ from those the run started with.
    """
    from ..config import from_dict
    from ..io.open import open_sequence
    from ..pipeline.config import RunConfig
    seq = open_sequence(launch["sequence"], calib_path=launch["calib"], gt_path=launch["gt"],
                        **launch.get("source", {}))
    if (len(seq) != launch["frames"] or _calib_values(seq.calib) != list(launch["calib_values"])
            or launch.get("times_sha256", _times_digest(seq)) != _times_digest(seq)):
        raise UserError(f"{shown(launch['sequence'])}: has changed since the run in "
                        f"{shown(where)} started ({launch['frames']} frames then, {len(seq)} "
                        "now, or other frame times or another calibration); start it again "
                        "with --overwrite")
    cfgs = [from_dict(RunConfig, d, where=f"{where}/resume.pkl") for d in launch["configs"]]
    return seq, cfgs


def resume_run(out: str, err: Console) -> dict:
    """``emse3 run --resume OUT``: continue an interrupted run from its checkpoint; returns the
    report (that of the finished run when there is nothing left to do)."""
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
        err.print(f"{shown(folder)}: the run is complete; nothing to resume", markup=False,
                  highlight=False)
        rep["out"] = str(folder)
        return rep
    launch, state = load_checkpoint(folder / CHECKPOINT_NAME, "run")
    seq, cfgs = reopen_sequence(launch, folder)
    err.print(f"emse3 {__version__} run --resume: {shown(seq.name)} from frame "
              f"{state.next_frame} of {len(seq)} -> {shown(folder)}", markup=False,
              highlight=False)
    return execute_runs(seq, cfgs, [od], err, checkpoint_dir=od, launch=launch, resume=state,
                        resume_hint=f"emse3 run --resume {shown(folder)}")[0]


def execute_runs(seq, cfgs: list, ods: list, err: Console, *, checkpoint_dir=None,
                 launch: dict | None = None, resume=None, resume_hint: str = "",
                 checkpoint_interval: float | None = None, on_estimate=None,
                 shared_offset: bool = False, on_progress=None) -> list[dict]:
    """Run one or more configs over ``seq`` in one pass (shared front end,
    :func:`emse3_cli.pipeline.run_trackers`), each into its own prepared run folder
    (:class:`~emse3_cli.io.output.OutputDir`); returns the reports.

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
    ``on_progress``: called with the number of frames done after each frame.
    """
    from ..config import to_dict
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)
    from ..errors import Interrupted
    from ..interrupts import StopRequest, signal_name
    from ..io.checkpoint import CHECKPOINT_NAME, Checkpointer
    from ..io.results import ResultWriter
    from ..pipeline import results_from_state, run_trackers
    writers = []
    meta = {"sequence": {"name": seq.name, "layout": seq.layout, "root": str(seq.root),
                         "frames": len(seq)}}
    reps = []
    ckpt = None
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
            with Progress(TextColumn(f"[bold]run[/] {names if len(cfgs) > 1 else ''}"),
                          BarColumn(), MofNCompleteColumn(), TextColumn("frames"),
                          TextColumn("{task.fields[fps]} fps"),
                          TextColumn("{task.fields[status]}"), TimeElapsedColumn(),
                          TimeRemainingColumn(), console=err) as prog:
                task = prog.add_task("run", total=len(seq), completed=done0, fps="-", status="")
                nb0 = [] if resume is None else [sum(r.status == "bridged" for r in t["records"])
                                                 for t in resume.trackers]
                state.update(n=0, bridged=nb0 or [0] * len(cfgs), saved=None)
                last = len(cfgs) - 1

                def on_frame(i, rec):
                    writers[i].frame(rec)
                    state["bridged"][i] += rec.status == "bridged"
                    if i != last:
                        return
                    state["n"] += 1
                    fps = state["n"] / max(time.perf_counter() - t_start, 1e-9)
                    nb = sum(state["bridged"])
                    prog.update(task, advance=1, fps=f"{fps:.1f}",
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
                results = run_trackers(seq, list(cfgs), on_frame=on_frame, resume=resume,
                                       on_boundary=on_boundary, on_estimate=on_estimate,
                                       shared_offset=shared_offset)
            for cfg, od, writer, result in zip(cfgs, ods, writers, results):
                reps.append(_finish_run(seq, cfg, od, writer, result, "complete"))
            if ckpt is not None:
                ckpt.remove()
    except Interrupted as e:
        st = state.get("saved")
        where = "; ".join(shown(od.path) for od in ods)
        if st is not None:             # a clean stop at a frame boundary: the partial results
            for cfg, od, writer, result in zip(cfgs, ods, writers,
                                               results_from_state(seq, cfgs, st)):
                _finish_run(seq, cfg, od, writer, result, "partial",
                            extra={"interrupted_by": signal_name(e.signum),
                                   "resume": resume_hint})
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
        raise Interrupted(e.signum, msg) from None
    except Exception as e:
        if ckpt is not None and state.get("make") is not None and not reps:
            try:
                ckpt.save(state["make"]())     # an error after a frame: resumable from there
            except Exception:
                pass
        for writer in writers[len(reps):]:
            writer.fail(shown(str(e)) if isinstance(e, UserError) else f"{type(e).__name__}: {e}")
        raise
    finally:
        for writer in writers:
            writer.close()
    if stop.requested:      # a signal during the final writes: they were finished first
        raise Interrupted(stop.signum, f"{signal_name(stop.signum)} after the last frame: "
                          f"{'; '.join(shown(od.path) for od in ods)} complete")
    for cfg, rep in zip(cfgs, reps):
        print_bridged_warning(cfg, rep, err)
    if reps:              # the same stereo matches for every config of the pass: warn once
        print_rectification_warning(reps[0], seq, err)
    return reps


def _finish_run(seq, cfg, od, writer, result, status: str, extra: dict | None = None) -> dict:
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


def resume_alone(what: str, **given) -> None:
    """click.UsageError unless ``--resume`` came alone: it continues ``what`` as it was
    started. ``given``: option name (``_`` for ``-``; upper case for an argument) -> value
    (None or False when not given)."""
    named = [n if n.isupper() else "--" + n.replace("_", "-")
             for n, v in given.items() if not (v is None or v is False or v == ())]
    if named:
        raise click.UsageError(f"--resume OUT continues {what} as it was started; drop "
                               f"{', '.join(named)}")


def enforce_bridged_share(reports: list[dict], allow_bridged: bool) -> None:
    """RunFailed (exit 1) when a run bridged more than its max_bridged_share, unless allowed."""
    bad = [r for r in reports if r.get("bridged_share_exceeded")]
    if bad and not allow_bridged:
        r = bad[0]
        raise RunFailed(f"{shown(r['out'])}: {r['bridged_frames']} of {r['frames'] - 1} frames "
                        f"({100 * r['bridged_share']:.0f} %) were bridged, more than "
                        f"max_bridged_share {r['max_bridged_share']:g} (check the images and the "
                        "calibration; pass --allow-bridged to accept the result)")


def print_summary(rep: dict, err: Console) -> None:
    from rich.console import Console
    out_console = Console()
    if not out_console.is_terminal:
        out_console = Console(width=110)
    out_console.print(_summary_table(rep))
    for b in rep.get("bridged", [])[:10]:
        err.print(f"[yellow]frame {b['frame']} bridged[/]: {b['reason']}")
    err.print(f"wrote {shown(rep['out'])}", markup=False, highlight=False)


#: Options `run` shares with `compare` (one definition, one help text).
CALIB_OPTION = click.option(
    "--calib", type=click.Path(dir_okay=False), default=None,
    help="emse3 calibration YAML replacing the dataset's (see configs/calib_*.yaml).")
GT_OPTION = click.option(
    "--gt", type=click.Path(dir_okay=False), default=None,
    help="Ground truth (KITTI poses or TUM) to score against; found automatically for KITTI "
         "odometry and EuRoC when present.")
#: --overwrite, shared by every command that writes a result folder.
OVERWRITE_OPTION = click.option(
    "--overwrite", is_flag=True, default=False,
    help="Replace an earlier emse3 result in the output folder (only the files emse3 wrote, "
         "listed in its .emse3.json), or write into a non-empty folder beside its files "
         "(never replacing them).")


def source_options(func):
    """The bag and video options `run` and `compare` share (one definition, one help text)."""
    opts = [
        click.option("--left-topic", default=None, metavar="TOPIC",
                     help="Bag: the left camera's image topic (sensor_msgs/Image or "
                          "CompressedImage) [default: detected; the image topics are listed "
                          "when it is ambiguous]."),
        click.option("--right-topic", default=None, metavar="TOPIC",
                     help="Bag: the right camera's image topic [default: detected]."),
        click.option("--gt-topic", default=None, metavar="TOPIC",
                     help="Bag: ground truth from a pose topic (geometry_msgs/PoseStamped, "
                          "PoseWithCovarianceStamped, TransformStamped or nav_msgs/Odometry: "
                          "the left camera's pose), associated by header stamp."),
        click.option("--stamp-tolerance", "stamp_tolerance_s", type=float, default=None,
                     metavar="S", help="Bag: largest difference of a left and a right header "
                     "stamp paired into one stereo frame, seconds [default: 0.005]."),
        click.option("--stereo-layout", type=click.Choice(["side-by-side", "top-bottom"]),
                     default=None, help="Video: both cameras in each frame, the left camera in "
                     "the left (side-by-side) or top (top-bottom) half; needs --calib."),
        click.option("--right-video", type=click.Path(dir_okay=False), default=None,
                     help="Video: the right camera's video (SEQUENCE is then the left's), frame "
                          "k with frame k; needs --calib."),
    ]
    for o in reversed(opts):
        func = o(func)
    return func


def cli_names(source: dict) -> dict:
    """click's parameter names of the source options -> their option names (for messages)."""
    return {("stamp_tolerance" if k == "stamp_tolerance_s" else k): v for k, v in source.items()}


def source_dict(left_topic=None, right_topic=None, gt_topic=None, stamp_tolerance_s=None,
                stereo_layout=None, right_video=None) -> dict:
    """The given bag and video options as open_sequence keywords (None values dropped)."""
    d = dict(left_topic=left_topic, right_topic=right_topic, gt_topic=gt_topic,
             stamp_tolerance_s=stamp_tolerance_s, stereo_layout=stereo_layout,
             right_video=right_video)
    return {k: v for k, v in d.items() if v is not None}


def dask_options(what: str, workers_help: str):
    """``--workers N`` and ``--scheduler ADDRESS`` of a command that runs ``what`` on Dask
    (run --chunks, batch, synth): one definition, each command's own words."""
    def deco(f):
        f = click.option("--scheduler", default=None, metavar="ADDRESS",
                         help=f"Run {what} on an existing Dask cluster (e.g. "
                              "tcp://10.0.0.5:8786) instead of a local one; its workers need "
                              "the same emse3 and the files at the same paths.")(f)
        return click.option("--workers", type=click.IntRange(min=0), default=None,
                            help=workers_help)(f)
    return deco


def local_or_remote(scheduler: str | None, workers: int | None, what: str) -> None:
    """click.UsageError when both --scheduler and --workers are given."""
    if scheduler is not None and workers is not None:
        raise click.UsageError(f"--workers sizes the local cluster; with --scheduler the "
                               f"cluster's own workers run {what} (drop --workers)")


ALLOW_BRIDGED_OPTION = click.option(
    "--allow-bridged", is_flag=True, default=False,
    help="Exit 0 even when more frames than max_bridged_share (config) were bridged with the "
         "prediction (default: a loud warning and exit code 1).")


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
def run_cmd(sequence: str | None, calib, config_path, gt, out, selector, fast: bool,
            overwrite: bool, resume: str | None, allow_bridged: bool, chunks: int,
            workers: int | None, scheduler: str | None, **source) -> None:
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
    from rich.console import Console
    err = Console(stderr=True)
    if resume is not None:
        resume_alone("a run", SEQUENCE=sequence, calib=calib, config=config_path, gt=gt, out=out,
                     selector=selector, fast=fast, overwrite=overwrite,
                     chunks=None if chunks == 1 else chunks, workers=workers,
                     scheduler=scheduler, **cli_names(source))
        rep = resume_run(resume, err)
    elif sequence is None:
        raise click.UsageError("give a SEQUENCE folder, bag or video (or --resume OUT)")
    elif chunks > 1:
        local_or_remote(scheduler, workers, "the chunks")
        rep = execute_chunked_run(sequence, calib, config_path, gt, out, selector, fast, err,
                                  overwrite, chunks=chunks, scheduler=scheduler, workers=workers,
                                  source=source_dict(**source))
    elif workers is not None or scheduler is not None:
        raise click.UsageError("--workers and --scheduler run chunks; give --chunks K (K > 1)")
    else:
        rep = execute_run(sequence, calib, config_path, gt, out, selector, fast, err, overwrite,
                          source=source_dict(**source))
    print_summary(rep, err)
    enforce_bridged_share([rep], allow_bridged)
