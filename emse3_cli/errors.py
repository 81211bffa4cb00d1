"""User-facing errors: the CLI prints ``emse3: error: str(err)`` on one line, no traceback.

Raise ``UserError`` for anything a user can fix (a wrong path, a malformed calibration, a bad
flag value): exit code 2. The message names the file or key and says what to do, in the form
``<path or key>: <what is wrong> (<what to do>)``. Raise ``RunFailed`` when the input was
accepted but the run's result is not fit for use (too many bridged frames): exit code 1.
"""


import os


def shown(path: "str | os.PathLike") -> str:
    """A path (or any text) as printable text: bytes that are not UTF-8, which Python keeps as
    surrogates, appear as ``\\xNN`` escapes, so messages and JSON never fail on them."""
    s = os.fspath(path) if isinstance(path, os.PathLike) else str(path)
    return s.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


class UserError(Exception):
    """A mistake in the user's input; the message is a one-line explanation with the fix."""

    #: process exit code of the CLI (2: usage or input error)
    exit_code = 2


class FrameUnreadable(UserError):
    """One frame's image cannot be had: missing, empty, not decodable (a truncated PNG, a
    damaged bag message or video frame) or of another size than the calibration's. Raised by
    the frame sources (:mod:`emse3_cli.io.frames`, :mod:`emse3_cli.io.bags`,
    :mod:`emse3_cli.io.video`) and :meth:`emse3_cli.io.sequence.Sequence.load`; a pass over the
    sequence bridges the frame (:mod:`emse3_cli.pipeline.passes`) instead of stopping, and
    anything else that reads a frame sees the one-line UserError it is."""


class RunFailed(UserError):
    """The run went through but failed a check on its result; exit code 1."""

    exit_code = 1


class Interrupted(BaseException):
    """The run was stopped by SIGINT or SIGTERM; what was done is saved (exit code 128 + signal).

    The message says what is in the output folder and how to resume. A BaseException, like
    KeyboardInterrupt, so that no ``except Exception`` on the way mistakes it for a failure.
    """

    def __init__(self, signum: int, message: str = "") -> None:
        super().__init__(message or f"interrupted by signal {signum}")
        self.signum = int(signum)
        self.exit_code = 128 + self.signum
