"""The terminal at the edge: a job's :class:`~emse3_cli.jobs.progress.Reporter` printed with rich
on stderr, and the console the tables go to on stdout."""
from __future__ import annotations

import re
from contextlib import contextmanager
from typing import TYPE_CHECKING, Iterator

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console

    from ..jobs.progress import ProgressSpec


def stdout_console(width: int) -> Console:
    """The console of the tables: the terminal, or ``width`` columns for files and pipes."""
    from rich.console import Console
    out = Console()
    return out if out.is_terminal else Console(width=width)


class _Task:
    def __init__(self, prog, task) -> None:
        self.prog, self.task = prog, task

    def update(self, *, completed=None, advance=None, total=None, **fields) -> None:
        kw = dict(fields)
        if completed is not None:
            kw["completed"] = completed
        if advance is not None:
            kw["advance"] = advance
        if total is not None:
            kw["total"] = total
        self.prog.update(self.task, **kw)


class RichReporter:
    """A job's lines, warnings and progress bars on a rich Console (stderr by default)."""

    def __init__(self, console: Console | None = None) -> None:
        if console is None:
            from rich.console import Console
            console = Console(stderr=True)
        self.console = console

    def line(self, text: str) -> None:
        self.console.print(text, markup=False, highlight=False)

    def warning(self, text: str) -> None:
        self.console.print(f"emse3: warning: {text}", style="bold yellow", markup=False,
                           highlight=False, soft_wrap=True)

    def error(self, text: str) -> None:
        self.console.print(f"emse3: error: {text}", style="red", markup=False, highlight=False,
                           soft_wrap=True)

    def alarm(self, text: str) -> None:
        self.console.rule("[bold red]WARNING[/]", style="red")
        self.console.print(f"emse3: warning: {text}", style="bold red", markup=False,
                           highlight=False, soft_wrap=True)
        self.console.rule(style="red")

    @contextmanager
    def progress(self, spec: ProgressSpec, total: int | None, completed: int = 0,
                 **fields) -> Iterator[_Task]:
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn, TimeRemainingColumn)
        title = f"[bold]{spec.name}[/]" + ("" if spec.subtitle is None else f" {spec.subtitle}")
        cols = [TextColumn(title), BarColumn(), MofNCompleteColumn()]
        if spec.unit is not None:
            cols.append(TextColumn(spec.unit))
        cols += [TextColumn(re.sub(r"\{(\w+)\}", r"{task.fields[\1]}", f)) for f in spec.fields]
        cols.append(TimeElapsedColumn())
        if spec.remaining:
            cols.append(TimeRemainingColumn())
        with Progress(*cols, console=self.console) as prog:
            yield _Task(prog, prog.add_task(spec.name, total=total, completed=completed,
                                            **fields))
