"""Covariance figures of ``emse3 compare`` (matplotlib, Agg): :func:`so3_ellipsoid_figure` (the
paper's Fig. 5) and :func:`covariance_vs_error_figure` (each frame's σ against its error).
Rotations about the camera's x, y, z axes are pitch, heading, roll.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..metrics.motion import frame_motion_errors
from . import agg_pyplot, save_and_close
from .compare import selector_colors

plt = agg_pyplot()

__all__ = ["so3_ellipsoid_figure", "covariance_vs_error_figure"]

_AXES6 = (("x", "mm"), ("y", "mm"), ("z", "mm"), ("pitch", "deg"), ("heading", "deg"),
          ("roll", "deg"))


def _ellipse(C2: np.ndarray, k: float, n: int = 100) -> np.ndarray:
    """Points (n, 2) of the k-sigma ellipse of a 2x2 covariance, centred at 0."""
    L, V = np.linalg.eigh(0.5 * (C2 + C2.T))
    a = np.linspace(0, 2 * np.pi, n)
    return (V @ (np.sqrt(np.clip(L, 0, None))[:, None] * np.stack([np.cos(a), np.sin(a)]))).T * k


def so3_ellipsoid_figure(delta_deg: np.ndarray, cov_deg2: np.ndarray, weights: np.ndarray,
                         path: str | Path, title: str = "", note: str = "") -> None:
    """The paper's Fig. 5: rotation hypotheses of one frame in so(3) about the EM mean, coloured by
    EM weight, with the 1- and 3-sigma ellipsoids of EM's rotation covariance in the three
    projections (the shadow of a k-sigma ellipsoid is the k-sigma ellipse of the marginal 2x2
    covariance; a single 3-D view hides the shape).

    Parameters
    ----------
    delta_deg : array, shape (M, 3)   hypotheses as rotation vectors relative to the EM mean
        (:func:`emse3_cli.compare.tables.so3_chart`), about x (pitch), y (heading), z (roll), deg
    cov_deg2 : array, shape (3, 3)   EM's rotation covariance in the same chart, deg²
    weights : array, shape (M,)   EM inlier probabilities I_i (eq. 9)
    """
    d = np.asarray(delta_deg, float)
    C = np.asarray(cov_deg2, float)
    w = np.asarray(weights, float)
    sig = np.sqrt(np.clip(np.diag(C), 0, None))
    inl = w > 0.5
    core = d[inl] if inl.sum() >= 3 else d
    half = np.maximum(np.maximum(3.6 * sig, np.percentile(np.abs(core), 98, axis=0) * 1.15), 1e-4)
    half = np.full(3, half.max())        # one scale on every axis: the shapes compare
    inside = np.all(np.abs(d) <= half, axis=1)
    order = np.argsort(w)                       # inliers drawn last (on top)
    names = ("pitch (about x)", "heading (about y)", "roll (about z)")
    from matplotlib.ticker import MaxNLocator
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.9))
    for pos, (ax, (i, j)) in enumerate(zip(axes, ((0, 1), (0, 2), (1, 2)))):
        sc = ax.scatter(d[order, i], d[order, j], c=w[order], cmap="viridis", vmin=0, vmax=1,
                        s=13, edgecolors="none")
        C2 = C[np.ix_([i, j], [i, j])]
        for k, col, ls in ((1, "tab:red", "-"), (3, "0.3", "--")):
            e = _ellipse(C2, k)
            ax.plot(e[:, 0], e[:, 1], color=col, ls=ls, lw=1.6,
                    label=f"{k}σ ellipse of EM's rotation covariance")
        ax.plot(0, 0, "*", color="red", ms=15, mec="k", label="EM mean")
        ax.set_xlim(-half[i], half[i])
        ax.set_ylim(-half[j], half[j])
        ax.set_aspect("equal", adjustable="box")
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.yaxis.set_major_locator(MaxNLocator(5))
        ax.set_xlabel(f"δ {names[i]} (deg)")
        ax.set_ylabel(f"δ {names[j]} (deg)")
        ax.set_title(f"projection on {names[i].split()[0]}-{names[j].split()[0]}", fontsize=9)
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.93), ncol=3,
               fontsize=8.5, frameon=False)
    cax = fig.add_axes((0.925, 0.2, 0.012, 0.6))
    fig.colorbar(sc, cax=cax, label="EM weight I_i (inlier probability, eq. 9)")
    out = int((~inside).sum())
    foot = (f"{len(d)} hypotheses, {int(inl.sum())} with weight > 0.5; σ = "
            f"{sig[0]:.3g} / {sig[1]:.3g} / {sig[2]:.3g} deg (pitch / heading / roll)"
            + (f"; {out} hypotheses outside the view" if out else ""))
    fig.text(0.01, 0.01, foot + ("\n" + note if note else ""), fontsize=8.5, va="bottom")
    fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.05, right=0.91, bottom=0.17, top=0.84, wspace=0.25)
    save_and_close(fig, path, dpi=110)


def covariance_vs_error_figure(runs: dict[str, tuple], gt: np.ndarray, path: str | Path,
                               title: str = "", note: str = "") -> None:
    """Each frame's estimated σ against its actual error, per axis, per selector.

    Parameters
    ----------
    runs : dict name -> (poses (N, 4, 4), motion_covs (N, 6, 6) ``rotvec_left``, used (N,) bool)
        frames with ``used`` False (frame 0, bridged) are left out
    gt : array, shape (N, 4, 4)   ground truth
    A point on the diagonal is an error of one σ; an honest covariance puts about 68 % of the
    points below the 1σ line and 99.7 % below 3σ (Gaussian, per axis).
    """
    colors = selector_colors(runs)
    G = np.asarray(gt, float)
    fig, axes = plt.subplots(2, 3, figsize=(13.5, 8.6))
    slo, shi = np.full(6, np.inf), np.full(6, -np.inf)
    elo, ehi = np.full(6, np.inf), np.full(6, -np.inf)
    shares = {}
    for z, (name, (P, C, used)) in enumerate(reversed(list(runs.items()))):  # first on top
        e = np.abs(frame_motion_errors(G, np.asarray(P, float)))     # (N-1, 6)
        s = np.sqrt(np.clip(np.diagonal(np.asarray(C, float)[1:], axis1=1, axis2=2), 0, None))
        u = np.asarray(used, bool)[1:]
        e, s = e[u], s[u]
        scale = np.array([1e3] * 3 + [math.degrees(1.0)] * 3)
        e, s = e * scale, s * scale
        shares[name] = (float(np.mean(e <= s)), float(np.mean(e <= 3 * s)))
        for a in range(6):
            ok = (s[:, a] > 0) & (e[:, a] > 0)
            ax = axes.flat[a]
            ax.scatter(s[ok, a], e[ok, a], s=6, color=colors[name], alpha=0.35,
                       edgecolors="none", zorder=2 + z)
            if ok.any():
                ax.plot(np.median(s[ok, a]), np.median(e[ok, a]), "o", ms=9, color=colors[name],
                        mec="k", mew=1.0, zorder=20 + z,
                        label=f"{name}: {100 * shares[name][0]:.0f} % < 1σ, "
                              f"{100 * shares[name][1]:.0f} % < 3σ (all axes)")
                slo[a] = min(slo[a], np.percentile(s[ok, a], 0.5))
                shi[a] = max(shi[a], s[ok, a].max())
                elo[a] = min(elo[a], np.percentile(e[ok, a], 1))
                ehi[a] = max(ehi[a], e[ok, a].max())
    for a, (ax, (nm, unit)) in enumerate(zip(axes.flat, _AXES6)):
        if np.isfinite(slo[a]):
            xl = np.array([slo[a] / 1.6, shi[a] * 1.6])
            yl = np.array([min(elo[a], slo[a]) / 1.6, max(ehi[a], 3 * shi[a]) * 1.6])
            x = np.array([xl[0], xl[1]])
            ax.plot(x, x, "k-", lw=1, label="error = 1σ")
            ax.plot(x, 3 * x, "k--", lw=1, label="error = 3σ")
            ax.set_xlim(xl)
            ax.set_ylim(yl)
        ax.set_xscale("log")
        ax.set_yscale("log")
        from matplotlib.ticker import NullLocator
        ax.xaxis.set_minor_locator(NullLocator())    # minor log ticks: most of the draw time
        ax.yaxis.set_minor_locator(NullLocator())
        ax.set_xlabel(f"estimated σ {nm} ({unit})")
        ax.set_ylabel(f"|error| {nm} ({unit})")
        ax.grid(True, which="major", alpha=0.3)
        ax.set_title(f"{nm} ({'translation' if unit == 'mm' else 'rotation'}, camera frame k-1)",
                     fontsize=9)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    order = list(range(len(labels) - 2))[::-1] + [len(labels) - 2, len(labels) - 1]
    fig.legend([handles[i] for i in order], [labels[i] for i in order], loc="lower center",
               ncol=min(len(labels), 4), fontsize=8, frameon=False,
               title="large dot: median σ and median error of the selector; small: one frame",
               title_fontsize=8)
    if note:
        fig.text(0.5, 0.965, note, ha="center", fontsize=8.5, style="italic")
    fig.suptitle(title, fontsize=11, y=0.995)
    # fixed margins: tight_layout costs a second on six log-log panels
    fig.subplots_adjust(left=0.06, right=0.985, bottom=0.18, top=0.89, hspace=0.34, wspace=0.24)
    save_and_close(fig, path, dpi=110)
