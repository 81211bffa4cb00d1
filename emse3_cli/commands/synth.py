"""``emse3 synth``: the paper's synthetic experiment (thin over :mod:`emse3_cli.synth`).

Writes a self-describing folder: ``trials.csv``, ``summary.csv``, ``config_resolved.yaml``,
``README.md`` (formats and conventions) and the figures; ``--timing`` adds ``timing.csv`` and
``fig3_timing.png``.
"""
from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import click

from .. import __version__
from ..errors import UserError, shown
from .run import OVERWRITE_OPTION, dask_options, local_or_remote

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from rich.console import Console
    from rich.table import Table
    from .. import synth as S

#: every file an ``emse3 synth`` folder may hold (checked up front against a user's files).
SYNTH_FILES = ("config_resolved.yaml", "trials.csv", "summary.csv", "README.md", "timing.csv",
               "fig2_errors.png", "failure_rate.png", "nees.png", "fig3_timing.png",
               "status.json", "trials_partial.jsonl")
#: the journal of finished trials (exact values, one JSON list of rows per line), kept until
#: the sweep completes; ``--resume`` skips the trials it holds
JOURNAL = "trials_partial.jsonl"

_FIGURES = {
    "fig2_errors.png": "Fig. 2 pair: mean translation / rotation error (eq. 21, 22) vs outlier ratio, log y",
    "failure_rate.png": "share of trials with translation error > failure_pct vs outlier ratio",
    "nees.png": "mean NEES (6 dof, reference 6) and share below the chi2(6) 95 % quantile",
}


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


def _load_config(path: str | None) -> S.SynthConfig:
    """Code defaults, or a YAML of SynthConfig keys (``default_selector`` of a
    config_resolved.yaml is informational and skipped)."""
    from .. import synth as S
    from ..config import from_dict, read_yaml_mapping
    if path is None:
        return S.SynthConfig()
    data = read_yaml_mapping(path)
    data.pop("default_selector", None)
    data.pop("scheduler", None)        # where a sweep ran, not how
    return from_dict(S.SynthConfig, data, where=str(path))


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.10g}"
    return v


def _write_csv(path: Path, rows: Sequence[dict], columns: Sequence[str]) -> None:
    from ..io.output import atomic_open
    with atomic_open(path, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k, "")) for k in columns})


def _readme(cfg: S.SynthConfig, selectors, default: str, wall_s: float, timing: bool) -> str:
    from ..geometry import FILE_CONVENTION_TEXT
    from ..metrics.motion import CHI2_6_95
    figs = dict(_FIGURES)
    if timing:
        figs["fig3_timing.png"] = "Fig. 3 pair: median selector time vs hypotheses and vs landmarks"
    lines = [
        "# emse3 synth results",
        "",
        f"emse3 {__version__}; command: `{' '.join(['emse3', *sys.argv[1:]])}`; "
        f"wall time {wall_s:.1f} s.",
        "The experiment is described in `emse3_cli/synth.py` (module docstring); the full "
        "configuration is in `config_resolved.yaml`: rerunning with `--config config_resolved.yaml` "
        "reproduces every column except the times.",
        "",
        f"Selectors: {', '.join(selectors)}. Default selector (what `emse3 run` uses): `{default}`.",
        "`oracle` = HEIV on exactly the true inliers; `pnp-*` = OpenCV solvePnPRansac peers.",
        "",
        "## trials.csv (one row per selector, outlier_ratio, trial)",
        "- trans_err_pct: eq. 21, 100 |v - v_true| / |v_true|; rot_err_pct: eq. 22, "
        "100 angle(q* q_true) / angle(q_true)",
        "- nees: e^T S^-1 e, 6 dof, e = (t_est - t_true, rotvec(R_est R_true^T)), S the reported "
        "covariance in the convention: " + FILE_CONVENTION_TEXT + "; empty/nan: no covariance",
        "- time_ms: wall time of the selector call, plus the shared hypothesis generation for "
        "selectors that use hypotheses (all but oracle and pnp-*); triangulation not timed",
        "- n_landmarks, n_hypotheses (0: none used), n_true_inliers, n_inliers (the selector's "
        "inlier landmarks, -1: not reported), inlier_recall, inlier_precision against the truth",
        f"- failed: trans_err_pct > {cfg.failure_pct:g}; converged, iterations: as the selector "
        "reports; trans_err_m, rot_err_deg: absolute errors; true_trans_m, true_rot_deg: size of "
        "the true motion; error: exception or flagged failure, empty if none",
        "",
        "## status.json",
        "- status (partial while the sweep runs or after an interrupt, complete, failed), "
        "trials_done / trials_total, emse3_version, config_sha256; while not complete, "
        f"`{JOURNAL}` holds the finished trials and `emse3 synth --resume DIR` finishes the sweep",
        "",
        "## summary.csv (one row per selector, outlier_ratio)",
        "- *_mean_pct, *_median_pct over trials; failure_rate: share of failed trials",
        f"- nees_mean, nees_median over finite NEES; nees_frac_below_95: share of all trials with "
        f"NEES < {CHI2_6_95:.4f} (chi2 6 dof 95 %); time_ms_median, time_ms_mean",
        "",
        "## figures",
        *[f"- {k}: {v}" for k, v in figs.items()],
    ]
    if timing:
        lines += ["", "## timing.csv",
                  "- sweep (hypotheses | landmarks), selector, n_hypotheses, n_landmarks, trial; "
                  "select_ms: the selector call alone; hypgen_ms: hypothesis generation; "
                  "total_ms: both"]
    return "\n".join(lines) + "\n"


def _table(summary: Sequence[dict], default: str) -> Table:
    from rich.table import Table
    t = Table(title="emse3 synth: mean over trials (eq. 21, 22)", show_lines=False)
    for col, just in (("selector", "left"), ("outliers %", "right"), ("trans %", "right"),
                      ("rot %", "right"), ("trans med %", "right"), ("rot med %", "right"),
                      ("fail %", "right"), ("NEES mean", "right"), ("NEES<95", "right"),
                      ("ms med", "right")):
        t.add_column(col, justify=just)
    prev = None
    for r in summary:
        if prev is not None and r["selector"] != prev:
            t.add_section()
        prev = r["selector"]
        name = f"{r['selector']}*" if r["selector"] == default else r["selector"]
        t.add_row(name, f"{100 * r['outlier_ratio']:.0f}", f"{r['trans_err_mean_pct']:.3g}",
                  f"{r['rot_err_mean_pct']:.3g}", f"{r['trans_err_median_pct']:.3g}",
                  f"{r['rot_err_median_pct']:.3g}", f"{100 * r['failure_rate']:.1f}",
                  f"{r['nees_mean']:.3g}", f"{r['nees_frac_below_95']:.2f}",
                  f"{r['time_ms_median']:.2f}")
    t.caption = f"* default selector ({default})"
    return t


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
    from .. import synth as S
    from ..select import DEFAULT_SELECTOR, SYNTH_SELECTORS
    from ..config import override
    from ..io.output import prepare_output_dir
    from rich.console import Console
    if resume is not None:
        from .run import resume_alone
        resume_alone("a sweep", out=out, config=config_path, ratios=ratios, trials=trials,
                     hypotheses=hypotheses, landmarks=landmarks, selectors=selectors,
                     workers=workers, scheduler=scheduler, seed=seed, timing=timing,
                     overwrite=overwrite)
        resume_synth(resume, Console(stderr=True))
        return
    if out is None:
        raise click.UsageError("Missing option '--out' (or --resume OUT).")
    local_or_remote(scheduler, workers, "the trials")
    cfg = _load_config(config_path)
    cfg = override(cfg, "command-line flags", ratios=ratios, trials=trials,
                   hypotheses=hypotheses, landmarks=landmarks, selectors=selectors,
                   workers=workers, seed=seed)
    known = list(SYNTH_SELECTORS)
    default = DEFAULT_SELECTOR
    chosen = tuple(cfg.selectors) or tuple(known)
    unknown = [s for s in chosen if s not in known]
    if unknown:
        msg = f"unknown selector {unknown[0]!r}; known: {', '.join(known)}"
        if selectors:
            raise click.BadParameter(msg, param_hint="'--selectors'")
        raise UserError(f"{config_path}: selectors: {msg}")
    n_proc = S.n_workers(cfg.workers)
    od = prepare_output_dir(out, "synth", [config_path], overwrite, writes=SYNTH_FILES)
    execute_synth(od, cfg, chosen, default, n_proc, timing, Console(stderr=True),
                  scheduler=scheduler)


def _resolved(cfg: S.SynthConfig, chosen, default: str, n_proc: int,
              scheduler: str | None = None) -> dict:
    from ..config import to_dict
    doc = {"default_selector": default, **to_dict(cfg), "selectors": list(chosen),
           "workers": n_proc}
    if scheduler is not None:     # where the trials ran (the results do not depend on it)
        doc["scheduler"] = scheduler
    return doc


def _write_status(od, resolved: dict, status: str, done: int, total: int, timing: bool,
                  **extra) -> None:
    from ..io.output import atomic_write_text
    from ..io.results import config_hash, json_clean
    doc = {"status": status, "command": "synth", "emse3_version": __version__,
           "config_sha256": config_hash(resolved), "trials_done": done, "trials_total": total,
           "timing": timing, **extra}
    atomic_write_text(od.file("status.json"), json.dumps(json_clean(doc), indent=2) + "\n")


def read_journal(path: Path) -> list[dict]:
    """The rows of every finished trial in a journal (a torn last line is dropped)."""
    rows: list[dict] = []
    if not path.is_file():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            trial = json.loads(line)
        except ValueError:
            break                      # the line being written when the process died
        rows.extend(trial)
    return rows


def execute_synth(od, cfg: S.SynthConfig, chosen, default: str, n_proc: int, timing: bool,
                  err: Console, done_rows: list[dict] | None = None,
                  scheduler: str | None = None) -> None:
    """The sweep into the prepared folder ``od`` (status.json partial -> complete); with
    ``done_rows`` (``--resume``) the trials they hold are kept and not run again. SIGINT /
    SIGTERM stop at the next finished trial (status partial, trials.csv and summary.csv of the
    trials done; exit 130 / 143)."""
    import yaml
    from .. import synth as S
    from ..select import REFERENCES, SYNTH_SELECTORS
    from ..io.output import atomic_write_text
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
    from ..errors import Interrupted
    from ..interrupts import StopRequest, signal_name
    outdir = od.path
    resolved = _resolved(cfg, chosen, default, n_proc, scheduler)
    header = ("# emse3 synth: resolved configuration (SynthConfig, emse3_cli/synth.py; 'select' is\n"
              f"# emse3_cli.select.SelectConfig). emse3 {__version__}. Lengths m, angles deg, image\n"
              "# noise px. default_selector is informational (the core's DEFAULT_SELECTOR).\n"
              "# Reproduce: emse3 synth --config config_resolved.yaml --out DIR\n")
    atomic_write_text(od.file("config_resolved.yaml"),
                      header + yaml.safe_dump(resolved, sort_keys=False, default_flow_style=None))
    n_tasks = len(cfg.ratios) * cfg.trials
    done_rows = list(done_rows or [])
    skip = S.trial_keys(done_rows)
    _write_status(od, resolved, "partial", len(skip), n_tasks, timing)
    journal = od.file(JOURNAL)
    if done_rows:        # rebuild the journal from what was read (drops a torn last line)
        by_trial: dict = {}
        for r in done_rows:
            by_trial.setdefault((float(r["outlier_ratio"]), int(r["trial"])), []).append(r)
        atomic_write_text(journal, "".join(json.dumps(v) + "\n" for v in by_trial.values()))
    else:
        atomic_write_text(journal, "")
    t_start = time.perf_counter()
    rows = list(done_rows)
    stop = StopRequest()

    def write_tables() -> list[dict]:
        """trials.csv and summary.csv of the trials in ``rows``; returns the summary."""
        S.sort_rows(rows, chosen)
        _write_csv(od.file("trials.csv"), rows, S.TRIAL_COLUMNS)
        summary = S.summarize(rows, cfg.failure_pct)
        _write_csv(od.file("summary.csv"), summary, S.SUMMARY_COLUMNS)
        return summary

    try:
        with stop, journal.open("a", encoding="utf-8") as fh, Progress(
                TextColumn("[bold]synth[/]"), BarColumn(), MofNCompleteColumn(),
                TextColumn("trials"), TimeElapsedColumn(), console=err, transient=False) as prog:
            task = prog.add_task("sweep", total=n_tasks, completed=len(skip))

            def on_trial(trial_rows):
                fh.write(json.dumps(trial_rows) + "\n")
                fh.flush()
                rows.extend(trial_rows)
                prog.advance(task)
                if stop.requested:
                    raise Interrupted(stop.signum)

            S.run_sweep(cfg, chosen, workers=n_proc, on_trial=on_trial, skip=skip,
                        scheduler=scheduler)
    except Interrupted as e:
        write_tables()
        done = len(S.trial_keys(rows))
        hint = f"emse3 synth --resume {shown(outdir)}"
        _write_status(od, resolved, "partial", done, n_tasks, timing,
                      interrupted_by=signal_name(e.signum), resume=hint)
        raise Interrupted(e.signum, f"{signal_name(e.signum)} after {done} of {n_tasks} trials: "
                          f"{shown(outdir)} holds them (status.json partial; trials.csv and "
                          f"summary.csv of the trials done); resume with: {hint}") from None
    except Exception as e:
        _write_status(od, resolved, "failed", len(S.trial_keys(rows)), n_tasks, timing,
                      error=f"{type(e).__name__}: {e}")
        raise
    summary = write_tables()

    from ..plots import synth as plots
    plots.synth_errors(summary, od.file("fig2_errors.png"), default=default)
    plots.synth_failure_rate(summary, od.file("failure_rate.png"), default=default,
                             failure_pct=cfg.failure_pct)
    plots.synth_nees(summary, od.file("nees.png"), default=default)

    if timing:
        registry = [s for s in SYNTH_SELECTORS if s not in REFERENCES]
        tsel = [s for s in dict.fromkeys(["em", "ransac", default]) if s in registry]
        tc = cfg.timing
        with Progress(TextColumn("[bold]timing[/]"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=err) as prog:
            task = prog.add_task("timing", total=len(tc.hypotheses) + len(tc.landmarks))
            trows = S.run_timing(cfg, tsel, on_point=lambda: prog.advance(task))
        _write_csv(od.file("timing.csv"), trows, S.TIMING_COLUMNS)
        plots.synth_timing(trows, od.file("fig3_timing.png"), default=default)

    wall = time.perf_counter() - t_start
    atomic_write_text(od.file("README.md"), _readme(cfg, chosen, default, wall, timing))
    _write_status(od, resolved, "complete", n_tasks, n_tasks, timing)
    (outdir / JOURNAL).unlink(missing_ok=True)
    out_console = Console()
    if not out_console.is_terminal:   # files and pipes: wide enough for the whole table
        out_console = Console(width=150)
    out_console.print(_table(summary, default))
    n_err = sum(r["n_errors"] for r in summary)
    where = (f"on {scheduler}" if scheduler else
             f"{n_proc} Dask worker{'s' if n_proc > 1 else ''}" if n_proc > 1 else "in-process")
    err.print(f"wrote {outdir} in {wall:.1f} s ({where})"
              + (f"; {n_err} trial(s) with errors, see the 'error' column" if n_err else ""))


def resume_synth(out: str, err: Console) -> None:
    """``emse3 synth --resume OUT``: finish an interrupted sweep, keeping its finished trials."""
    from .. import synth as S
    from ..select import DEFAULT_SELECTOR, SYNTH_SELECTORS
    from ..config import from_dict, read_yaml_mapping
    from ..io.output import reopen_output_dir
    from ..io.results import config_hash
    od = reopen_output_dir(out, "synth")
    folder = od.path
    try:
        status = json.loads((folder / "status.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise UserError(f"{shown(folder / 'status.json')}: missing or unreadable, so the sweep "
                        "cannot be resumed (start it again with --overwrite)") from None
    if status.get("status") == "complete":
        err.print(f"{shown(folder)}: the sweep is complete; nothing to resume", markup=False,
                  highlight=False)
        return
    cfg_path = folder / "config_resolved.yaml"
    data = read_yaml_mapping(cfg_path)
    default = data.pop("default_selector", DEFAULT_SELECTOR)
    scheduler = data.pop("scheduler", None)
    chosen = tuple(data.get("selectors") or SYNTH_SELECTORS)
    cfg = from_dict(S.SynthConfig, data, where=str(cfg_path))
    n_proc = int(data.get("workers") or S.n_workers(cfg.workers))
    resolved = _resolved(cfg, chosen, default, n_proc, scheduler)
    if config_hash(resolved) != status.get("config_sha256"):
        raise UserError(f"{shown(cfg_path)}: changed since the sweep started (its hash differs "
                        "from status.json's); start it again with --overwrite")
    rows = read_journal(folder / JOURNAL)
    err.print(f"emse3 {__version__} synth --resume: {len(S.trial_keys(rows))} "
              f"of {len(cfg.ratios) * cfg.trials} trials done -> {shown(folder)}", markup=False,
              highlight=False)
    execute_synth(od, cfg, chosen, default, n_proc, bool(status.get("timing")), err,
                  done_rows=rows, scheduler=scheduler)
