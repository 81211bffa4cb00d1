"""The Python API: what a notebook needs, as ``import emse3_cli as emse3``.

Stable entry points (each also importable from here)::

    seq = emse3.open_sequence(path, calib=None, gt=None, **source)   # folder, bag or video
    result = emse3.run(seq, config=None, selector=None, fast=False)  # -> Result
    result.poses                  # (N, 4, 4) T_world_cam, metres, frame 0 = I
    result.motion_covariances     # (N-1, 6, 6) of T_prev_curr[k], k = 1..N-1
    result.pose_covariances       # (N, 6, 6) of the chained poses
    emse3.evaluate(seq.gt_poses, result)   # end point, RPE, ATE, KITTI metric (dict)
    emse3.plot(result, gt=seq.gt_poses, path="top.png")   # top view (matplotlib Axes)
    emse3.render_loop("street", frames=30)    # the built-in world with exact ground truth

``run`` is the pipeline ``emse3 run`` runs (same frames, config and seeds: the same poses and
covariances as its poses.txt and covariances.npz), without writing a result folder. The folders
the commands write are the jobs' (:mod:`emse3_cli.jobs`): ``jobs.run.execute_run(path,
out=DIR)`` writes what ``emse3 run`` writes, ``jobs.compare.execute_compare`` what ``emse3
compare`` writes, and so on, each returning what it wrote.

Conventions (README "Conventions"): camera x right, y down, z forward; the left rectified camera
is the reference; covariances are 6x6, translation first (m), then the rotation vector (rad),
``"rotvec_left"`` (``R = Exp(phi) R_mean``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

__all__ = ["open_sequence", "run", "Result", "evaluate", "plot", "render_loop", "load_config"]


def open_sequence(path: str | Path, calib: str | Path | None = None, gt: str | Path | None = None,
                  *, left_topic: str | None = None, right_topic: str | None = None,
                  gt_topic: str | None = None, stamp_tolerance: float | None = None,
                  stereo_layout: str | None = None, right_video: str | Path | None = None):
    """Open a stereo sequence: any folder layout, a ROS bag or a stereo video.

    Parameters
    ----------
    path : str or Path   a KITTI odometry / KITTI raw / EuRoC / generic ``left/ right/`` folder,
        a ROS 1 ``.bag``, a ROS 2 ``.db3`` / ``.mcap`` or bag folder, or a video file
    calib : str or Path, optional   emse3 calibration YAML replacing the dataset's (required for
        a video; replaces a bag's CameraInfo)
    gt : str or Path, optional   ground-truth file (KITTI poses, or TUM associated by time)
    left_topic, right_topic, gt_topic : str, optional   a bag's image topics (detected when not
        given) and pose topic with the ground truth
    stamp_tolerance : float, optional   s, a bag's largest left/right stamp difference (0.005)
    stereo_layout : "side-by-side" | "top-bottom", optional   a video holding both cameras
    right_video : str or Path, optional   the right camera's video (``path`` the left's)

    Returns
    -------
    emse3_cli.io.sequence.Sequence   ``len(seq)`` frames; ``seq.load(k)`` the rectified gray
        pair (H, W) uint8; ``seq.calib``, ``seq.timestamps`` (N,) s, ``seq.gt_poses``
        (N, 4, 4) or None. A bag or a video streams its frames; ``with`` closes them.

    Raises
    ------
    emse3_cli.errors.UserError   with the one-line message the CLI prints.
    """
    from .io.open import open_sequence as _open
    return _open(path, calib_path=calib, gt_path=gt, left_topic=left_topic,
                 right_topic=right_topic, gt_topic=gt_topic, stamp_tolerance_s=stamp_tolerance,
                 stereo_layout=stereo_layout,
                 right_video=None if right_video is None else str(right_video))


def load_config(config=None, *, selector: str | None = None, fast: bool = False):
    """A :class:`~emse3_cli.pipeline.config.RunConfig` as ``emse3 run`` builds it.

    Parameters
    ----------
    config : None, str, Path, dict or RunConfig   None: the defaults (= configs/run.yaml; with
        ``fast`` configs/run_fast.yaml); a YAML path; a dict of keys of configs/run.yaml
        (omitted keys keep their defaults; checked as a YAML is); a RunConfig as is
    selector : str, optional   em-refine (default), em, ransac, ransac-refine, pnp
    fast : bool   tracked corners (KLT) instead of SIFT, as ``--fast``
    """
    from .config import from_dict
    from .pipeline.config import RunConfig, load_run_config, with_mode
    if config is None or isinstance(config, (str, Path)):
        return load_run_config(None if config is None else str(config), selector, fast)
    if isinstance(config, dict):
        cfg = from_dict(RunConfig, config, where="config")
    elif isinstance(config, RunConfig):
        cfg = config
    else:
        raise TypeError(f"config: a path, a dict or a RunConfig, not {type(config).__name__}")
    return with_mode(cfg, selector, fast)


@dataclass(frozen=True, eq=False)
class Result:
    """The trajectory of a run and its covariances, as arrays.

    Attributes
    ----------
    sequence : Sequence   what was run
    raw : emse3_cli.pipeline.RunResult   the pipeline's result (per-frame records, timings)
    """

    sequence: Any
    raw: Any

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) ``T_world_cam[k]``, metres; world = the left rectified camera at frame 0."""
        return self.raw.poses

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) camera centres in the world frame, metres."""
        return self.raw.poses[:, :3, 3]

    @property
    def motion_covariances(self) -> np.ndarray:
        """(N-1, 6, 6) covariance of the frame-to-frame motion ``T_prev_curr[k]``, k = 1..N-1
        (m², m·rad, rad²; ``rotvec_left``)."""
        return self.raw.motion_covs[1:]

    @property
    def pose_covariances(self) -> np.ndarray:
        """(N, 6, 6) covariance of each chained pose ``T_world_cam[k]`` (frame 0: zero)."""
        return self.raw.pose_covs

    @property
    def timestamps(self) -> np.ndarray:
        """(N,) s, the sequence's frame times."""
        return self.raw.timestamps

    @property
    def frames(self) -> tuple:
        """Per-frame records (:class:`emse3_cli.pipeline.FrameRecord`): status, inliers, ..."""
        return self.raw.frames

    @property
    def config(self):
        return self.raw.config

    @property
    def fps(self) -> float:
        return self.raw.fps

    def report(self) -> dict:
        """The figures of ``report.json`` (path length, loop closure, fps; with ground truth end
        point, RPE, ATE, KITTI metric, NEES)."""
        from .pipeline import build_report
        return build_report(self.raw, self.sequence)

    def evaluate(self, gt: np.ndarray | None = None) -> dict:
        """:func:`evaluate` against ``gt`` (N, 4, 4), default the sequence's ground truth."""
        gt = self.sequence.gt_poses if gt is None else gt
        if gt is None:
            raise ValueError(f"{self.sequence.name}: no ground truth; pass gt (N, 4, 4)")
        return evaluate(gt, self)

    def plot(self, ax=None, path: str | Path | None = None, gt: bool = True):
        """:func:`plot` of this trajectory (with the sequence's ground truth when ``gt``)."""
        return plot(self, gt=self.sequence.gt_poses if gt else None, ax=ax, path=path)


def run(sequence, config=None, *, selector: str | None = None, fast: bool = False,
        on_frame: Callable | None = None, threads: int | None = None, **open_kw) -> Result:
    """Estimate the trajectory of a sequence (the pipeline of ``emse3 run``).

    Parameters
    ----------
    sequence : Sequence, str or Path   an opened sequence, or a path for :func:`open_sequence`
        (``open_kw`` are its keywords: calib, gt, left_topic, ...)
    config : see :func:`load_config`
    selector : str, optional   em-refine (default), em, ransac, ransac-refine, pnp
    fast : bool   tracked corners (KLT) instead of SIFT
    on_frame : callable(FrameRecord), optional   called as each frame is done (progress)
    threads : int, optional   the run's threads, as ``emse3 run --threads`` (1: strictly
        single-threaded); None: the process's own. The result does not depend on it.

    Returns
    -------
    Result
    """
    from .allocator import limit_threads
    from .pipeline import run_trackers
    seq = sequence if hasattr(sequence, "load") else open_sequence(sequence, **open_kw)
    if open_kw and seq is sequence:
        raise TypeError(f"run: {', '.join(open_kw)} apply to a path, not to an open sequence")
    cfg = load_config(config, selector=selector, fast=fast)
    cb = None if on_frame is None else (lambda i, rec: on_frame(rec))
    with limit_threads(threads):
        return Result(seq, run_trackers(seq, [cfg], cb, threads=threads)[0])


def run_folder(sequence: str | Path, out: str | Path, config: str | Path | None = None, *,
               selector: str | None = None, fast: bool = False, overwrite: bool = False,
               calib: str | Path | None = None, gt: str | Path | None = None, **source) -> dict:
    """Estimate a sequence's trajectory into a result folder, exactly as ``emse3 run`` writes it
    (poses.txt, trajectory_tum.txt, covariances.npz, frames.csv, report.json, ...), with no
    command line involved (:func:`emse3_cli.jobs.run.execute_run`).

    Parameters
    ----------
    sequence : str or Path   a folder, a bag or a video (``source``: its keywords, as
        :func:`open_sequence`'s: left_topic, right_topic, gt_topic, stamp_tolerance_s,
        stereo_layout, right_video)
    out : str or Path   a new or empty folder (or an earlier result of ``run`` with ``overwrite``)
    config : str or Path, optional   a run YAML (``--config``)
    selector, fast, overwrite, calib, gt : as ``emse3 run``'s options

    Returns
    -------
    dict   the folder's report.json content; a run over ``max_bridged_share`` raises
    :class:`~emse3_cli.errors.RunFailed` (``emse3 run``'s exit 1), a user mistake
    :class:`~emse3_cli.errors.UserError`
    """
    from .jobs.run import check_bridged_share, execute_run
    res = execute_run(str(sequence), calib=None if calib is None else str(calib),
                      config_path=None if config is None else str(config),
                      gt=None if gt is None else str(gt), out=str(out), selector=selector,
                      fast=fast, overwrite=overwrite, source=source or None)
    check_bridged_share([res.report], False)
    return res.report


def _poses(x) -> np.ndarray:
    return np.asarray(x.poses if hasattr(x, "poses") else x, float)


def evaluate(gt, est) -> dict:
    """KITTI devkit metric, ATE, RPE and end-point error of an estimate against ground truth.

    Parameters
    ----------
    gt : array, shape (N, 4, 4)   ground-truth ``T_world_cam``, metres
    est : Result or array, shape (N, 4, 4)   the estimate, frame by frame

    Returns
    -------
    dict   ``end_point_error_m`` / ``_pct``, ``rpe_trans_rmse_m``, ``rpe_rot_rmse_deg``,
        ``ate_rmse_m``, ``ate_aligned_rmse_m``, ``kitti_t_err_pct``,
        ``kitti_r_err_deg_per_100m``, ``gt_distance_m``, ``est_distance_m``, ``frames``
        (:func:`emse3_cli.metrics.evaluate.evaluate`; undefined figures None)
    """
    from .metrics.evaluate import evaluate as _evaluate
    return _evaluate(_poses(gt), _poses(est))


def plot(*trajectories, gt=None, ax=None, path: str | Path | None = None, labels=None):
    """Top view (x right, z forward of the first left camera, metres) of one or more
    trajectories, with the ground truth dashed.

    Parameters
    ----------
    *trajectories : Result or array (N, 4, 4)
    gt : array, shape (N, 4, 4), optional
    ax : matplotlib Axes, optional   drawn into (else a new figure)
    path : str or Path, optional   the figure is saved there (PNG, PDF, ... by the suffix)
    labels : list of str, optional   legend names (default: each Result's selector)

    Returns
    -------
    matplotlib Axes
    """
    import matplotlib.pyplot as plt
    if ax is None:
        _fig, ax = plt.subplots(figsize=(6.4, 5.6))
    if gt is not None:
        G = _poses(gt)
        ax.plot(G[:, 0, 3], G[:, 2, 3], "k--", lw=1.4, label="ground truth")
    for i, t in enumerate(trajectories):
        P = _poses(t)
        name = (labels[i] if labels else t.config.selector if hasattr(t, "config")
                else f"trajectory {i + 1}")
        line, = ax.plot(P[:, 0, 3], P[:, 2, 3], "-", lw=1.5, label=name)
        ax.plot(P[-1, 0, 3], P[-1, 2, 3], "s", color=line.get_color(), ms=4)
    if trajectories:
        P0 = _poses(trajectories[0])
        ax.plot(P0[0, 0, 3], P0[0, 2, 3], "ko", ms=5, label="start")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("z (m, forward)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    if path is not None:
        ax.figure.savefig(path, dpi=110, bbox_inches="tight")
    return ax


def render_loop(out: str | Path, frames: int | None = None, *, preset: str = "demo",
           workers: int = 1, overwrite: bool = False) -> Path:
    """Render the built-in street loop (exact ground truth) into ``out``, as ``emse3 render``
    does (:func:`open_sequence` reads it); an earlier render of the same scene there is reused.

    Parameters
    ----------
    out : str or Path   a new or empty folder, or an earlier render
    frames : int, optional   the first ``frames`` frames (default: the whole loop)
    preset : "demo" | "long"
    workers : int   render processes (the images do not depend on it); more than 1 starts
        processes, which in a script needs the ``if __name__ == "__main__":`` guard
    overwrite : bool   replace an earlier render of another scene there

    Returns
    -------
    Path   ``out``
    """
    from .jobs.render import execute_render, resolve_render_config
    cfg = resolve_render_config(preset, None, frames, None, None)
    return execute_render(cfg, Path(out), workers=workers, reuse=True, overwrite=overwrite).out
