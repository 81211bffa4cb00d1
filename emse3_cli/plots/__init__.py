"""Figures: each function takes plain result rows or arrays and writes one file.

- :mod:`.run`: ``emse3 run``'s top view (OpenCV: no matplotlib for a run);
- :mod:`.compare`, :mod:`.covariance`: ``emse3 compare`` on real sequences;
- :mod:`.synth`: ``emse3 synth``'s figures; :mod:`.synth_overlay`: synth sweeps overlaid;
- :mod:`.devkit`: the KITTI devkit's error curves (``eval --plots``, ``batch``).

The matplotlib modules take pyplot from :func:`agg_pyplot`, the one place that selects the
Agg backend; it is imported on first use (0.3-1.4 s), so importing this package costs nothing.
"""
from __future__ import annotations

__all__ = ["agg_pyplot", "save_and_close"]


def agg_pyplot():
    """``matplotlib.pyplot`` on the non-interactive Agg backend (files only, no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_and_close(fig, path, **savefig_kwargs) -> None:
    """Save ``fig`` to ``path`` atomically (the format follows the suffix; ``savefig_kwargs``
    such as ``dpi`` go to ``Figure.savefig``) and close it, also when saving fails."""
    from ..io.output import atomic_savefig
    try:
        atomic_savefig(fig, path, **savefig_kwargs)
    finally:
        agg_pyplot().close(fig)
