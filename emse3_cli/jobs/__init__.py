"""The jobs: what the commands do, as library functions that write a result folder.

Each job takes plain arguments, writes its folder (or has written it as it went) and returns
a frozen outcome that says what it wrote: :mod:`~emse3_cli.jobs.run` (``emse3 run``, and the
shared pass of several selectors), :mod:`~emse3_cli.jobs.chunked` (``run --chunks``),
:mod:`~emse3_cli.jobs.compare`, :mod:`~emse3_cli.jobs.demo`, :mod:`~emse3_cli.jobs.render`,
:mod:`~emse3_cli.jobs.sweep` (``synth`` and the comparison of sweeps),
:mod:`~emse3_cli.jobs.batch` (over :mod:`~emse3_cli.jobs.manifest`'s items). Around them:
:mod:`~emse3_cli.jobs.resume` (launch records), :mod:`~emse3_cli.jobs.failures` (errors as one
line, status files), :mod:`~emse3_cli.jobs.progress` (the Reporter a job tells through). No
click and no printing here: the commands (``commands/``, above the jobs) parse, call one job and
print.
"""
