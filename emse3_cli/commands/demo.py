"""``emse3 demo``: ``emse3 run`` on the bundled KITTI odometry clip (sequence 06, 51 frames).

The clip is read from ``../shared/data/kitti_odometry/sequences/06`` beside the repository root
(found from the package location).
"""
from __future__ import annotations

from pathlib import Path

import click
from rich.console import Console

from ..errors import UserError
from .run import OVERWRITE_OPTION, REPO_ROOT, execute_run, print_summary

#: The bundled default sequence, relative to the repository root.
DEMO_SEQUENCE = Path("..") / "shared" / "data" / "kitti_odometry" / "sequences" / "06"


def demo_sequence() -> Path:
    """Absolute path of the demo clip; UserError when it is absent."""
    p = (REPO_ROOT / DEMO_SEQUENCE).resolve()
    if not (p / "image_0").is_dir():
        raise UserError(f"{p}: the demo clip (KITTI odometry 06) is not there; it is expected at "
                        f"{DEMO_SEQUENCE} relative to the repository root {REPO_ROOT}. "
                        "Run `emse3 run SEQUENCE` on your own data instead.")
    return p


@click.command("demo")
@click.option("--out", type=click.Path(file_okay=False), default="emse3_demo", show_default=True,
              help="Output folder (created).")
@OVERWRITE_OPTION
def demo_cmd(out: str, overwrite: bool) -> None:
    """Run the default pipeline on the bundled KITTI 06 clip, scored against its ground truth."""
    err = Console(stderr=True)
    try:
        rep = execute_run(str(demo_sequence()), None, None, None, out, None, False, err,
                          overwrite)
    except UserError as e:
        raise click.ClickException(str(e)) from None
    print_summary(rep, err)
