"""Figures of ``emse3 compare`` (matplotlib, Agg backend); each function writes one figure.

Real sequences (from the selectors' run folders, :mod:`emse3_cli.io.run_folder`):
:func:`compare_top_view` (the former single top view), :func:`trajectories_figure` (Fig. 4 with
an end-point zoom), :func:`errors_per_frame_figure`, :func:`timing_figure`,
the covariance figures are :mod:`emse3_cli.plots.covariance`.
Frames and units: top views are x (right) against z (forward) of camera 0, metres.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.patches import Rectangle

from . import agg_pyplot, save_and_close

plt = agg_pyplot()

__all__ = ["compare_top_view", "trajectories_figure", "errors_per_frame_figure", "timing_figure",
           "selector_colors"]

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
           "tab:pink", "tab:olive", "tab:cyan")
_STAGE_COLORS = {"load": "#bbbbbb", "extract": "#4c72b0", "match": "#55a868",
                 "landmarks": "#c44e52", "hypotheses": "#8172b2", "select": "#ccb974"}


def selector_colors(names) -> dict:
    """One colour per selector, in the given order (the same in every figure)."""
    return {n: _COLORS[i % len(_COLORS)] for i, n in enumerate(names)}


def _log_ticks(ax) -> None:
    """Plain numbers on a log y axis; on a short span (< 2 decades) the 2 and 5 minor ticks
    labelled too (matplotlib's default then shows only mantissa-exponent minor labels)."""
    from matplotlib.ticker import FuncFormatter, NullFormatter
    lo, hi = ax.get_ylim()
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    if lo > 0 and hi / lo < 100:
        def minor(v, _):
            m = v / 10 ** np.floor(np.log10(v) + 1e-9)
            return f"{v:g}" if round(m) in (2, 5) and abs(m - round(m)) < 1e-6 else ""
        ax.yaxis.set_minor_formatter(FuncFormatter(minor))
    else:
        ax.yaxis.set_minor_formatter(NullFormatter())


def _rolling_median(y: np.ndarray, w: int) -> np.ndarray:
    """Centred running median over ``w`` samples (NaN-aware; edges use the samples there)."""
    y = np.asarray(y, float)
    n = len(y)
    if n == 0 or w <= 1:
        return y.copy()
    h = w // 2
    idx = np.clip(np.arange(n)[:, None] + np.arange(-h, h + 1)[None, :], 0, n - 1)
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(y[idx], axis=1)


def finish_top_view(fig, ax, path, title: str | None) -> None:
    """Axes, grid, legend and title of a matplotlib top view (x right, z forward); save to
    ``path`` (atomically) and close."""
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("z (m, forward)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save_and_close(fig, path)


def compare_top_view(trajectories: dict[str, np.ndarray], path: str | Path,
                     gt: np.ndarray | None = None, title: str = "") -> None:
    """Top view (x right, z forward) of several trajectories of one sequence, with the ground truth.

    Parameters
    ----------
    trajectories : dict name -> array, shape (N, 4, 4)   estimated T_world_cam, metres
        (world = camera 0), one per selector, plotted in the dict's order
    path : str or Path   PNG written
    gt : array, shape (N, 4, 4), optional   ground truth in the same world frame
    title : str
    """
    fig, ax = plt.subplots(figsize=(7.0, 6.4), dpi=110)
    if gt is not None:
        G = np.asarray(gt, float)
        ax.plot(G[:, 0, 3], G[:, 2, 3], "k--", lw=1.6, label="ground truth", zorder=5)
    start = None
    for i, (name, poses) in enumerate(trajectories.items()):
        P = np.asarray(poses, float)
        c = _COLORS[i % len(_COLORS)]
        ax.plot(P[:, 0, 3], P[:, 2, 3], "-", color=c, lw=1.5, label=name)
        ax.plot(P[-1, 0, 3], P[-1, 2, 3], "s", color=c, ms=4)
        start = P[0]
    if start is not None:
        ax.plot(start[0, 3], start[2, 3], "o", color="black", ms=5, label="start", zorder=6)
    finish_top_view(fig, ax, path, title)


def _top_lines(ax, trajectories, gt, colors, lw=1.4, labels=None):
    labels = labels or {}
    first = next(iter(trajectories.values()))
    ax.plot(first[0, 0, 3], first[0, 2, 3], "o", color="k", mfc="none", mew=1.8, ms=11,
            zorder=8, label="start")
    if gt is not None:
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k--", lw=1.5, label="ground truth", zorder=5)
        ax.plot(gt[-1, 0, 3], gt[-1, 2, 3], "kX", ms=9, zorder=9, label="ground-truth end")
    for name, P in trajectories.items():
        ax.plot(P[:, 0, 3], P[:, 2, 3], "-", color=colors[name], lw=lw,
                label=labels.get(name, name))
        ax.plot(P[-1, 0, 3], P[-1, 2, 3], "s", color=colors[name], ms=6, mec="k", mew=0.5,
                zorder=6)


def trajectories_figure(trajectories: dict[str, np.ndarray], path: str | Path,
                        gt: np.ndarray | None = None, title: str = "") -> None:
    """The paper's Fig. 4: top view of every selector (and the ground truth), with a magnified
    panel around the end points, where overlapping paths separate.

    Parameters
    ----------
    trajectories : dict name -> array, shape (N, 4, 4)   T_world_cam per selector, metres
    path : PNG written
    gt : array, shape (N, 4, 4), optional   ground truth, same world frame (camera 0)
    title : names the data
    """
    colors = selector_colors(trajectories)
    T = {k: np.asarray(v, float) for k, v in trajectories.items()}
    G = None if gt is None else np.asarray(gt, float)
    fig = plt.figure(figsize=(14, 7.2))
    gs = fig.add_gridspec(2, 2, width_ratios=[1.15, 1], height_ratios=[1.5, 1])
    if G is not None:
        ax = fig.add_subplot(gs[:, 0])
        az = fig.add_subplot(gs[0, 1])
        ae = fig.add_subplot(gs[1, 1])
    else:
        ax = fig.add_subplot(gs[:, 0])
        az = fig.add_subplot(gs[:, 1])
        ae = None
    start3 = next(iter(T.values()))[0, :3, 3]
    ref3 = G[-1, :3, 3] if G is not None else start3
    ref = "from the ground-truth end" if G is not None else "from the start: loop closure"
    labels = {n: f"{n} (end {np.linalg.norm(P[-1, :3, 3] - ref3):.3g} m {ref})"
              for n, P in T.items()}
    _top_lines(ax, T, G, colors, labels=labels)
    ax.set_title("top view: every selector" + (" and the ground truth" if G is not None else
                                                " (no ground truth)"), fontsize=10)
    # the zoom: every end point (and the ground truth's; the start too when the loop closes)
    ends = np.array([P[-1, [0, 2], 3] for P in T.values()]
                    + ([G[-1, [0, 2], 3]] if G is not None else []))
    allxz = np.concatenate([P[:, [0, 2], 3] for P in T.values()])
    extent = float(np.max(allxz.max(0) - allxz.min(0))) or 1.0
    start = next(iter(T.values()))[0, [0, 2], 3]
    pts = ends
    if np.min(np.linalg.norm(ends - start, axis=1)) < 0.1 * extent:
        pts = np.vstack([ends, start])
    lo, hi = pts.min(0), pts.max(0)
    half = max(0.5 * float(np.max(hi - lo)) * 1.35, 0.01 * extent, 0.05)
    c = 0.5 * (lo + hi)
    _top_lines(az, T, G, colors, lw=1.8)
    az.set_xlim(c[0] - half, c[0] + half)
    az.set_ylim(c[1] - half, c[1] + half)
    az.set_aspect("equal", adjustable="box")
    ax.add_patch(Rectangle((c[0] - half, c[1] - half), 2 * half, 2 * half, fill=False, ec="0.3",
                           lw=1.0, ls=":", zorder=9))
    mag = extent / (2 * half)
    az.set_title(f"end points magnified (x{mag:.0f}; dotted box on the left)", fontsize=10)
    for a in (ax, az):
        a.set_xlabel("x (m, right)")
        a.set_ylabel("z (m, forward)")
        a.grid(True, alpha=0.3)
    if ae is not None:           # error along the path: readable where the paths overlap
        from ..metrics.trajectory import trajectory_distances
        dist = trajectory_distances(G)
        for n, P in T.items():
            ae.plot(dist, np.linalg.norm(P[:, :3, 3] - G[:, :3, 3], axis=1), color=colors[n],
                    lw=1.5)
        ae.set_xlabel("distance along the ground-truth path (m)")
        ae.set_ylabel("position error (m)")
        ae.set_title("position error along the path |p_est - p_gt|", fontsize=10)
        ae.grid(True, alpha=0.3)
    ax.set_aspect("equal", adjustable="datalim")
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8,
               frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.03 + 0.03 * -(-len(labels) // 4), 1, 0.97))
    save_and_close(fig, path, dpi=110)


def _relative_errors(P: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame-to-frame translation (m) and rotation (deg) error, frames 1..N-1, shape (N-1,)."""
    from ..metrics.trajectory import relative_poses, rotation_angle
    Me, Mg = relative_poses(P), relative_poses(G)
    te = np.linalg.norm(Me[:, :3, 3] - Mg[:, :3, 3], axis=1)
    dR = np.transpose(Mg[:, :3, :3], (0, 2, 1)) @ Me[:, :3, :3]
    return te, np.degrees(rotation_angle(dR))


def errors_per_frame_figure(trajectories: dict[str, np.ndarray], gt: np.ndarray,
                            path: str | Path, title: str = "") -> None:
    """Frame-to-frame translation and rotation error per selector along the sequence and the
    drift of the position (distance to the ground truth's position at the same frame).

    Parameters
    ----------
    trajectories : dict name -> array, shape (N, 4, 4)   T_world_cam, metres
    gt : array, shape (N, 4, 4)   ground truth, same world frame
    """
    from ..metrics.trajectory import trajectory_distances
    colors = selector_colors(trajectories)
    G = np.asarray(gt, float)
    n = len(G)
    w = max(3, min(15, n // 20) | 1)
    fig, axes = plt.subplots(3, 1, figsize=(11, 9.6), sharex=True)
    dist = trajectory_distances(G)
    for name, P in trajectories.items():
        P = np.asarray(P, float)
        te, re = _relative_errors(P, G)
        k = np.arange(1, n)
        c = colors[name]
        rt = math.sqrt(float(np.mean(te ** 2)))
        rr = math.sqrt(float(np.mean(re ** 2)))
        axes[0].plot(k, 1e3 * te, color=c, lw=0.6, alpha=0.3)
        axes[0].plot(k, 1e3 * _rolling_median(te, w), color=c, lw=1.6,
                     label=f"{name} (RMSE {1e3 * rt:.3g} mm)")
        axes[1].plot(k, re, color=c, lw=0.6, alpha=0.3)
        axes[1].plot(k, _rolling_median(re, w), color=c, lw=1.6,
                     label=f"{name} (RMSE {rr:.3g} deg)")
        drift = np.linalg.norm(P[:, :3, 3] - G[:, :3, 3], axis=1)
        pct = 100 * drift[-1] / dist[-1] if dist[-1] > 0 else float("nan")
        axes[2].plot(np.arange(n), drift, color=c, lw=1.6,
                     label=f"{name} (end {drift[-1]:.3g} m, {pct:.3g} % of {dist[-1]:.0f} m)")
    axes[0].set_ylabel("translation error (mm)")
    axes[0].set_title(f"frame-to-frame translation error |t_est - t_gt| (faint: per frame; "
                      f"line: running median of {w})", fontsize=9)
    axes[1].set_ylabel("rotation error (deg)")
    axes[1].set_title("frame-to-frame rotation error angle(R_gt^T R_est)", fontsize=9)
    axes[2].set_ylabel("position error (m)")
    axes[2].set_title("cumulative drift: |p_est(k) - p_gt(k)| (camera 0 frame, no alignment)",
                      fontsize=9)
    axes[2].set_xlabel("frame")
    for a in axes[:2]:
        a.set_yscale("log")
        _log_ticks(a)
    for a in axes:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7.5, loc="upper left", ncol=2)
    fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.075, right=0.985, bottom=0.06, top=0.93, hspace=0.22)
    save_and_close(fig, path, dpi=110)


def timing_figure(timings: dict[str, dict], path: str | Path, title: str = "",
                  pass_ms_per_frame: float | None = None) -> None:
    """Time per frame per selector and per stage (frames.csv timings; the paper's Fig. 3 on real
    frames).

    Parameters
    ----------
    timings : dict name -> dict stage -> array, shape (N,)   ms; stages of
        :data:`emse3_cli.io.run_folder.TIMING_STAGES` and ``total``; frame 0 is skipped
    pass_ms_per_frame : float, optional   the whole shared pass's wall time per frame (ms)

    A selector's line is its own stages per frame (match + landmarks + hypotheses + select), with
    the shared front end's median (load + extract) as a reference line: alone, the next frame's
    load and extraction overlap the estimation (prefetch), so a frame takes about the longer of
    the two. The ``total`` column of a shared pass is not used: there the wait for the front end
    is hidden behind the other selectors.
    """
    from ..io.run_folder import TIMING_STAGES
    colors = selector_colors(timings)
    fig, (ax, ab) = plt.subplots(1, 2, figsize=(13.5, 5.2), gridspec_kw={"width_ratios": [1.4, 1]})
    names = list(timings)
    n = len(next(iter(timings.values()))["total"])
    w = max(3, min(15, n // 20) | 1)
    for name in names:
        T = {s: np.asarray(timings[name][s], float)[1:] for s in TIMING_STAGES}
        tot = T["match"] + T["landmarks"] + T["hypotheses"] + T["select"]
        k = np.arange(1, n)
        ax.plot(k, tot, color=colors[name], lw=0.6, alpha=0.3)
        ax.plot(k, _rolling_median(tot, w), color=colors[name], lw=1.6,
                label=f"{name} (median {np.median(tot):.0f} ms)")
    first = next(iter(timings.values()))
    front = np.asarray(first["load"], float) + np.asarray(first["extract"], float)
    fe = float(np.median(front[1:])) if n > 1 else 0.0
    ax.axhline(fe, color="0.4", ls=":", lw=1.4,
               label=f"shared front end (load + extract, median): {fe:.0f} ms")
    if pass_ms_per_frame is not None:
        ax.axhline(pass_ms_per_frame, color="k", ls="--", lw=1.2,
                   label=f"whole shared pass, all selectors: {pass_ms_per_frame:.0f} ms/frame")
    ax.set_xlabel("frame")
    ax.set_ylabel("time per frame (ms)")
    ax.set_title("per selector: its own stages per frame (match, landmarks, hypotheses, select);\n"
                 "alone a frame takes about max(front end, own): prefetch overlaps them",
                 fontsize=9)
    ax.set_ylim(0, ax.get_ylim()[1] * 1.35)       # room for the legend above the lines
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper left", ncol=2)
    rows = ["shared front end"] + names
    y = np.arange(len(rows))
    left = np.zeros(len(rows))
    for s in TIMING_STAGES:
        own = s not in ("load", "extract")
        med = np.array([0.0 if (own and i == 0) or (not own and i > 0) else
                        float(np.median(np.asarray((first if i == 0 else timings[nm])[s],
                                                   float)[1:])) if n > 1 else 0.0
                        for i, nm in enumerate(rows)])
        ab.barh(y, med, left=left, color=_STAGE_COLORS[s], label=s, height=0.6, ec="white")
        left += med
    ab.set_yticks(y, rows)
    ab.invert_yaxis()
    ab.set_xlabel("median time per frame (ms)")
    ab.set_title("per stage (medians): load + extract once for all selectors, in a prefetch\n"
                 "thread (overlaps the estimation); then each selector's own stages", fontsize=9)
    ab.legend(fontsize=7.5, loc="lower right", ncol=2)
    ab.grid(True, axis="x", alpha=0.3)
    fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.05, right=0.985, bottom=0.1, top=0.84, wspace=0.28)
    save_and_close(fig, path, dpi=110)
