"""The ``emse3`` command line: a thin click group over the library; each command in its own module.

One handler (:class:`Emse3Group`) turns every user mistake into one line on stderr,
``emse3: error: <path or key>: <what> (<what to do>)``, and an exit code:

- 2: usage or input error (click's own usage errors, :class:`~emse3_cli.errors.UserError`, a file
  that cannot be read or written, a file that is not UTF-8 text, YAML that does not parse);
- 1: the run failed (:class:`~emse3_cli.errors.RunFailed`, a full disk, an I/O error) or emse3
  has a bug (an unexpected exception: a short line asks to report it);
- 130 / 143: stopped by SIGINT / SIGTERM (:class:`~emse3_cli.errors.Interrupted`): a valid
  partial result is saved and the line says how to resume it.

``emse3 --debug COMMAND`` prints the traceback as well.
"""
from __future__ import annotations

import sys
import traceback

import click

from . import __version__
from .errors import Interrupted
from .jobs.failures import describe_error, one_line


class Emse3Group(click.Group):
    """The click group with the one top-level error handler (see the module docstring)."""

    def invoke(self, ctx: click.Context):
        from .allocator import retain_freed_memory
        retain_freed_memory()           # a command runs (not --help): reuse freed memory
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.Abort, click.UsageError):
            raise
        except Interrupted as e:        # SIGINT / SIGTERM: the partial result is saved
            click.echo(f"emse3: interrupted: {one_line(e)}", err=True)
            sys.stderr.flush()
            ctx.exit(e.exit_code)
        except KeyboardInterrupt:       # Ctrl-C in a command without checkpoints
            click.echo("emse3: interrupted: SIGINT (the files written so far are valid; run the "
                       "command again, with --overwrite, to finish)", err=True)
            sys.stderr.flush()
            ctx.exit(130)
        except Exception as e:      # KeyboardInterrupt stays click's ("Aborted!", exit 1)
            debug = bool(ctx.params.get("debug"))
            if debug:
                click.echo("".join(traceback.format_exception(e)).rstrip(), err=True)
            known = ((one_line(e.format_message()), 2) if isinstance(e, click.ClickException)
                     else describe_error(e))      # a command's own one-line error: exit 2
            if known is not None:
                msg, code = known
            else:
                msg = one_line(f"{type(e).__name__}: {e}")
                msg = (f"{msg[:300]}: this is a bug in emse3 {__version__}, please report it"
                       + ("" if debug else " (rerun with --debug for the traceback)"))
                code = 1
            click.echo(f"emse3: error: {msg}", err=True)
            sys.stderr.flush()
            ctx.exit(code)


@click.group(cls=Emse3Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="emse3")
@click.option("--debug", is_flag=True, default=False,
              help="Show the full traceback of an error (for bug reports).")
def main(debug: bool) -> None:
    """emse3: robust stereo visual odometry with EM-SE(3) and RANSAC.

    Turn rectified stereo frames into a trajectory with a covariance on every step, reproduce the
    paper's synthetic experiments, and compare estimators.

    Exit codes: 0 success, 1 the run failed (or a bug), 2 a usage or input error, 130 / 143
    interrupted by SIGINT / SIGTERM (the partial result is saved; resume it with --resume).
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
from .commands.batch import batch_cmd  # noqa: E402
main.add_command(batch_cmd, name="batch")
