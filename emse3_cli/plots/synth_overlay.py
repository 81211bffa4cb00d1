"""Figures of ``emse3 compare`` on synth folders (matplotlib, Agg): sweeps overlaid, colour per
selector, line style per sweep; the format follows the file suffix (PNG, or vector PDF).

Each function takes ``series``: a list of (tag, folder) with folder the dict of
:func:`emse3_cli.compare.synth.read_synth_folder` (``summary`` rows with float columns,
``timing`` rows).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from ..metrics.motion import CHI2_6_95
from . import agg_pyplot, save_and_close

plt = agg_pyplot()

__all__ = ["overlay_errors", "overlay_failure_nees", "overlay_timing"]

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
           "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
_LS = ("-", "--", ":", "-.")
_MARK = ("o", "s", "^", "D")


def _colors(series) -> dict:
    names: list[str] = []
    for _, f in series:
        for r in f["summary"] + (f["timing"] or []):
            if r["selector"] not in names:
                names.append(r["selector"])
    return {n: _COLORS[i % len(_COLORS)] for i, n in enumerate(names)}


def _curves(rows, key):
    """{selector: (outliers % ascending, values)}."""
    out: dict = {}
    for r in rows:
        out.setdefault(r["selector"], []).append((100 * r["outlier_ratio"], r[key]))
    return {s: tuple(np.array(v, float) for v in zip(*sorted(p))) for s, p in out.items()}


def _legend(fig, series, colors, present=None):
    """One legend: selectors (colour; only those in ``present`` when given) and sweeps (style)."""
    h = [Line2D([], [], color=c, lw=2, label=s) for s, c in colors.items()
         if present is None or s in present]
    if len(series) > 1:
        h += [Line2D([], [], color="k", ls=_LS[i % 4], marker=_MARK[i % 4], label=tag)
              for i, (tag, _) in enumerate(series)]
    fig.legend(handles=h, loc="lower center", ncol=min(len(h), 6), fontsize=8, frameon=False)
    rows = -(-len(h) // 6)
    return 0.04 + 0.045 * rows


def _save(fig, path, bottom) -> None:
    fig.tight_layout(rect=(0, bottom, 1, 0.95))
    save_and_close(fig, Path(path), dpi=130)


def _plot(ax, series, colors, key, scale=1.0, positive=False):
    for i, (tag, f) in enumerate(series):
        for sel, (x, y) in _curves(f["summary"], key).items():
            y = y * scale
            if positive:
                y = np.where(y > 0, y, np.nan)
            ax.plot(x, y, color=colors[sel], ls=_LS[i % 4], marker=_MARK[i % 4], ms=4, lw=1.6)


def overlay_errors(series, path, title: str = "") -> None:
    """The paper's Fig. 2: mean translation (eq. 21) and rotation (eq. 22) error (% of the true
    motion, log) against the outlier percentage."""
    colors = _colors(series)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, key, name in ((axes[0], "trans_err_mean_pct", "translation error (eq. 21)"),
                          (axes[1], "rot_err_mean_pct", "rotation error (eq. 22)")):
        _plot(ax, series, colors, key, positive=True)
        ax.set_yscale("log")
        ax.set_xlabel("outliers (%)")
        ax.set_ylabel("mean error (% of the true motion)")
        ax.set_title(name, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"Fig. 2: {title}", fontsize=11)
    _save(fig, path, _legend(fig, series, colors))


def overlay_failure_nees(series, path, title: str = "") -> None:
    """Failure rate (% of trials), mean NEES (6 dof, log; 6 is honest) and the share of trials
    with NEES below the χ²(6) 95 % quantile (0.95 is honest) against the outlier percentage."""
    colors = _colors(series)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    _plot(axes[0], series, colors, "failure_rate", scale=100.0)
    axes[0].set_ylabel("failure rate (% of trials)")
    axes[0].set_title("failures (translation error above the sweep's failure_pct)", fontsize=9)
    axes[0].set_ylim(-3, 103)
    _plot(axes[1], series, colors, "nees_mean", positive=True)
    axes[1].axhline(6.0, color="k", lw=1)
    axes[1].set_yscale("log")
    axes[1].set_ylabel("mean NEES (6 dof)")
    axes[1].set_title("NEES of the reported covariance (line: 6, honest)", fontsize=9)
    _plot(axes[2], series, colors, "nees_frac_below_95")
    axes[2].axhline(0.95, color="k", lw=1)
    axes[2].set_ylim(-0.03, 1.03)
    axes[2].set_ylabel(f"share of trials, NEES < {CHI2_6_95:.2f}")
    axes[2].set_title("share within the chi2(6) 95 % quantile (line: 0.95)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("outliers (%)")
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"failure rate and NEES: {title}", fontsize=11)
    _save(fig, path, _legend(fig, series, colors))


def overlay_timing(series, path, title: str = "") -> None:
    """The paper's Fig. 3: median time per estimate (ms, log) against the number of hypotheses
    and of landmarks (timing.csv ``select_ms``: the selector alone)."""
    colors = _colors(series)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, sweep, xkey, xlabel in ((axes[0], "hypotheses", "n_hypotheses", "number of hypotheses"),
                                    (axes[1], "landmarks", "n_landmarks", "number of landmarks")):
        for i, (tag, f) in enumerate(series):
            pts: dict = {}
            for r in f["timing"]:
                if r["sweep"] == sweep:
                    pts.setdefault(r["selector"], {}).setdefault(int(r[xkey]), []).append(
                        float(r["select_ms"]))
            for sel, d in pts.items():
                xs = np.array(sorted(d))
                ax.plot(xs, [np.median(d[x]) for x in xs], color=colors[sel], ls=_LS[i % 4],
                        marker=_MARK[i % 4], ms=4, lw=1.6)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("median time per estimate, selector alone (ms)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_title(f"time against the number of {sweep}", fontsize=10)
    fig.suptitle(f"Fig. 3: {title}", fontsize=11)
    present = {r["selector"] for _, f in series for r in f["timing"]}
    _save(fig, path, _legend(fig, series, colors, present))
