"""Figures of ``emse3 run`` (matplotlib, Agg backend): the top view of a trajectory."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .io.output import atomic_savefig  # noqa: E402

__all__ = ["trajectory_top_view"]


def trajectory_top_view(poses: np.ndarray, path: str | Path, gt: np.ndarray | None = None,
                        bridged: np.ndarray | None = None, title: str = "") -> None:
    """Top view (x right, z forward: the ground plane of a forward-looking camera) of poses.

    Parameters
    ----------
    poses : array, shape (N, 4, 4)   estimated T_world_cam, metres (world = camera 0)
    path : str or Path   PNG written
    gt : array, shape (N, 4, 4), optional   ground truth in the same world frame
    bridged : array of bool, shape (N,), optional   frames bridged by the prediction (marked)
    title : str
    """
    P = np.asarray(poses, float)
    fig, ax = plt.subplots(figsize=(6.4, 6.0), dpi=110)
    if gt is not None:
        G = np.asarray(gt, float)
        ax.plot(G[:, 0, 3], G[:, 2, 3], "k--", lw=1.4, label="ground truth")
    ax.plot(P[:, 0, 3], P[:, 2, 3], "-", color="tab:blue", lw=1.8, label="emse3")
    ax.plot(P[0, 0, 3], P[0, 2, 3], "o", color="tab:green", ms=6, label="start")
    ax.plot(P[-1, 0, 3], P[-1, 2, 3], "s", color="tab:red", ms=5, label="end")
    if bridged is not None and np.any(bridged):
        b = np.asarray(bridged, bool)
        ax.plot(P[b, 0, 3], P[b, 2, 3], "x", color="tab:orange", ms=7, label="bridged frame")
    finish_top_view(fig, ax, path, title)


def finish_top_view(fig, ax, path, title: str | None) -> None:
    """Axes, grid, legend and title of a top view (x right, z forward); save to ``path``
    (atomically) and close."""
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("z (m, forward)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    try:
        atomic_savefig(fig, path)
    finally:
        plt.close(fig)
