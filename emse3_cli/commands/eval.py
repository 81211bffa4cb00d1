"""``emse3 eval``: compare an estimated trajectory with ground truth (thin over ``evaluation``)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import click

from .. import __version__
from ..errors import UserError

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    import numpy as np

def evaluate(gt, est) -> dict:
    """:func:`emse3_cli.evaluation.evaluate`, imported on first use (start-up time)."""
    from ..metrics.evaluate import evaluate as _evaluate
    return _evaluate(gt, est)


# label, unit, key (order of the printed table)
_ROWS = (
    ("frames", "", "frames"),
    ("ground-truth path length", "m", "gt_distance_m"),
    ("estimated path length", "m", "est_distance_m"),
    ("end-point error", "m", "end_point_error_m"),
    ("end-point error", "% of gt path", "end_point_error_pct"),
    ("RPE translation RMSE (1 frame)", "m", "rpe_trans_rmse_m"),
    ("RPE rotation RMSE (1 frame)", "deg", "rpe_rot_rmse_deg"),
    ("ATE RMSE (no alignment)", "m", "ate_rmse_m"),
    ("ATE RMSE (SE(3) Umeyama aligned)", "m", "ate_aligned_rmse_m"),
    ("KITTI translational error", "%", "kitti_t_err_pct"),
    ("KITTI rotational error", "deg/100 m", "kitti_r_err_deg_per_100m"),
    ("KITTI segments (100..800 m)", "", "kitti_segments"),
    ("translation direction offset, yaw (median, est - gt)", "deg", "t_dir_offset_yaw_deg"),
    ("translation direction offset, pitch (median, est - gt)", "deg", "t_dir_offset_pitch_deg"),
)


def _fmt(v) -> str:
    import numpy as np
    if v is None:
        return "n/a"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return f"{v:.6f}"


#: the "command" field of the JSON emse3 eval writes: how it knows a file is its own.
JSON_MARK = "emse3 eval"


def check_json_target(json_path: str, inputs: list[str], overwrite: bool) -> None:
    """Refuse a --json path that is an input, or an existing file emse3 eval did not write
    (unless ``overwrite``)."""
    from ..io.output import check_no_overlap, shown
    check_no_overlap([json_path], inputs)
    p = Path(json_path)
    if not p.exists():
        return
    if p.is_dir():
        raise UserError(f"{shown(p)}: is a folder (pass a file name for --json)")
    try:
        ours = json.loads(p.read_text(encoding="utf-8")).get("command") == JSON_MARK
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        ours = False
    if not ours and not overwrite:
        raise UserError(f"{shown(p)}: exists and was not written by emse3 eval (pass a new file "
                        "name, or --overwrite to replace it)")


def _load(gt: str, est: str, fmt: str, max_diff: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read both files and pair their poses; returns (gt (N,4,4), est (N,4,4), extra info)."""
    from ..metrics.trajectory import associate_tum
    from ..io.trajectory import read_kitti, read_tum
    if fmt == "kitti":
        G = read_kitti(gt)
        E = read_kitti(est)
        if G.shape[0] != E.shape[0]:
            raise UserError(f"{gt} has {G.shape[0]} poses but {est} has {E.shape[0]}: KITTI files "
                            "are compared line by line (use --format tum to match by timestamp)")
        return G, E, {}
    t_g, G = read_tum(gt)
    t_e, E = read_tum(est)
    i_g, i_e = associate_tum(t_g, t_e, max_diff)
    if i_g.size < 2:
        raise UserError(f"only {i_g.size} timestamps of {est} match {gt} within {max_diff} s "
                        "(check the time base or raise --max-diff)")
    return G[i_g], E[i_e], {"associated_pairs": int(i_g.size), "gt_poses": int(t_g.size),
                            "est_poses": int(t_e.size), "max_diff_s": max_diff}


@click.command("eval")
@click.argument("gt", type=click.Path(dir_okay=False))
@click.argument("est", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["kitti", "tum"]), default="kitti",
              show_default=True,
              help="File format of GT and EST: kitti (12 numbers a line, compared line by line) "
                   "or tum (t tx ty tz qx qy qz qw, associated by timestamp).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, writable=True),
              default=None, help="Also write the metrics to this JSON file (null = undefined).")
@click.option("--max-diff", type=click.FloatRange(min=0.0), default=0.01, show_default=True,
              help="TUM only: largest timestamp difference, in seconds, for a matched pair.")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False), default=None,
              help="Also draw the KITTI devkit's plots into this folder: errors_vs_length.png and "
                   "errors_vs_speed.png (translation and rotation error against segment length "
                   "and speed; frames taken at 10 Hz).")
@click.option("--overwrite", is_flag=True, default=False,
              help="Replace an existing --json file that emse3 eval did not write (one it wrote "
                   "is replaced without this flag), or earlier --plots.")
def eval_cmd(gt: str, est: str, fmt: str, json_path: str | None, max_diff: float,
             plots_dir: str | None, overwrite: bool) -> None:
    """Compare the estimated trajectory EST with the ground truth GT.

    Prints the end-point error, frame-to-frame RPE (as evo_rpe), ATE without and with SE(3)
    alignment (as evo_ape) and the official KITTI odometry metric (100..800 m segments).
    Both trajectories are T_world_cam poses in metres, starting in the same world frame.
    --plots DIR adds the devkit's error plots against path length and speed.
    """
    from ..io.output import atomic_write_text, shown
    from rich.console import Console
    from rich.table import Table
    try:
        if json_path is not None:
            check_json_target(json_path, [gt, est], overwrite)
        G, E, extra = _load(gt, est, fmt, max_diff)
        metrics = evaluate(G, E)
        od = None
        if plots_dir is not None:
            from ..io.output import prepare_output_dir
            from ..plots.devkit import DEVKIT_FIGURES
            od = prepare_output_dir(plots_dir, "eval", [gt, est], overwrite,
                                    writes=tuple(DEVKIT_FIGURES))
    except ValueError as e:  # shapes the readers let through (kept one-line for the user)
        raise UserError(f"{shown(gt)} vs {shown(est)}: {e}") from None

    table = Table(title=f"{Path(est).name} vs {Path(gt).name} ({fmt})")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for label, unit, key in _ROWS:
        table.add_row(label, _fmt(metrics.get(key)), unit)
    if extra:
        table.add_row("associated pairs", str(extra["associated_pairs"]),
                      f"of {extra['est_poses']} est / {extra['gt_poses']} gt")
    Console(width=100).print(table)

    if od is not None:
        from ..metrics.kitti import kitti_segment_errors, segment_speeds
        from ..plots.devkit import DEVKIT_FIGURES, devkit_figures
        seg = kitti_segment_errors(G, E)
        devkit_figures(seg["length_m"], seg["t_err"], seg["r_err"], segment_speeds(seg, 0.1),
                       {n: od.file(n) for n in DEVKIT_FIGURES}, title=Path(est).name)
    if json_path is not None:
        doc = {"command": JSON_MARK, "emse3_version": __version__, "gt": shown(gt),
               "est": shown(est), "format": fmt, **extra, "metrics": metrics}
        atomic_write_text(json_path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
