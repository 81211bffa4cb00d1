"""What a job tells while it works: lines, warnings and progress, through a :class:`Reporter`.

A job never prints. It is handed a Reporter and says through it what a user should see: an
informative line, a warning, a sequence's error, the loud warning of a mostly bridged run,
and the progress of its frames, chunks, sequences or trials (:class:`ProgressSpec` says what
the bar counts). The command line supplies one that prints with rich on stderr
(``commands/console.py``); a Python caller passes its own or gets
:class:`Silent`, which says nothing.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import ContextManager, Iterator, Protocol

__all__ = ["ProgressSpec", "ProgressTask", "Reporter", "Silent", "SILENT"]


@dataclass(frozen=True)
class ProgressSpec:
    """What a progress bar shows.

    Attributes
    ----------
    name : str   what runs (``run``, ``batch``, ``synth``, ...), shown first
    subtitle : str or None   shown after the name (None: nothing, not even a space)
    unit : str or None   what is counted, after the count (``frames``, ``trials``)
    fields : tuple of str   live texts after the count, each a template of the task's fields
        (``"{fps} fps"``), updated through :meth:`ProgressTask.update`
    remaining : bool   also show an estimate of the time left
    """

    name: str
    subtitle: str | None = None
    unit: str | None = None
    fields: tuple[str, ...] = ()
    remaining: bool = False


class ProgressTask(Protocol):
    """One running progress bar."""

    def update(self, *, completed: int | None = None, advance: int | None = None,
               total: int | None = None, **fields) -> None:
        """Set the count (``completed``), add to it (``advance``), set the total, set fields."""


class Reporter(Protocol):
    """Where a job's messages go (module docstring); the texts carry no markup."""

    def line(self, text: str) -> None:
        """An informative line (what runs where, the calibration, a note)."""

    def warning(self, text: str) -> None:
        """A warning a user should read (a calibration, a rectification)."""

    def error(self, text: str) -> None:
        """An error that does not stop the job (one sequence of a batch failed)."""

    def alarm(self, text: str) -> None:
        """The loud warning of a result that is mostly a guess."""

    def progress(self, spec: ProgressSpec, total: int | None, completed: int = 0,
                 **fields) -> ContextManager[ProgressTask]:
        """A progress bar while the ``with`` block runs."""


class _NoTask:
    def update(self, **kw) -> None:
        pass


class Silent:
    """A Reporter that says nothing (a Dask worker's, a Python caller's by default)."""

    def line(self, text: str) -> None:
        pass

    warning = error = alarm = line

    @contextmanager
    def progress(self, spec: ProgressSpec, total: int | None, completed: int = 0,
                 **fields) -> Iterator[ProgressTask]:
        yield _NoTask()


#: the one Silent reporter
SILENT = Silent()
