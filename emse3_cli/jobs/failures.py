"""How a job's failure reads to a user, and the status file of a job's folder.

- :func:`describe_error`: an exception a user can act on as one line and an exit code (the
  command line's error handler prints it; ``emse3 batch``
  writes it into a failed sequence's row); None for an unexpected one (a bug).
- :func:`write_status`: a folder's status document (``batch.json``, synth's ``status.json``),
  written atomically so that a reader never sees half of it.

No click, no printing here.
"""
from __future__ import annotations

import errno

from ..errors import UserError, shown

__all__ = ["describe_error", "one_line", "write_status"]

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


def one_line(text) -> str:
    """One printable line: surrogate-escaped bytes as \\xNN, newlines as spaces."""
    return " ".join(shown(text).split("\n")).strip()


def describe_error(e: BaseException) -> tuple[str, int] | None:
    """(one-line message without the ``emse3: error:`` prefix, exit code) for an exception a
    user can act on (:class:`~emse3_cli.errors.UserError`, an OSError, a file that is not
    UTF-8 text, YAML that does not parse); None for an unexpected one (a bug). A command
    line's own usage errors are the command line's to describe."""
    import yaml
    if isinstance(e, UserError):
        return one_line(e), e.exit_code
    if isinstance(e, OSError):
        code, hint = _OS_HINTS.get(e.errno, (2, "check the path and try again"))
        what = e.strerror or type(e).__name__
        where = e.filename if e.filename is not None else "emse3"
        if e.filename2 is not None:
            where = f"{e.filename} -> {e.filename2}"
        return one_line(f"{where}: {what.lower() if what[:1].isupper() else what} ({hint})"), code
    if isinstance(e, UnicodeDecodeError):
        return one_line(f"an input file is not UTF-8 text (byte 0x{e.object[e.start]:02x} at "
                        f"offset {e.start}; pass a text file)"), 2
    if isinstance(e, yaml.YAMLError):
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        return one_line(f"a YAML input does not parse{at} ({getattr(e, 'problem', None) or e}; "
                        "fix its syntax)"), 2
    return None


def write_status(od, name: str, doc: dict) -> None:
    """Write the status document ``doc`` (keys in the caller's order; NaN as null) as
    ``od/name``, indented JSON, atomically (:func:`emse3_cli.io.output.atomic_write_text`)."""
    import json

    from ..io.output import atomic_write_text
    from ..io.results import json_clean
    atomic_write_text(od.file(name), json.dumps(json_clean(doc), indent=2) + "\n")
