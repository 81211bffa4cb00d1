"""SIGINT and SIGTERM as a request to stop at the next frame boundary (CLI edge, no math).

Inside :class:`StopRequest` the first SIGINT (Ctrl-C) or SIGTERM only records the signal: the
running pass finishes its frame, saves its checkpoint and a valid partial result, then raises
:class:`~emse3_cli.errors.Interrupted` (exit 130 for SIGINT, 143 for SIGTERM). A second signal
raises :class:`~emse3_cli.errors.Interrupted` at once; every file is still valid then (results
are written atomically, per-frame files are rebuilt from the checkpoint on ``--resume``).
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

from .errors import Interrupted

__all__ = ["StopRequest", "signal_name", "children_ignore_sigint"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class StopRequest:
    """Context manager: ``signum`` is None until a stop is asked for (:attr:`requested`); the
    pass checks it at each frame boundary."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict = {}

    def _handler(self, signum, frame) -> None:
        if self.signum is not None:       # the second one: stop now
            raise Interrupted(signum, f"stopped at once by a second {signal_name(signum)}; "
                                      "the files written so far are valid")
        self.signum = signum

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            for s in _SIGNALS:
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()

    @property
    def requested(self) -> bool:
        return self.signum is not None


@contextmanager
def children_ignore_sigint():
    """SIGINT ignored while worker processes are spawned inside, so they start with it ignored
    (an ignored signal stays ignored across exec): a Ctrl-C, which the terminal sends to the
    whole process group, must not kill a worker that is still importing with a traceback; the
    parent decides when to stop. The parent's own handler is back right after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
