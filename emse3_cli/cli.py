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

import errno
import sys
import traceback

import click

from . import __version__
from .errors import Interrupted, UserError, shown

#: errno -> (exit code, what to do) for OSError; others: exit 2, check the path.
_OS_HINTS = {
    errno.ENOSPC: (1, "free some space or write the results to another disk"),
    errno.EDQUOT: (1, "free some space or write the results to another disk"),
    errno.EIO: (1, "check the disk, then run again"),
    errno.EFBIG: (1, "write the results to another file system"),
    errno.EACCES: (2, "check its permissions or use another path"),
    errno.EPERM: (2, "check its permissions or use another path"),
    errno.EROFS: (2, "the file system is read-only; write to another folder"),
    errno.ENOENT: (2, "check the path"),
    errno.ENOTDIR: (2, "a part of the path is a file, not a folder; check the path"),
    errno.EISDIR: (2, "it is a folder; pass a file"),
    errno.ENAMETOOLONG: (2, "use a shorter path"),
}


def _shown(text) -> str:
    """One printable line: surrogate-escaped bytes as \\xNN, newlines as spaces."""
    return " ".join(shown(text).split("\n")).strip()


def describe_error(e: BaseException) -> tuple[str, int] | None:
    """(one-line message without the ``emse3: error:`` prefix, exit code) for an exception a
    user can act on; None for an unexpected one (a bug)."""
    import yaml
    if isinstance(e, UserError):
        return _shown(e), e.exit_code
    if isinstance(e, click.ClickException):        # a command's own one-line error
        return _shown(e.format_message()), 2
    if isinstance(e, OSError):
        code, hint = _OS_HINTS.get(e.errno, (2, "check the path and try again"))
        what = e.strerror or type(e).__name__
        where = e.filename if e.filename is not None else "emse3"
        if e.filename2 is not None:
            where = f"{e.filename} -> {e.filename2}"
        return _shown(f"{where}: {what.lower() if what[:1].isupper() else what} ({hint})"), code
    if isinstance(e, UnicodeDecodeError):
        return _shown(f"an input file is not UTF-8 text (byte 0x{e.object[e.start]:02x} at offset "
                      f"{e.start}; pass a text file)"), 2
    if isinstance(e, yaml.YAMLError):
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        return _shown(f"a YAML input does not parse{at} ({getattr(e, 'problem', None) or e}; "
                      "fix its syntax)"), 2
    return None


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
            click.echo(f"emse3: interrupted: {_shown(e)}", err=True)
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
            known = describe_error(e)
            if known is not None:
                msg, code = known
            else:
                msg = _shown(f"{type(e).__name__}: {e}")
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
