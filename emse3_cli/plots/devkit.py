"""The KITTI devkit's error plots (matplotlib, Agg): translation and rotation error against
path length and against speed, for one trajectory pair (``emse3 eval --plots``) or every
segment of a dataset (``emse3 batch``). The curves are :func:`emse3_cli.metrics.kitti.devkit_curves`
(the devkit's ``saveErrorPlots``): means over segments, a point needs 3 segments.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import agg_pyplot, save_and_close

plt = agg_pyplot()

__all__ = ["devkit_figures", "DEVKIT_FIGURES"]

#: file name -> what it shows
DEVKIT_FIGURES = {
    "errors_vs_length.png": "KITTI devkit: translation error (%) and rotation error (deg/100 m) "
                            "against path length (100..800 m segments)",
    "errors_vs_speed.png": "KITTI devkit: the same against the segment's speed (km/h)",
}


def _figure(x, t, r, xlabel: str, title: str, path: Path, n_segments: int) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, y, ylabel in ((axes[0], t, "translation error [%]"),
                          (axes[1], r, "rotation error [deg/100 m]")):
        if len(x):
            ax.plot(x, y, "o-", color="tab:blue", lw=1.5, ms=5)
            ax.set_ylim(bottom=0)
        else:
            ax.text(0.5, 0.5, "no point with 3 segments of 100..800 m\n"
                    f"({n_segments} segments in all: the paths are too short)",
                    ha="center", va="center", transform=ax.transAxes, fontsize=9)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_and_close(fig, path, dpi=110)


def devkit_figures(length_m, t_err, r_err, speed_mps, paths: dict[str, Path],
                   title: str = "") -> None:
    """Write ``errors_vs_length.png`` and ``errors_vs_speed.png`` (keys of ``paths``).

    Parameters
    ----------
    length_m, t_err, r_err, speed_mps : array, shape (S,)
        Every segment: length (m), |t| / length (unitless), angle / length (rad/m), speed (m/s).
    paths : dict   file name (:data:`DEVKIT_FIGURES`) -> where to write it
    title : str   e.g. the dataset's name
    """
    from ..metrics.kitti import devkit_curves
    c = devkit_curves(length_m, t_err, r_err, speed_mps)
    n = int(np.asarray(length_m).size)
    pre = f"{title}: " if title else ""
    x, t, r = c["length"]
    _figure(x, t, r, "path length [m]", f"{pre}errors against path length ({n} segments)",
            paths["errors_vs_length.png"], n)
    x, t, r = c["speed"]
    _figure(3.6 * x, t, r, "speed [km/h]", f"{pre}errors against speed ({n} segments)",
            paths["errors_vs_speed.png"], n)
