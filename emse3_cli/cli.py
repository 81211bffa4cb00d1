"""The ``emse3`` command line: a thin click group over the library; each command in its own module."""
from __future__ import annotations

import click

from . import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="emse3")
def main() -> None:
    """emse3: robust stereo visual odometry with EM-SE(3) and RANSAC.

    Turn rectified stereo frames into a trajectory with a covariance on every step, reproduce the
    paper's synthetic experiments, and compare estimators.
    """


# Commands register here, one module each (emse3_cli/commands/).
from .commands.eval import eval_cmd  # noqa: E402
main.add_command(eval_cmd, name="eval")
from .commands.synth import synth_cmd  # noqa: E402
main.add_command(synth_cmd, name="synth")
from .commands.run import run_cmd  # noqa: E402
main.add_command(run_cmd, name="run")
from .commands.demo import demo_cmd  # noqa: E402
main.add_command(demo_cmd, name="demo")
from .commands.compare import compare_cmd  # noqa: E402
main.add_command(compare_cmd, name="compare")
from .commands.render import render_cmd  # noqa: E402
main.add_command(render_cmd, name="render")
