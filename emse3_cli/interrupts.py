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

from .errors import Interrupted

__all__ = ["StopRequest", "signal_name"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class StopRequest:
    """Context manager: ``signum`` is None until a stop is asked for; :meth:`check` raises it."""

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
