"""``emse3 demo``: the built-in street loop rendered, run with the default pipeline and compared.

Needs nothing but the package: the loop (``emse3 render --preset demo``) is rendered into
``OUT/sequence`` (kept and reused while its ``scene.yaml`` matches), then one pass over its
frames runs the default selector (``em-refine``) and ``em``, ``ransac`` and ``pnp`` on the same
matches (:func:`emse3_cli.commands.compare.execute_compare`), each into ``OUT/<selector>/`` (what
``emse3 run`` writes), with compare's figures and tables in ``OUT`` (its README.md lists them). The
paper's metric, the loop-closure error, is printed per selector with the exact ground truth's
end-point error, RPE, ATE and KITTI devkit metric.

``--kitti`` runs the former demo instead: ``emse3 run`` on KITTI odometry 06 from
``../shared/data`` beside the repository (when it is there).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..errors import UserError
from .run import (ALLOW_BRIDGED_OPTION, OVERWRITE_OPTION, REPO_ROOT, enforce_bridged_share,
                  execute_run, print_summary)

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console
    from rich.table import Table

#: The KITTI clip of ``--kitti``, relative to the repository root.
DEMO_SEQUENCE = Path("..") / "shared" / "data" / "kitti_odometry" / "sequences" / "06"
#: Selectors the demo compares: the default first.
DEMO_SELECTORS = ("em-refine", "em", "ransac", "pnp")


def demo_sequence() -> Path:
    """Absolute path of the KITTI 06 clip; UserError when it is absent."""
    p = (REPO_ROOT / DEMO_SEQUENCE).resolve()
    if not (p / "image_0").is_dir():
        raise UserError(f"{p}: the KITTI demo clip (KITTI odometry 06) is not there; it is "
                        f"expected at {DEMO_SEQUENCE} relative to the repository root "
                        f"{REPO_ROOT}. Run `emse3 demo` without --kitti for the built-in loop.")
    return p


def loop_table(result: dict) -> Table:
    """The paper's metric per selector: loop closure (m, %), and the ground-truth figures."""
    from rich.table import Table
    t = Table(title=f"emse3 demo: {result['sequence']['name']} (rendered loop, exact ground "
                    "truth)", caption="loop closure: distance between the first and last "
                                      "estimated position, % of the estimated distance")
    for head in ("selector", "loop closure m", "loop closure %", "end point %", "RPE t m",
                 "RPE r deg", "ATE m", "KITTI t %", "KITTI r deg/100m", "fps"):
        t.add_column(head, justify="left" if head == "selector" else "right")

    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    for r in result["rows"]:
        t.add_row(r["selector"], f(r["loop_closure_error_m"], ".3f"),
                  f(r["loop_closure_error_pct"], ".3f"), f(r.get("end_point_error_pct"), ".3f"),
                  f(r.get("rpe_trans_rmse_m"), ".4f"), f(r.get("rpe_rot_rmse_deg"), ".4f"),
                  f(r.get("ate_rmse_m"), ".3f"), f(r.get("kitti_t_err_pct"), ".3f"),
                  f(r.get("kitti_r_err_deg_per_100m"), ".4f"), f(r["fps"], ".2f"))
    return t


#: what a demo folder holds besides the run folders (one per selector)
DEMO_FILES = ("sequence", "compare.csv", "compare.json", "compare_top.png")


def execute_demo(out: Path, preset_name: str, frames: int | None, err: Console,
                 selectors=DEMO_SELECTORS, overwrite: bool = False) -> dict:
    """Render (or reuse) the loop into ``out/sequence`` and compare ``selectors`` on it.

    ``out`` is an emse3 ``demo`` result folder (:func:`emse3_cli.io.output.prepare_output_dir`);
    with ``overwrite`` an earlier demo there is replaced, its rendered sequence reused when its
    scene.yaml matches.
    """
    from ..io.output import prepare_output_dir
    from .compare import execute_compare
    from .render import execute_render, resolve_render_config
    t0 = time.perf_counter()
    cfg = resolve_render_config(preset_name, None, frames, None, None)
    from ..compare.report import REPORT_FILES
    od = prepare_output_dir(out, "demo", [], overwrite,
                            writes=DEMO_FILES + REPORT_FILES + tuple(selectors))
    seq_dir = od.subdir("sequence")
    err.rule("[bold]1/2: render the built-in loop[/]")
    rs = execute_render(cfg, seq_dir, err, reuse=True, overwrite=True)
    how = "reused" if rs["reused"] else f"rendered in {rs['wall_s']:.1f} s"
    err.print(f"{rs['frames']} frames of a {rs['loop_length_m']:.1f} m loop ({how})")
    err.rule(f"[bold]2/2: {', '.join(selectors)} on the same frames[/]")
    result = execute_compare(str(seq_dir), list(selectors), None, None, None, str(out), False,
                             err, overwrite=overwrite, od=od)
    result["render"] = rs
    result["wall_s"] = time.perf_counter() - t0
    return result


@click.command("demo")
@click.option("--out", type=click.Path(file_okay=False), default="emse3_demo", show_default=True,
              help="Output folder (created): sequence/ (the rendered loop, reused), one run "
                   "folder per selector, compare's figures and tables (README.md lists them).")
@click.option("--preset", "preset_name", type=click.Choice(["demo", "long"]), default="demo",
              show_default=True, help="The loop to render: demo (175 m, 311 frames) or long "
                                      "(1.1 km, 1321 frames).")
@click.option("--frames", type=int, default=None,
              help="Only the first N frames of the loop (a quicker look; the loop then does not "
                   "close).")
@click.option("--kitti", is_flag=True, default=False,
              help="Instead: `emse3 run` on KITTI odometry 06 from ../shared/data (when present).")
@OVERWRITE_OPTION
@click.option("--resume", "resume", is_flag=True, default=False,
              help="Continue the interrupted demo in --out from its last checkpoint.")
@ALLOW_BRIDGED_OPTION
def demo_cmd(out: str, preset_name: str, frames, kitti: bool, overwrite: bool, resume: bool,
             allow_bridged: bool) -> None:
    """Render the built-in street loop, run EM-SE(3) on it and compare it with RANSAC and PnP.

    Prints the paper's metric, the loop-closure error, per selector, with the end-point error,
    RPE, ATE and the KITTI devkit metric against the exact ground truth.
    """
    from rich.console import Console
    err = Console(stderr=True)
    if resume:
        if kitti or overwrite or frames is not None or preset_name != "demo":
            raise click.UsageError("--resume continues the demo in --out as it was started; "
                                   "drop the other options")
        from .compare import resume_compare
        result = resume_compare(out, err, command="demo")
        if result is not None:
            _print_demo(result, Path(out), err)
            enforce_bridged_share(result["reports"], allow_bridged)
        return
    if kitti:
        rep = execute_run(str(demo_sequence()), None, None, None, out, None, False, err,
                          overwrite)
        print_summary(rep, err)
        enforce_bridged_share([rep], allow_bridged)
        return
    if frames is not None and frames < 2:
        raise UserError(f"--frames {frames}: give at least 2 frames")
    result = execute_demo(Path(out), preset_name, frames, err, overwrite=overwrite)
    _print_demo(result, Path(out), err)
    enforce_bridged_share(result["reports"], allow_bridged)


def _print_demo(result: dict, out: Path, err: Console) -> None:
    from rich.console import Console
    out_console = Console()
    if not out_console.is_terminal:
        out_console = Console(width=160)
    out_console.print(loop_table(result))
    err.print(f"figures and tables in {out} (README.md there lists them: "
              "trajectories.png, errors_per_frame.png, so3_ellipsoid.png, timing.png, "
              "covariance_vs_error.png, summary.md, table_std.md)"
              + (f"; whole demo {result['wall_s']:.0f} s" if "wall_s" in result else ""))
