"""``emse3 eval``: compare an estimated trajectory with ground truth (the job:
:func:`emse3_cli.jobs.eval.evaluate_files`); the table on stdout."""
from __future__ import annotations

from pathlib import Path

import click

from ..jobs.eval import evaluate_files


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


@click.command("eval")
@click.argument("gt", type=click.Path(dir_okay=False))
@click.argument("est", type=click.Path(dir_okay=False))
@click.option("--format", "fmt", type=click.Choice(["kitti", "tum"]), default="kitti",
              show_default=True,
              help="File format of GT and EST: kitti (12 numbers a line, compared line by line) "
                   "or tum (t tx ty tz qx qy qz qw, associated by timestamp).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False),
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
    from rich.console import Console
    from rich.table import Table
    o = evaluate_files(gt, est, fmt, max_diff, json_path=json_path, plots_dir=plots_dir,
                       overwrite=overwrite)
    metrics, extra = o.metrics, o.extra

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
    o.write()
