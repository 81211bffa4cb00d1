"""The sweep job: the paper's synthetic experiment into a folder (``emse3 synth``, thin over
:mod:`emse3_cli.synth`), and the comparison of such folders (``emse3 compare DIR...``).

A sweep writes a self-describing folder: ``trials.csv``, ``summary.csv``,
``config_resolved.yaml``, ``README.md`` (formats and conventions) and the figures; ``--timing``
adds ``timing.csv`` and ``fig3_timing.png``. While it runs, ``status.json`` says ``partial``
and a journal keeps every finished trial (:func:`resume_synth` goes on from it).
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from .. import __version__
from ..errors import UserError, shown
from .failures import write_status
from .progress import SILENT, ProgressSpec, Reporter

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    from .. import synth as S

__all__ = ["SweepOutcome", "SweepsCompared", "execute_synth", "resume_synth",
           "load_sweep_config", "sweep_selectors", "read_journal", "is_synth_folder",
           "compare_sweeps", "SYNTH_FILES", "JOURNAL"]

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


def load_sweep_config(path: str | None) -> S.SynthConfig:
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


def _readme(cfg: S.SynthConfig, selectors, default: str, wall_s: float, timing: bool) -> str:
    from ..chi2 import CHI2_6_95
    from ..geometry import FILE_CONVENTION_TEXT
    figs = dict(_FIGURES)
    if timing:
        figs["fig3_timing.png"] = "Fig. 3 pair: median selector time vs hypotheses and vs landmarks"
    lines = [
        "# emse3 synth results",
        "",
        f"emse3 {__version__}; command: `{' '.join(['emse3', *sys.argv[1:]])}`; "
        f"wall time {wall_s:.1f} s.",
        "The experiment is described in `emse3_cli/synth/` (the package docstring); the full "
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
    from ..io.results import config_hash
    write_status(od, "status.json", {
        "status": status, "command": "synth", "emse3_version": __version__,
        "config_sha256": config_hash(resolved), "trials_done": done, "trials_total": total,
        "timing": timing, **extra})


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


def sweep_selectors(cfg: S.SynthConfig) -> tuple[tuple, str]:
    """(the selectors a sweep of ``cfg`` runs: its own or every known one, the default
    selector). Raises UserError naming the first unknown one (and the known ones)."""
    from ..select import DEFAULT_SELECTOR, SYNTH_SELECTORS
    known = list(SYNTH_SELECTORS)
    chosen = tuple(cfg.selectors) or tuple(known)
    unknown = [s for s in chosen if s not in known]
    if unknown:
        raise UserError(f"unknown selector {unknown[0]!r}; known: {', '.join(known)}")
    return chosen, DEFAULT_SELECTOR


@dataclass(frozen=True, eq=False)
class SweepOutcome:
    """A sweep folder the job has written (status.json complete, the CSVs, figures, README):
    nothing is left to write.

    Attributes
    ----------
    out : Path   the folder
    summary : tuple of dict   summary.csv's rows (selector, outlier ratio)
    default : str   the default selector
    wall_s : float   the sweep's wall time, s
    workers : int   Dask workers of the local cluster (1: in-process)
    scheduler : str or None   the address of the cluster the trials ran on
    """

    out: Path
    summary: tuple
    default: str
    wall_s: float
    workers: int
    scheduler: str | None = None

    @property
    def n_errors(self) -> int:
        """Trials with errors (their rows' ``error`` column says which)."""
        return sum(r["n_errors"] for r in self.summary)


def execute_synth(out, cfg: S.SynthConfig, chosen, default: str, *, timing: bool = False,
                  scheduler: str | None = None, overwrite: bool = False, inputs=(),
                  reporter: Reporter = SILENT) -> SweepOutcome:
    """The sweep of ``cfg`` over the selectors ``chosen`` into the folder ``out`` (checked and
    prepared first, :func:`emse3_cli.io.output.prepare_output_dir`; ``overwrite`` replaces an
    earlier sweep there; ``inputs`` must not lie in it); status.json partial -> complete.
    SIGINT / SIGTERM stop at the next finished trial (status partial, trials.csv and
    summary.csv of the trials done, :class:`~emse3_cli.errors.Interrupted`)."""
    from .. import synth as S
    from ..io.output import prepare_output_dir
    n_proc = S.n_workers(cfg.workers)
    od = prepare_output_dir(out, "synth", inputs, overwrite, writes=SYNTH_FILES)
    return _sweep(od, cfg, chosen, default, n_proc, timing, reporter, scheduler=scheduler)


def _sweep(od, cfg: S.SynthConfig, chosen, default: str, n_proc: int, timing: bool,
           reporter: Reporter, done_rows: list[dict] | None = None,
           scheduler: str | None = None) -> SweepOutcome:
    """The sweep into the prepared folder ``od``; with ``done_rows`` (``--resume``) the trials
    they hold are kept and not run again."""
    from ..compare.tables import csv_value_g10, write_csv
    from ..select import REFERENCES, SYNTH_SELECTORS
    import yaml
    from .. import synth as S
    from ..io.output import atomic_write_text, named_errors
    from ..errors import Interrupted
    from ..interrupts import StopRequest, signal_name
    outdir = od.path
    resolved = _resolved(cfg, chosen, default, n_proc, scheduler)
    header = ("# emse3 synth: resolved configuration (SynthConfig, emse3_cli/synth/config.py; 'select' is\n"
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
        write_csv(od.file("trials.csv"), S.TRIAL_COLUMNS, rows, cell=csv_value_g10)
        summary = S.summarize(rows, cfg.failure_pct)
        write_csv(od.file("summary.csv"), S.SUMMARY_COLUMNS, summary, cell=csv_value_g10)
        return summary

    try:
        with stop, named_errors(journal), journal.open("a", encoding="utf-8") as fh, \
                reporter.progress(ProgressSpec("synth", unit="trials"), n_tasks,
                                  len(skip)) as task:

            def on_trial(trial_rows):
                with named_errors(journal):          # a full disk: name the file
                    fh.write(json.dumps(trial_rows) + "\n")
                    fh.flush()
                rows.extend(trial_rows)
                task.update(advance=1)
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
        try:
            _write_status(od, resolved, "failed", len(S.trial_keys(rows)), n_tasks, timing,
                          error=f"{type(e).__name__}: {e}")
        except OSError:       # the full disk that stopped the sweep: its own error says why
            pass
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
        with reporter.progress(ProgressSpec("timing"),
                               len(tc.hypotheses) + len(tc.landmarks)) as task:
            trows = S.run_timing(cfg, tsel, on_point=lambda: task.update(advance=1))
        write_csv(od.file("timing.csv"), S.TIMING_COLUMNS, trows, cell=csv_value_g10)
        plots.synth_timing(trows, od.file("fig3_timing.png"), default=default)

    wall = time.perf_counter() - t_start
    atomic_write_text(od.file("README.md"), _readme(cfg, chosen, default, wall, timing))
    _write_status(od, resolved, "complete", n_tasks, n_tasks, timing)
    (outdir / JOURNAL).unlink(missing_ok=True)
    return SweepOutcome(Path(outdir), tuple(summary), default, wall, n_proc, scheduler)


def resume_synth(out: str, reporter: Reporter = SILENT) -> SweepOutcome | None:
    """``emse3 synth --resume OUT``: finish an interrupted sweep, keeping its finished trials;
    None when it is complete already."""
    from ..select import DEFAULT_SELECTOR, SYNTH_SELECTORS
    from .. import synth as S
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
        reporter.line(f"{shown(folder)}: the sweep is complete; nothing to resume")
        return None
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
    reporter.line(f"emse3 {__version__} synth --resume: {len(S.trial_keys(rows))} "
                  f"of {len(cfg.ratios) * cfg.trials} trials done -> {shown(folder)}")
    return _sweep(od, cfg, chosen, default, n_proc, bool(status.get("timing")), reporter,
                  done_rows=rows, scheduler=scheduler)


def is_synth_folder(p: Path) -> bool:
    """``p`` is a folder ``emse3 synth`` wrote (its .emse3.json says so)."""
    from ..io.output import read_manifest
    m = read_manifest(p) if p.is_dir() else None
    return m is not None and m.get("command") == "synth"


@dataclass(frozen=True, eq=False)
class SweepsCompared:
    """The comparison of sweep folders, written into ``out`` when it is returned
    (:func:`emse3_cli.compare.synth.execute_compare_synth`: figures, synth_summary.csv / .md).

    Attributes
    ----------
    out : str   the folder
    rows : list of dict   the table's rows
    files : list of str   the files written
    notes : list of str   what is missing and why
    title : str   the table's title
    columns : list of str   the table's headers
    cells : list of (section key, list of str)   its rows, formatted; a new key starts a section
    """

    out: str
    rows: list
    files: list
    notes: list
    title: str
    columns: list
    cells: list


def compare_sweeps(paths: list[Path], out: str | None, overwrite: bool = False,
                   reporter: Reporter = SILENT, sequence_options=()) -> SweepsCompared:
    """Overlay the sweeps of the synth folders ``paths`` into ``out`` (``emse3 compare
    DIR...``). Raises UserError when one of them is not a synth folder, or when
    ``sequence_options`` (the options given that apply to a sequence) is not empty."""
    from ..compare.synth import execute_compare_synth
    bad = next((p for p in paths if not is_synth_folder(p)), None)
    if bad is not None:
        raise UserError(f"{shown(bad)}: not an emse3 synth folder (compare takes either "
                        "synth folders or one sequence folder, not both)")
    if sequence_options:
        raise UserError(f"{sequence_options[0]}: applies to a sequence, not to synth folders "
                        "(drop it)")
    res = execute_compare_synth(list(paths), out, overwrite)
    for n in res["notes"]:
        reporter.line(f"note: {n}")
    return SweepsCompared(res["out"], res["rows"], res["files"], res["notes"], res["title"],
                          res["columns"], res["cells"])
