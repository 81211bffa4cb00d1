"""``emse3 synth``: the paper's synthetic experiment (the job:
:func:`emse3_cli.jobs.sweep.execute_synth`; ``--resume``: :func:`~emse3_cli.jobs.sweep.resume_synth`).
Progress on stderr, the summary table on stdout.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import click

from ..errors import UserError
from ..jobs.sweep import (SweepOutcome, execute_synth, load_sweep_config, resume_synth,
                          sweep_selectors)
from .console import RichReporter, stdout_console
from .options import OVERWRITE_OPTION, dask_options, local_or_remote, resume_alone
from .tables import synth_table

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console


def _parse_ratios(ctx, param, value: str | None):
    if value is None:
        return None
    try:
        ratios = tuple(float(v) for v in value.split(",") if v.strip() != "")
    except ValueError:
        raise click.BadParameter(f"{value!r} is not a comma-separated list of numbers, "
                                 "e.g. 0,0.1,0.3") from None
    if not ratios:
        raise click.BadParameter("give at least one outlier ratio, e.g. 0,0.1,0.3")
    bad = [r for r in ratios if not 0.0 <= r < 1.0]
    if bad:
        raise click.BadParameter(f"outlier ratio {bad[0]:g} outside [0, 1)")
    return ratios


def _parse_list(ctx, param, value: str | None):
    if value is None:
        return None
    names = tuple(v.strip() for v in value.split(",") if v.strip())
    if not names:
        raise click.BadParameter("give at least one name, e.g. em,ransac")
    return names


@click.command("synth")
@click.option("--out", "out", type=click.Path(file_okay=False), default=None,
              help="Output folder (created): trials.csv, summary.csv, config_resolved.yaml, figures.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), default=None,
              help="YAML with SynthConfig keys (see configs/synth.yaml); omitted keys keep the "
                   "defaults in code, which equal configs/synth.yaml.")
@click.option("--ratios", callback=_parse_ratios, default=None,
              help="Comma-separated outlier ratios in [0, 1), e.g. 0,0.1,0.3.")
@click.option("--trials", type=click.IntRange(min=1), default=None,
              help="Trials per outlier ratio (the motion grows trial by trial).")
@click.option("--hypotheses", type=click.IntRange(min=1), default=None,
              help="Minimal-set hypotheses per trial (default 293, eq. 19).")
@click.option("--landmarks", type=click.IntRange(min=10), default=None,
              help="Landmarks per trial, visible at t-1 and t.")
@click.option("--selectors", callback=_parse_list, default=None,
              help="Comma-separated selector names (default: every registered one plus oracle, "
                   "pnp-magsac, pnp-default).")
@dask_options("the trials", "Worker processes of the local Dask "
              "cluster (0: all cores; 1: no cluster, in this process). Results do not depend "
              "on it.")
@click.option("--seed", type=int, default=None, help="Seed of the whole sweep.")
@click.option("--timing", is_flag=True, default=False,
              help="Also time em, ransac and the default against hypotheses and landmarks "
                   "(Fig. 3): timing.csv and fig3_timing.png.")
@OVERWRITE_OPTION
@click.option("--resume", "resume", type=click.Path(file_okay=False), default=None,
              metavar="OUT", help="Finish the interrupted sweep in folder OUT (give no other "
              "option): its finished trials are kept, the rest are run.")
def synth_cmd(out: str | None, config_path: str | None, ratios, trials, hypotheses, landmarks,
              selectors, workers, scheduler, seed, timing: bool, overwrite: bool,
              resume: str | None) -> None:
    """Reproduce the paper's synthetic experiment (Fig. 2, 3) for every selector.

    Uniform 3D points in front of a KITTI-like stereo camera, a share moved by the true motion
    and the rest by their own random motions, noisy image points triangulated as real frames;
    every selector gets the same landmarks and hypotheses. Writes per-trial and summary CSVs,
    the resolved config and figures to --out, and prints the summary table.

    Ctrl-C (SIGINT) or SIGTERM stops after the next finished trial (exit 130 / 143);
    `emse3 synth --resume OUT` finishes the sweep.
    """
    from ..config import override
    rp = RichReporter()
    if resume is not None:
        resume_alone("a sweep", out=out, config=config_path, ratios=ratios, trials=trials,
                     hypotheses=hypotheses, landmarks=landmarks, selectors=selectors,
                     workers=workers, scheduler=scheduler, seed=seed, timing=timing,
                     overwrite=overwrite)
        outcome = resume_synth(resume, rp)
        if outcome is not None:
            _print_sweep(outcome, rp.console)
        return
    if out is None:
        raise click.UsageError("Missing option '--out' (or --resume OUT).")
    local_or_remote(scheduler, workers, "the trials")
    cfg = load_sweep_config(config_path)
    cfg = override(cfg, "command-line flags", ratios=ratios, trials=trials,
                   hypotheses=hypotheses, landmarks=landmarks, selectors=selectors,
                   workers=workers, seed=seed)
    try:
        chosen, default = sweep_selectors(cfg)
    except UserError as e:
        if selectors:
            raise click.BadParameter(str(e), param_hint="'--selectors'") from None
        raise UserError(f"{config_path}: selectors: {e}") from None
    _print_sweep(execute_synth(out, cfg, chosen, default, timing=timing, scheduler=scheduler,
                               overwrite=overwrite, inputs=[config_path], reporter=rp),
                 rp.console)


def _print_sweep(o: SweepOutcome, err: Console) -> None:
    """The summary table on stdout, the folder (and the trials with errors) on stderr."""
    stdout_console(150).print(synth_table(o.summary, o.default))
    where = (f"on {o.scheduler}" if o.scheduler else
             f"{o.workers} Dask worker{'s' if o.workers > 1 else ''}" if o.workers > 1
             else "in-process")
    err.print(f"wrote {o.out} in {o.wall_s:.1f} s ({where})"
              + (f"; {o.n_errors} trial(s) with errors, see the 'error' column"
                 if o.n_errors else ""))
