"""``emse3 demo``: the built-in street loop rendered, run with the default pipeline and compared.

Needs nothing but the package: the loop (``emse3 render --preset demo``) is rendered into
``OUT/sequence`` (kept and reused while its ``scene.yaml`` matches), then one pass over its
frames runs the default selector (``em-refine``) and ``em``, ``ransac`` and ``pnp`` on the same
matches (the job: :func:`emse3_cli.jobs.demo.execute_demo`), each into ``OUT/<selector>/``
(what ``emse3 run`` writes), with compare's figures and tables in ``OUT`` (its README.md lists
them). The paper's metric, the loop-closure error, is printed per selector with the exact ground
truth's end-point error, RPE, ATE and KITTI devkit metric.

``--kitti`` runs the former demo instead: ``emse3 run`` on KITTI odometry 06 from
``../shared/data`` beside the repository (when it is there).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..errors import UserError
from ..jobs.run import check_bridged_share, execute_run
from .console import RichReporter, stdout_console
from .options import ALLOW_BRIDGED_OPTION, OVERWRITE_OPTION
from .run import print_summary
from .tables import loop_table

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console

#: the repository root (the KITTI clip of ``--kitti`` lies beside it)
REPO_ROOT = Path(__file__).resolve().parents[2]

#: The KITTI clip of ``--kitti``, relative to the repository root.
DEMO_SEQUENCE = Path("..") / "shared" / "data" / "kitti_odometry" / "sequences" / "06"


def demo_sequence() -> Path:
    """Absolute path of the KITTI 06 clip; UserError when it is absent."""
    p = (REPO_ROOT / DEMO_SEQUENCE).resolve()
    if not (p / "image_0").is_dir():
        raise UserError(f"{p}: the KITTI demo clip (KITTI odometry 06) is not there; it is "
                        f"expected at {DEMO_SEQUENCE} relative to the repository root "
                        f"{REPO_ROOT}. Run `emse3 demo` without --kitti for the built-in loop.")
    return p


@click.command("demo")
@click.option("--out", type=click.Path(file_okay=False), default="emse3_demo", show_default=True,
              help="Output folder (created): sequence/ (the rendered loop, reused), one run "
                   "folder per selector, compare's figures and tables (README.md lists them).")
@click.option("--preset", "preset_name", type=click.Choice(["demo", "long", "hard", "hard-long"]),
              default="demo", show_default=True,
              help="The loop to render: demo (175 m, 311 frames) or long (1.1 km, 1321 "
                   "frames); hard and hard-long: the same with real rigs' and streets' "
                   "imperfections (docs/hard-world.md).")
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
    rp = RichReporter()
    err = rp.console
    if resume:
        if kitti or overwrite or frames is not None or preset_name != "demo":
            raise click.UsageError("--resume continues the demo in --out as it was started; "
                                   "drop the other options")
        from ..jobs.compare import resume_compare
        result = resume_compare(out, command="demo", reporter=rp)
        if result is not None:
            _print_demo(result, Path(out), err)
            check_bridged_share(result.reports, allow_bridged)
        return
    if kitti:
        rep = execute_run(str(demo_sequence()), out=out, overwrite=overwrite, reporter=rp).report
        print_summary(rep, err)
        check_bridged_share([rep], allow_bridged)
        return
    if frames is not None and frames < 2:
        raise UserError(f"--frames {frames}: give at least 2 frames")
    from ..jobs.demo import DEMO_SELECTORS, execute_demo

    def on_stage(stage) -> None:      # the two headings and what the render did
        if stage == "render":
            err.rule("[bold]1/2: render the built-in loop[/]")
            return
        how = "reused" if stage.reused else f"rendered in {stage.wall_s:.1f} s"
        err.print(f"{stage.frames} frames of a {stage.loop_length_m:.1f} m loop ({how})")
        err.rule(f"[bold]2/2: {', '.join(DEMO_SELECTORS)} on the same frames[/]")

    demo = execute_demo(Path(out), preset_name, frames, overwrite=overwrite, reporter=rp,
                        on_stage=on_stage)
    _print_demo(demo.compare, Path(out), err, demo.wall_s)
    check_bridged_share(demo.compare.reports, allow_bridged)


def _print_demo(result, out: Path, err: Console, wall_s: float | None = None) -> None:
    stdout_console(160).print(loop_table(result))
    err.print(f"figures and tables in {out} (README.md there lists them: "
              "trajectories.png, errors_per_frame.png, so3_ellipsoid.png, timing.png, "
              "covariance_vs_error.png, summary.md, table_std.md)"
              + (f"; whole demo {wall_s:.0f} s" if wall_s is not None else ""))
