"""The eval job (``emse3 eval``): an estimated trajectory file scored against a ground-truth file.

:func:`evaluate_files` reads both files (KITTI: line by line; TUM: associated by time), checks
the outputs it was asked for and returns an :class:`EvalOutcome` that has written nothing yet:
:meth:`EvalOutcome.write` writes the ``--json`` file and the devkit's ``--plots`` (the command
prints the table first).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .. import __version__
from ..errors import UserError

if TYPE_CHECKING:        # annotations only: imported where they are used (start-up time)
    import numpy as np

__all__ = ["EvalOutcome", "evaluate_files", "check_json_target", "JSON_MARK"]


def evaluate(gt, est) -> dict:
    """:func:`emse3_cli.metrics.evaluate.evaluate`, imported on first use (start-up time)."""
    from ..metrics.evaluate import evaluate as _evaluate
    return _evaluate(gt, est)


#: the "command" field of the JSON emse3 eval writes: how it knows a file is its own.
JSON_MARK = "emse3 eval"


def check_json_target(json_path: str, inputs: list[str], overwrite: bool) -> None:
    """Refuse a --json path that is an input, or an existing file emse3 eval did not write
    (unless ``overwrite``)."""
    from ..io.output import check_no_overlap, shown
    check_no_overlap([json_path], inputs)
    p = Path(json_path)
    if not p.exists():
        return
    if p.is_dir():
        raise UserError(f"{shown(p)}: is a folder (pass a file name for --json)")
    try:
        ours = json.loads(p.read_text(encoding="utf-8")).get("command") == JSON_MARK
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        ours = False
    if not ours and not overwrite:
        raise UserError(f"{shown(p)}: exists and was not written by emse3 eval (pass a new file "
                        "name, or --overwrite to replace it)")


def _load(gt: str, est: str, fmt: str, max_diff: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read both files and pair their poses; returns (gt (N,4,4), est (N,4,4), extra info)."""
    from ..metrics.trajectory import associate_tum
    from ..io.trajectory import read_kitti, read_tum
    if fmt == "kitti":
        G = read_kitti(gt)
        E = read_kitti(est)
        if G.shape[0] != E.shape[0]:
            raise UserError(f"{gt} has {G.shape[0]} poses but {est} has {E.shape[0]}: KITTI files "
                            "are compared line by line (use --format tum to match by timestamp)")
        return G, E, {}
    t_g, G = read_tum(gt)
    t_e, E = read_tum(est)
    i_g, i_e = associate_tum(t_g, t_e, max_diff)
    if i_g.size < 2:
        raise UserError(f"only {i_g.size} timestamps of {est} match {gt} within {max_diff} s "
                        "(check the time base or raise --max-diff)")
    return G[i_g], E[i_e], {"associated_pairs": int(i_g.size), "gt_poses": int(t_g.size),
                            "est_poses": int(t_e.size), "max_diff_s": max_diff}


@dataclass(frozen=True, eq=False)
class EvalOutcome:
    """The metrics of EST against GT, written by :meth:`write` (nothing is written before).

    Attributes
    ----------
    gt, est : str   the files
    fmt : str   ``kitti`` or ``tum``
    metrics : dict   :func:`emse3_cli.metrics.evaluate.evaluate`'s (undefined figures None)
    extra : dict   TUM: ``associated_pairs``, ``gt_poses``, ``est_poses``, ``max_diff_s``
    json_path : str or None   where :meth:`write` puts the metrics (checked already)
    plots : OutputDir or None   where :meth:`write` draws the devkit's plots (prepared)
    """

    gt: str
    est: str
    fmt: str
    metrics: dict
    extra: dict
    json_path: str | None
    plots: Any
    poses: tuple

    def write(self) -> None:
        """The devkit's plots (frames taken at 10 Hz), then the JSON file, when asked for."""
        from ..io.output import atomic_write_text, shown
        if self.plots is not None:
            from ..metrics.kitti import kitti_segment_errors, segment_speeds
            from ..plots.devkit import DEVKIT_FIGURES, devkit_figures
            G, E = self.poses
            seg = kitti_segment_errors(G, E)
            devkit_figures(seg["length_m"], seg["t_err"], seg["r_err"], segment_speeds(seg, 0.1),
                           {n: self.plots.file(n) for n in DEVKIT_FIGURES},
                           title=Path(self.est).name)
        if self.json_path is not None:
            doc = {"command": JSON_MARK, "emse3_version": __version__, "gt": shown(self.gt),
                   "est": shown(self.est), "format": self.fmt, **self.extra,
                   "metrics": self.metrics}
            atomic_write_text(self.json_path, json.dumps(doc, indent=2, allow_nan=False) + "\n")


def evaluate_files(gt: str, est: str, fmt: str = "kitti", max_diff: float = 0.01, *,
                   json_path: str | None = None, plots_dir: str | None = None,
                   overwrite: bool = False) -> EvalOutcome:
    """Score the trajectory file ``est`` against ``gt`` (``fmt``: kitti or tum, TUM pairs
    within ``max_diff`` s). ``json_path`` and ``plots_dir`` are checked (and the plots folder
    prepared) here, written by :meth:`EvalOutcome.write`. Raises UserError for user mistakes."""
    from ..io.output import shown
    try:
        if json_path is not None:
            check_json_target(json_path, [gt, est], overwrite)
        G, E, extra = _load(gt, est, fmt, max_diff)
        metrics = evaluate(G, E)
        od = None
        if plots_dir is not None:
            from ..io.output import prepare_output_dir
            from ..plots.devkit import DEVKIT_FIGURES
            od = prepare_output_dir(plots_dir, "eval", [gt, est], overwrite,
                                    writes=tuple(DEVKIT_FIGURES))
    except ValueError as e:  # shapes the readers let through (kept one-line for the user)
        raise UserError(f"{shown(gt)} vs {shown(est)}: {e}") from None
    return EvalOutcome(gt, est, fmt, metrics, extra, json_path, od, (G, E))
