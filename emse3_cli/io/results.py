"""The self-describing output folder of ``emse3 run``, written as the run goes.

Files (see :data:`README_TEXT`, which is also written into the folder as ``README.md``):

- ``frames.csv``: one row per frame, flushed after each frame.
- ``poses_partial.txt``: KITTI pose lines appended (and flushed) per frame while running;
  replaced by ``poses.txt`` at the end.
- ``poses.txt``: KITTI odometry format, one line per input frame, frame 0 the identity.
- ``trajectory_tum.txt``: TUM format with the frames' timestamps and a header comment.
- ``covariances.npz``: ``motion_covs`` (N, 6, 6), ``pose_covs`` (N, 6, 6), ``timestamps`` (N,),
  ``convention`` (string), ``status`` (N,) strings.
- ``report.json``: summary figures (and ``gt`` when ground truth exists).
- ``config_resolved.yaml``: the full configuration; ``emse3 run --config`` on it reproduces the run.
"""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..errors import UserError
from ..geometry import FILE_CONVENTION_TEXT
from .trajectory import TUM_HEADER, write_kitti, write_tum

__all__ = ["ResultWriter", "FRAME_COLUMNS", "README_TEXT", "json_clean"]

#: frames.csv columns, in order (timings in milliseconds per stage).
FRAME_COLUMNS = ("frame", "timestamp_s", "status", "reason", "features_left", "features_right",
                 "stereo_matches", "quad_matches", "landmarks", "hypotheses", "inliers",
                 "em_iterations", "p_inlier", "method", "disparity_offset_px", "t_load_ms",
                 "t_extract_ms",
                 "t_match_ms", "t_landmarks_ms", "t_hypotheses_ms", "t_select_ms", "t_total_ms")

README_TEXT = f"""# emse3 run results

- `poses.txt`: KITTI odometry poses, one line per input frame (12 numbers: row-major 3x4
  T_world_cam), frame 0 = identity; world = left camera at frame 0 (x right, y down, z forward),
  metres. `evo_ape kitti GT poses.txt` reads it.
- `trajectory_tum.txt`: the same poses as `timestamp tx ty tz qx qy qz qw` (seconds; dataset
  timestamps, else index / rate).
- `covariances.npz`: `motion_covs` (N, 6, 6) covariance of each frame-to-frame motion
  T_prev_curr[k] (frame k-1; [0] = 0), `pose_covs` (N, 6, 6) of each chained pose T_world_cam[k]
  (world frame), `convention`: {FILE_CONVENTION_TEXT}; also `timestamps` (N,) s and `status` (N,).
- `frames.csv`: per frame: features left/right, stereo matches, quad matches, landmarks,
  hypotheses, inliers (landmarks), EM iterations, p_inlier (EM mixing weight eq. 14, -1 if not
  reported), status (first | ok | bridged: the prediction was used, `reason` says why), method,
  disparity_offset_px (added to the disparities of this frame's quads; self-calibrated online
  when `estimate_disparity_offset`), time per stage in ms (load, extract, match, landmarks,
  hypotheses, select incl. the offset update, total).
- `report.json`: frames, bridged_frames, fallback_frames (estimated by the fallback selector),
  disparity_offset_px (final), distance_m (estimated
  path length), loop_closure_error_m
  and _pct (final vs start position, % of distance travelled), fps, selector, and `gt` (end point,
  RPE, ATE without alignment, KITTI devkit metric; null when undefined) when ground truth exists.
- `config_resolved.yaml`: every parameter of the run.
- `trajectory_top.png`: top view (x-z) with the ground truth.
"""


def json_clean(v: Any) -> Any:
    """Recursively replace non-finite floats by None and numpy scalars by Python ones."""
    if isinstance(v, dict):
        return {k: json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


class ResultWriter:
    """Writes the output folder; :meth:`frame` per frame (flushed), :meth:`finish` at the end.

    Parameters
    ----------
    out : path   the folder (created; existing result files in it are overwritten)
    config_dict : dict   the resolved configuration (written at once)
    """

    def __init__(self, out: str | os.PathLike, config_dict: dict) -> None:
        self.out = Path(out)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(f"{self.out}: cannot create the output folder ({e.strerror})") from None
        (self.out / "config_resolved.yaml").write_text(
            "# emse3 run: resolved configuration (units in configs/run.yaml)\n"
            + yaml.safe_dump(config_dict, sort_keys=False))
        (self.out / "README.md").write_text(README_TEXT)
        self._csv_fh = (self.out / "frames.csv").open("w", newline="")
        self._csv = csv.writer(self._csv_fh)
        self._csv.writerow(FRAME_COLUMNS)
        self._csv_fh.flush()
        self._poses_fh = (self.out / "poses_partial.txt").open("w")

    def frame(self, rec) -> None:
        """Append one :class:`~emse3_cli.pipeline.FrameRecord` to frames.csv and the pose log."""
        t = rec.timings_ms
        row = [rec.index, f"{rec.timestamp:.9f}", rec.status, rec.reason, rec.n_left, rec.n_right,
               rec.n_stereo, rec.n_matches, rec.n_landmarks, rec.n_hypotheses, rec.n_inliers,
               rec.iterations, _fmt(float(rec.p_inlier)), rec.method,
               _fmt(float(rec.disparity_offset_px)),
               *[_fmt(float(t.get(s, 0.0))) for s in ("load", "extract", "match", "landmarks",
                                                         "hypotheses", "select", "total")]]
        self._csv.writerow(row)
        self._csv_fh.flush()
        write_kitti(self._poses_fh, rec.pose[None])
        self._poses_fh.flush()

    def finish(self, result, report: dict) -> None:
        """Write poses.txt, trajectory_tum.txt, covariances.npz and report.json; close files."""
        self.close()
        for name, arr in (("poses", result.poses), ("pose_covs", result.pose_covs),
                          ("motion_covs", result.motion_covs)):
            if not np.all(np.isfinite(arr)):
                raise RuntimeError(f"internal error: non-finite values in {name}")
        write_kitti(self.out / "poses.txt", result.poses)
        (self.out / "poses_partial.txt").unlink(missing_ok=True)
        write_tum(self.out / "trajectory_tum.txt", result.timestamps, result.poses,
                  header=TUM_HEADER + "\nwritten by emse3 run; frame 0 is the identity")
        np.savez(self.out / "covariances.npz", motion_covs=result.motion_covs,
                 pose_covs=result.pose_covs, timestamps=result.timestamps,
                 convention=np.array(FILE_CONVENTION_TEXT),
                 status=np.array([f.status for f in result.frames]))
        (self.out / "report.json").write_text(json.dumps(json_clean(report), indent=2) + "\n")

    def close(self) -> None:
        for fh in (self._csv_fh, self._poses_fh):
            if not fh.closed:
                fh.close()
