"""``emse3 synth``: the paper's synthetic experiment (thin over :mod:`emse3_cli.synth`).

Writes a self-describing folder: ``trials.csv``, ``summary.csv``, ``config_resolved.yaml``,
``README.md`` (formats and conventions) and the figures; ``--timing`` adds ``timing.csv`` and
``fig3_timing.png``.
"""
from __future__ import annotations

import csv
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import click
import yaml
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from .. import __version__
from .. import synth as S
from ..config import from_dict, override, read_yaml_mapping, to_dict
from ..errors import UserError
from ..geometry import FILE_CONVENTION_TEXT
from ..io.output import atomic_open, atomic_write_text, prepare_output_dir
from .run import OVERWRITE_OPTION

#: every file an ``emse3 synth`` folder may hold (checked up front against a user's files).
SYNTH_FILES = ("config_resolved.yaml", "trials.csv", "summary.csv", "README.md", "timing.csv",
               "fig2_errors.png", "failure_rate.png", "nees.png", "fig3_timing.png")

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
    if path is None:
        return S.SynthConfig()
    data = read_yaml_mapping(path)
    data.pop("default_selector", None)
    return from_dict(S.SynthConfig, data, where=str(path))


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.10g}"
    return v


def _write_csv(path: Path, rows: Sequence[dict], columns: Sequence[str]) -> None:
    with atomic_open(path, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k, "")) for k in columns})


def _readme(cfg: S.SynthConfig, selectors, default: str, wall_s: float, timing: bool) -> str:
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
        "## summary.csv (one row per selector, outlier_ratio)",
        "- *_mean_pct, *_median_pct over trials; failure_rate: share of failed trials",
        f"- nees_mean, nees_median over finite NEES; nees_frac_below_95: share of all trials with "
        f"NEES < {S.CHI2_6DOF_95:.4f} (chi2 6 dof 95 %); time_ms_median, time_ms_mean",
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
@click.option("--out", "out", type=click.Path(file_okay=False), required=True,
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
@click.option("--workers", type=click.IntRange(min=0), default=None,
              help="Worker processes (0: all cores). Results do not depend on it.")
@click.option("--seed", type=int, default=None, help="Seed of the whole sweep.")
@click.option("--timing", is_flag=True, default=False,
              help="Also time em, ransac and the default against hypotheses and landmarks "
                   "(Fig. 3): timing.csv and fig3_timing.png.")
@OVERWRITE_OPTION
def synth_cmd(out: str, config_path: str | None, ratios, trials, hypotheses, landmarks,
              selectors, workers, seed, timing: bool, overwrite: bool) -> None:
    """Reproduce the paper's synthetic experiment (Fig. 2, 3) for every selector.

    Uniform 3D points in front of a KITTI-like stereo camera, a share moved by the true motion
    and the rest by their own random motions, noisy image points triangulated as real frames;
    every selector gets the same landmarks and hypotheses. Writes per-trial and summary CSVs,
    the resolved config and figures to --out, and prints the summary table.
    """
    cfg = _load_config(config_path)
    cfg = override(cfg, "command-line flags", ratios=ratios, trials=trials,
                   hypotheses=hypotheses, landmarks=landmarks, selectors=selectors,
                   workers=workers, seed=seed)
    known = S.selector_names()
    default = S.default_selector()
    chosen = tuple(cfg.selectors) or tuple(known)
    unknown = [s for s in chosen if s not in known]
    if unknown:
        msg = f"unknown selector {unknown[0]!r}; known: {', '.join(known)}"
        if selectors:
            raise click.BadParameter(msg, param_hint="'--selectors'")
        raise UserError(f"{config_path}: selectors: {msg}")
    n_proc = S.n_workers(cfg.workers)
    od = prepare_output_dir(out, "synth", [config_path], overwrite, writes=SYNTH_FILES)
    outdir = od.path

    resolved = {"default_selector": default, **to_dict(cfg), "selectors": list(chosen),
                "workers": n_proc}
    header = ("# emse3 synth: resolved configuration (SynthConfig, emse3_cli/synth.py; 'select' is\n"
              f"# emse3_cli.select.SelectConfig). emse3 {__version__}. Lengths m, angles deg, image\n"
              "# noise px. default_selector is informational (the core's DEFAULT_SELECTOR).\n"
              "# Reproduce: emse3 synth --config config_resolved.yaml --out DIR\n")
    atomic_write_text(od.file("config_resolved.yaml"),
                      header + yaml.safe_dump(resolved, sort_keys=False, default_flow_style=None))

    err = Console(stderr=True)
    trials_path = od.file("trials.csv")     # streamed per trial, then rewritten sorted
    t_start = time.perf_counter()
    n_tasks = len(cfg.ratios) * cfg.trials
    with trials_path.open("w", newline="", encoding="utf-8") as fh, Progress(
            TextColumn("[bold]synth[/]"), BarColumn(), MofNCompleteColumn(),
            TextColumn("trials"), TimeElapsedColumn(), console=err, transient=False) as prog:
        w = csv.DictWriter(fh, fieldnames=list(S.TRIAL_COLUMNS), extrasaction="ignore")
        w.writeheader()
        task = prog.add_task("sweep", total=n_tasks)

        def on_trial(rows):
            for r in rows:
                w.writerow({k: _fmt(r.get(k, "")) for k in S.TRIAL_COLUMNS})
            fh.flush()
            prog.advance(task)

        rows = S.run_sweep(cfg, chosen, workers=n_proc, on_trial=on_trial)
    _write_csv(trials_path, rows, S.TRIAL_COLUMNS)   # again, sorted (arrival order varies)
    summary = S.summarize(rows, cfg.failure_pct)
    _write_csv(od.file("summary.csv"), summary, S.SUMMARY_COLUMNS)

    from .. import plots
    plots.synth_errors(summary, od.file("fig2_errors.png"), default=default)
    plots.synth_failure_rate(summary, od.file("failure_rate.png"), default=default,
                             failure_pct=cfg.failure_pct)
    plots.synth_nees(summary, od.file("nees.png"), default=default)

    if timing:
        registry = [s for s in S.selector_names() if s not in S.REFERENCES]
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
    out_console = Console()
    if not out_console.is_terminal:   # files and pipes: wide enough for the whole table
        out_console = Console(width=150)
    out_console.print(_table(summary, default))
    n_err = sum(r["n_errors"] for r in summary)
    err.print(f"wrote {outdir} in {wall:.1f} s ({n_proc} worker{'s' if n_proc > 1 else ''})"
              + (f"; {n_err} trial(s) with errors, see the 'error' column" if n_err else ""))
