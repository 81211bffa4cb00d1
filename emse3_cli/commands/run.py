"""``emse3 run``: a stereo sequence folder in, a self-describing result folder out.

Thin over :func:`emse3_cli.pipeline.run_sequence`; the folder is written by
:class:`emse3_cli.io.results.ResultWriter` as the run goes. Logs and progress on stderr, the
summary table on stdout.
"""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeElapsedColumn, TimeRemainingColumn)
from rich.table import Table

from .. import __version__
from ..config import from_dict, read_yaml_mapping, to_dict
from ..errors import UserError

REPO_ROOT = Path(__file__).resolve().parents[2]
#: The configs shipped in the repository.
DEFAULT_CONFIG = REPO_ROOT / "configs" / "run.yaml"
FAST_CONFIG = REPO_ROOT / "configs" / "run_fast.yaml"


def load_run_config(config_path: str | None, selector: str | None, fast: bool):
    """RunConfig from code defaults or a YAML (``--config``), then ``--fast`` and ``--selector``."""
    from ..run_config import RunConfig, fast_matcher
    if config_path is None and fast and FAST_CONFIG.is_file():
        config_path = str(FAST_CONFIG)
    if config_path is not None:
        cfg = from_dict(RunConfig, read_yaml_mapping(config_path), where=str(config_path))
    else:
        cfg = RunConfig()
    if fast and cfg.matcher.detector == "sift":  # --fast keeps a fast detector a config names
        cfg = replace(cfg, matcher=fast_matcher(cfg.matcher))
    if selector is not None:
        from ..select import REGISTRY
        known = list(REGISTRY) + ["pnp"]
        if selector not in known:
            raise UserError(f"--selector {selector!r} unknown; known: {', '.join(known)}")
        cfg = replace(cfg, selector=selector)
    return cfg


def _calib_line(seq) -> str:
    c = seq.calib
    return (f"calibration: f {c.f:.4f} px, cx {c.cx:.4f} px, cy {c.cy:.4f} px, baseline "
            f"{c.baseline:.6f} m, size {c.width}x{c.height} px (from {seq.calib_source}"
            f"{', rectified by emse3' if seq.rectifier is not None else ''})")


def _summary_table(rep: dict) -> Table:
    t = Table(title=f"emse3 run: {rep.get('sequence', {}).get('name', '')} "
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


def execute_run(sequence: str, calib: str | None, config_path: str | None, gt: str | None,
                out: str | None, selector: str | None, fast: bool, err: Console) -> dict:
    """Open, run, write; returns the report dict. Raises UserError for user mistakes."""
    from ..io.sequences import open_sequence
    cfg = load_run_config(config_path, selector, fast)
    seq = open_sequence(sequence, calib_path=calib, gt_path=gt)
    outdir = Path(out) if out is not None else Path("emse3_run") / seq.name
    err.print(f"emse3 {__version__} run: {seq.name} ({seq.layout}, {len(seq)} frames) -> {outdir}")
    err.print(_calib_line(seq))
    err.print(f"selector {cfg.selector}, features {cfg.matcher.detector}, "
              f"{cfg.hypotheses} hypotheses, ground truth: {seq.gt_source or 'none'}")
    return execute_runs(seq, [cfg], [outdir], err)[0]


def execute_runs(seq, cfgs: list, outdirs: list[Path], err: Console) -> list[dict]:
    """Run one or more configs over ``seq`` in one pass (shared front end,
    :func:`emse3_cli.pipeline.run_trackers`), each into its own run folder; returns the reports.

    Every folder is exactly what ``emse3 run`` writes, rows and poses written as the run goes.
    """
    from ..io.results import ResultWriter
    from ..pipeline import build_report, run_trackers
    from ..plots_run import trajectory_top_view
    writers = []
    try:
        for cfg, outdir in zip(cfgs, outdirs):
            writers.append(ResultWriter(outdir, {"emse3_version": __version__, **to_dict(cfg)}))
        names = ", ".join(c.selector for c in cfgs)
        with Progress(TextColumn(f"[bold]run[/] {names if len(cfgs) > 1 else ''}"), BarColumn(),
                      MofNCompleteColumn(), TextColumn("frames"),
                      TextColumn("{task.fields[fps]} fps"), TextColumn("{task.fields[status]}"),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=err) as prog:
            task = prog.add_task("run", total=len(seq), fps="-", status="")
            state = {"n": 0, "ms": 0.0, "bridged": [0] * len(cfgs)}
            last = len(cfgs) - 1

            def on_frame(i, rec):
                writers[i].frame(rec)
                state["bridged"][i] += rec.status == "bridged"
                if i != last:
                    return
                state["n"] += 1
                state["ms"] = time.perf_counter() - t_start
                fps = state["n"] / max(state["ms"], 1e-9)
                nb = sum(state["bridged"])
                prog.update(task, advance=1, fps=f"{fps:.1f}",
                            status=f"{nb} bridged" if nb else "")

            t_start = time.perf_counter()
            results = run_trackers(seq, list(cfgs), on_frame=on_frame)
    finally:
        for w in writers:
            w.close()
    reps = []
    for cfg, outdir, w, result in zip(cfgs, outdirs, writers, results):
        rep = build_report(result, seq)
        w.finish(result, rep)
        trajectory_top_view(result.poses, outdir / "trajectory_top.png", gt=seq.gt_poses,
                            bridged=np.array([f.status == "bridged" for f in result.frames]),
                            title=f"{seq.name}: {cfg.selector} ({cfg.matcher.detector})")
        rep["out"] = str(outdir)
        reps.append(rep)
    return reps


def print_summary(rep: dict, err: Console) -> None:
    out_console = Console()
    if not out_console.is_terminal:
        out_console = Console(width=110)
    out_console.print(_summary_table(rep))
    for b in rep.get("bridged", [])[:10]:
        err.print(f"[yellow]frame {b['frame']} bridged[/]: {b['reason']}")
    err.print(f"wrote {rep['out']}")


#: Options `run` shares with `compare` (one definition, one help text).
CALIB_OPTION = click.option(
    "--calib", type=click.Path(dir_okay=False), default=None,
    help="emse3 calibration YAML replacing the dataset's (see configs/calib_*.yaml).")
GT_OPTION = click.option(
    "--gt", type=click.Path(dir_okay=False), default=None,
    help="Ground truth (KITTI poses or TUM) to score against; found automatically for KITTI "
         "odometry and EuRoC when present.")


@click.command("run")
@click.argument("sequence", type=click.Path())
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
def run_cmd(sequence: str, calib, config_path, gt, out, selector, fast: bool) -> None:
    """Estimate the trajectory of a stereo SEQUENCE folder with EM-SE(3).

    SEQUENCE is a KITTI odometry sequence (sequences/XX), a KITTI raw drive (..._sync), an
    EuRoC sequence (mav0/cam0, cam1; rectified on the fly) or a folder with left/, right/ and
    calib.yaml. Writes poses.txt (KITTI), trajectory_tum.txt, covariances.npz, frames.csv,
    report.json, config_resolved.yaml and trajectory_top.png to --out.
    """
    err = Console(stderr=True)
    try:
        rep = execute_run(sequence, calib, config_path, gt, out, selector, fast, err)
    except UserError as e:
        raise click.ClickException(str(e)) from None
    print_summary(rep, err)
