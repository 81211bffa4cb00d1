"""Figures of ``emse3 compare`` (matplotlib, Agg backend): every selector's top view overlaid."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .plots_run import finish_top_view  # noqa: E402

__all__ = ["compare_top_view"]

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
           "tab:pink", "tab:olive", "tab:cyan")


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
