"""Figures (matplotlib, Agg backend). Each function takes plain result rows and writes one PNG.

Synthetic experiment (``emse3 synth``): :func:`synth_errors` (the paper's Fig. 2 pair),
:func:`synth_failure_rate`, :func:`synth_nees`, :func:`synth_timing` (the Fig. 3 pair).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ..metrics.motion import CHI2_6_95
from . import agg_pyplot, save_and_close

plt = agg_pyplot()

__all__ = ["synth_errors", "synth_failure_rate", "synth_nees", "synth_timing"]


def _by_selector(summary: Iterable[dict[str, Any]], key: str):
    """{selector: (ratios %, values)} in first-appearance order, ratios ascending."""
    out: dict[str, list[tuple[float, float]]] = {}
    for r in summary:
        out.setdefault(r["selector"], []).append((100.0 * float(r["outlier_ratio"]), float(r[key])))
    return {s: tuple(np.array(v) for v in zip(*sorted(pts))) for s, pts in out.items()}


def _style(name: str, default: str | None):
    """Thicker line for the default selector, dashed for synth-only references."""
    ls = "--" if name == "oracle" else (":" if name.startswith("pnp") else "-")
    lw = 2.6 if name == default else 1.4
    return {"ls": ls, "lw": lw, "marker": "o", "ms": 3.5}


def _label(name: str, default: str | None) -> str:
    return f"{name} (default)" if name == default else name


def _save(fig, path: str | Path, legend_from=None) -> Path:
    """Write the PNG; with ``legend_from`` (an axes) one shared legend below the panels."""
    p = Path(path)
    if legend_from is not None:
        handles, labels = legend_from.get_legend_handles_labels()
        ncol = min(len(labels), 5)
        rows = -(-len(labels) // max(ncol, 1))
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0.035 + 0.045 * rows, 1, 1))
    else:
        fig.tight_layout()
    save_and_close(fig, p, dpi=120)
    return p


def synth_errors(summary: Sequence[dict[str, Any]], path: str | Path, *,
                 default: str | None = None, stat: str = "mean") -> Path:
    """The Fig. 2 pair: mean translation (eq. 21) and rotation (eq. 22) error, in % of the true
    motion, against the outlier ratio; one line per selector, log y."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, key, title in ((axes[0], f"trans_err_{stat}_pct", "translation error (eq. 21)"),
                           (axes[1], f"rot_err_{stat}_pct", "rotation error (eq. 22)")):
        for sel, (x, y) in _by_selector(summary, key).items():
            ax.plot(x, np.where(y > 0, y, np.nan), label=_label(sel, default), **_style(sel, default))
        ax.set_yscale("log")
        ax.set_xlabel("outliers [%]")
        ax.set_ylabel(f"{stat} error [% of true motion]")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path, legend_from=axes[0])


def synth_failure_rate(summary: Sequence[dict[str, Any]], path: str | Path, *,
                       default: str | None = None, failure_pct: float = 10.0) -> Path:
    """Share of trials with translation error above ``failure_pct`` % against the outlier ratio."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for sel, (x, y) in _by_selector(summary, "failure_rate").items():
        ax.plot(x, 100.0 * y, label=_label(sel, default), **_style(sel, default))
    ax.set_xlabel("outliers [%]")
    ax.set_ylabel(f"failure rate [% of trials, trans. error > {failure_pct:g} %]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def synth_nees(summary: Sequence[dict[str, Any]], path: str | Path, *,
               default: str | None = None) -> Path:
    """Mean NEES (6 dof, log y, reference 6) and the share of trials below the χ²(6) 95 % quantile
    (reference 0.95) against the outlier ratio."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for sel, (x, y) in _by_selector(summary, "nees_mean").items():
        axes[0].plot(x, np.where(y > 0, y, np.nan), label=_label(sel, default),
                     **_style(sel, default))
    axes[0].axhline(6.0, color="k", lw=1, label="6 (consistent)")
    axes[0].set_yscale("log")
    axes[0].set_ylabel("mean NEES (6 dof)")
    for sel, (x, y) in _by_selector(summary, "nees_frac_below_95").items():
        axes[1].plot(x, y, label=_label(sel, default), **_style(sel, default))
    axes[1].axhline(0.95, color="k", lw=1, label="0.95")
    axes[1].set_ylim(-0.02, 1.02)
    axes[1].set_ylabel(f"share of trials with NEES < {CHI2_6_95:.2f}")
    for ax in axes:
        ax.set_xlabel("outliers [%]")
        ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path, legend_from=axes[0])


def synth_timing(rows: Sequence[dict[str, Any]], path: str | Path, *,
                 default: str | None = None, key: str = "select_ms") -> Path:
    """The Fig. 3 pair: median selector time against the number of hypotheses and of landmarks."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, sweep, xkey, xlabel in ((axes[0], "hypotheses", "n_hypotheses", "number of hypotheses"),
                                    (axes[1], "landmarks", "n_landmarks", "number of landmarks")):
        sel_pts: dict[str, dict[int, list[float]]] = {}
        for r in rows:
            if r["sweep"] == sweep:
                sel_pts.setdefault(r["selector"], {}).setdefault(int(r[xkey]), []).append(
                    float(r[key]))
        for sel, pts in sel_pts.items():
            xs = np.array(sorted(pts))
            ax.plot(xs, [np.median(pts[x]) for x in xs], label=_label(sel, default),
                    **_style(sel, default))
        ax.set_xlabel(xlabel)
        ax.set_ylabel("median time per estimate [ms]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path, legend_from=axes[0])
