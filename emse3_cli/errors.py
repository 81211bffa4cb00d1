"""User-facing errors: the CLI prints ``str(err)`` on one line and exits non-zero, no traceback.

Raise ``UserError`` for anything a user can fix (a wrong path, a malformed calibration, a bad
flag value). The message names the file or key and says what to do.
"""


class UserError(Exception):
    """A mistake in the user's input; the message is a one-line explanation with the fix."""
