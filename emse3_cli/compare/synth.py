"""``emse3 compare SYNTH_DIR [SYNTH_DIR ...]``: synthetic sweeps of ``emse3 synth`` overlaid.

Reads each folder's ``summary.csv`` (one row per selector and outlier ratio), its
``config_resolved.yaml`` (to name what differs between folders, e.g. the hypothesis count) and,
when present, ``timing.csv``; writes into the comparison folder, each figure as PNG and as vector
PDF:

- ``fig2_errors``: the paper's Fig. 2: mean translation (eq. 21) and rotation (eq. 22) error
  against the outlier percentage;
- ``fig2_failure_nees``: failure rate, mean NEES and the share of trials with NEES below the
  χ²(6) 95 % quantile against the outlier percentage;
- ``fig3_timing`` (when a folder has ``timing.csv``): the paper's Fig. 3: median time per
  estimate against the number of hypotheses and of landmarks;
- ``synth_summary.csv`` / ``synth_summary.md``: the overlaid summaries in one table.

Colour names the selector, line style the folder.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..errors import UserError, shown
from .tables import markdown_table, write_csv

__all__ = ["SYNTH_COMPARE_FILES", "execute_compare_synth", "read_synth_folder"]

SYNTH_COMPARE_FILES = ("fig2_errors.png", "fig2_errors.pdf", "fig2_failure_nees.png",
                       "fig2_failure_nees.pdf", "fig3_timing.png", "fig3_timing.pdf",
                       "synth_summary.csv", "synth_summary.md")
_NUM = ("outlier_ratio", "trans_err_mean_pct", "rot_err_mean_pct", "trans_err_median_pct",
        "rot_err_median_pct", "failure_rate", "nees_mean", "nees_frac_below_95",
        "time_ms_median")
_TABLE_COLUMNS = ("source", "selector", "outliers_pct", "trans_err_mean_pct", "rot_err_mean_pct",
                  "trans_err_median_pct", "rot_err_median_pct", "failure_pct", "nees_mean",
                  "nees_frac_below_95", "time_ms_median")
_TABLE_HEAD = {"source": "sweep", "outliers_pct": "outliers %", "trans_err_mean_pct": "trans %",
               "rot_err_mean_pct": "rot %", "trans_err_median_pct": "trans med %",
               "rot_err_median_pct": "rot med %", "failure_pct": "fail %",
               "nees_mean": "NEES mean", "nees_frac_below_95": "NEES<95 share",
               "time_ms_median": "ms median"}


def _float(v: str) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _read_csv(p: Path) -> list[dict]:
    with p.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def read_synth_folder(path: Path) -> dict:
    """``summary`` rows (numbers as floats), ``timing`` rows or None, ``config`` (dict)."""
    import yaml

    from ..config import safe_load_yaml
    cfg_path = path / "config_resolved.yaml"
    try:
        summary = _read_csv(path / "summary.csv")
        config = safe_load_yaml(cfg_path.read_text(encoding="utf-8")) or {}
    except FileNotFoundError as e:
        raise UserError(f"{shown(e.filename)}: missing from the synth folder (run emse3 synth "
                        "again)") from None
    except yaml.YAMLError:
        raise UserError(f"{shown(cfg_path)}: not valid YAML (run emse3 synth again)") from None
    for r in summary:
        for k in _NUM:
            r[k] = _float(r.get(k))
    timing = None
    if (path / "timing.csv").is_file():
        timing = _read_csv(path / "timing.csv")
    return {"path": path, "summary": summary, "timing": timing, "config": config}


def _tags(folders: list[dict]) -> list[str]:
    """A short name per folder: the config values that differ between them, else the folder name."""
    if len(folders) == 1:
        return [folders[0]["path"].name]
    keys = sorted({k for f in folders for k, v in f["config"].items()
                   if isinstance(v, (int, float, str))
                   and k not in ("workers", "default_selector")})
    diff = [k for k in keys if len({repr(f["config"].get(k)) for f in folders}) > 1]
    tags = [", ".join(f"{k} {f['config'].get(k)}" for k in diff) for f in folders]
    if not diff or len(set(tags)) < len(tags):
        tags = [f["path"].name for f in folders]
    if len(set(tags)) < len(tags):
        tags = [f"{t} ({i + 1})" for i, t in enumerate(tags)]
    return tags


def execute_compare_synth(paths: list[Path], out: str | None, overwrite: bool) -> dict:
    """Overlay the synth folders ``paths`` into ``out`` (module docstring); returns ``out``,
    ``rows`` (the table's dicts), ``files``, ``notes`` (what is missing and why), ``title``,
    ``columns`` and ``cells`` (the table's headers and formatted rows, the row's key for its
    section: what a terminal table shows)."""
    from ..io.output import atomic_write_text, prepare_output_dir
    from ..plots import synth_overlay as PS
    folders = [read_synth_folder(p) for p in paths]
    tags = _tags(folders)
    outdir = Path(out) if out is not None else Path("emse3_compare") / "synth"
    od = prepare_output_dir(outdir, "compare", paths, overwrite, writes=SYNTH_COMPARE_FILES)
    series = [(tag, f) for tag, f in zip(tags, folders)]
    title = "synthetic sweep" + ("s: " + "; ".join(tags) if len(tags) > 1 else f" {tags[0]}")
    files = []
    for stem, fn in (("fig2_errors", PS.overlay_errors), ("fig2_failure_nees",
                                                          PS.overlay_failure_nees)):
        for ext in ("png", "pdf"):
            fn(series, od.file(f"{stem}.{ext}"), title=title)
            files.append(f"{stem}.{ext}")
    timed = [(tag, f) for tag, f in series if f["timing"]]
    notes = []
    if timed:
        for ext in ("png", "pdf"):
            PS.overlay_timing(timed, od.file(f"fig3_timing.{ext}"),
                              title="time per estimate, sweep " + "; ".join(t for t, _ in timed))
            files.append(f"fig3_timing.{ext}")
    else:
        notes.append("no fig3_timing: no folder has timing.csv (run emse3 synth --timing)")
    rows = []
    for tag, f in series:
        for r in f["summary"]:
            rows.append({"source": tag, "selector": r["selector"],
                         "outliers_pct": 100 * r["outlier_ratio"],
                         **{k: r[k] for k in _TABLE_COLUMNS[3:7]},
                         "failure_pct": 100 * r["failure_rate"], "nees_mean": r["nees_mean"],
                         "nees_frac_below_95": r["nees_frac_below_95"],
                         "time_ms_median": r["time_ms_median"]})
    write_csv(od.file("synth_summary.csv"), _TABLE_COLUMNS, rows)
    files.append("synth_summary.csv")
    fmts = {"outliers_pct": ".0f", "failure_pct": ".1f", "nees_frac_below_95": ".2f",
            "time_ms_median": ".2f"}
    md = ["# emse3 compare: " + title, "",
          "Sweeps (folders): " + "; ".join(f"`{tag}` = {shown(f['path'])}" for tag, f in series),
          "", "Per selector and outlier percentage, over the sweep's trials: mean and median "
          "translation (eq. 21) and rotation (eq. 22) error in % of the true motion; fail %: "
          "share of trials whose translation error exceeds the sweep's failure_pct; NEES mean "
          "(6 dof; 6 for an honest covariance) and the share of trials below the chi2(6) 95 % "
          "quantile (0.95 for an honest covariance); median time per estimate (ms).", "",
          markdown_table(_TABLE_COLUMNS, rows, fmts, _TABLE_HEAD), "",
          "Figures (PNG and PDF): `fig2_errors` (Fig. 2), `fig2_failure_nees` (failure rate, "
          "NEES)" + (", `fig3_timing` (Fig. 3)" if timed else "") + ". Colour: selector; line "
          "style: sweep.", ""]
    if notes:
        md += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    atomic_write_text(od.file("synth_summary.md"), "\n".join(md))
    files.append("synth_summary.md")
    cells = [((r["source"], r["selector"]),
              [r[c] if isinstance(r[c], str) else
               ("n/a" if not np.isfinite(r[c]) else format(r[c], fmts.get(c, ".3g")))
               for c in _TABLE_COLUMNS]) for r in rows]
    return {"out": str(outdir), "rows": rows, "files": files, "notes": notes,
            "title": f"emse3 compare: {title}",
            "columns": [_TABLE_HEAD.get(c, c) for c in _TABLE_COLUMNS], "cells": cells}
