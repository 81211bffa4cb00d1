"""The self-describing output folder of ``emse3 run``, written as the run goes.

Files (see :data:`README_TEXT`, which is also written into the folder as ``README.md``):

- ``frames.csv``: one row per frame, flushed after each frame.
- ``poses_partial.txt``: KITTI pose lines appended (and flushed) per frame while running;
  replaced by ``poses.txt`` at the end.
- ``poses.txt``: KITTI odometry format, one line per input frame, frame 0 the identity.
- ``trajectory_tum.txt``: TUM format with the frames' timestamps and a header comment.
- ``covariances.npz``: ``motion_covs`` (N, 6, 6), ``pose_covs`` (N, 6, 6), ``timestamps`` (N,),
  ``convention`` (string), ``status`` (N,) strings.
- ``report.json``: ``status`` (partial while running or when interrupted, complete, failed),
  ``frames_written``, emse3 version, config hash, summary figures (and ``gt`` when ground truth
  exists).
- ``resume.pkl``: the checkpoint ``--resume`` continues from (:mod:`.checkpoint`), kept until the
  run completes.
- ``.emse3.json``: the manifest (command and every file written; see :mod:`.output`).
- ``config_resolved.yaml``: the full configuration; ``emse3 run --config`` on it reproduces the run.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
from typing import Any

import numpy as np

from .. import __version__
from ..config import safe_dump_yaml
from ..errors import shown
from ..geometry import FILE_CONVENTION_TEXT
from .output import OutputDir, atomic_open, atomic_save_npz, atomic_write_text, named_errors
from .trajectory import TUM_HEADER, write_kitti, write_tum

__all__ = ["ResultWriter", "FRAME_COLUMNS", "README_TEXT", "json_clean", "config_hash"]

#: frames.csv columns, in order (timings in milliseconds per stage).
FRAME_COLUMNS = ("frame", "timestamp_s", "status", "reason", "features_left", "features_right",
                 "stereo_matches", "quad_matches", "landmarks", "hypotheses", "inliers",
                 "em_iterations", "p_inlier", "method", "disparity_offset_px",
                 "disparity_offset_sigma_px", "stereo_dy_px", "stereo_dy_spread_px",
                 "quads_off_row", "t_load_ms", "t_extract_ms",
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
  disparity_offset_sigma_px (its standard deviation: batch means over blocks of frames, 0 when
  fixed), disparity_offset_px (added to the disparities of this frame's quads; self-calibrated online
  when `estimate_disparity_offset`), stereo_dy_px and stereo_dy_spread_px (median and robust
  spread of y_l - y_r over the frame's stereo matches: the rectification residual; empty
  with fewer than 8 matches), quads_off_row (quads dropped before quad_matches because a stereo
  match sat off the frame's row, `matcher.epipolar_mad_k`; 0 when off), time per stage in ms
  (load, extract, match, landmarks, hypotheses, select incl. the offset update, total).
- `report.json`: status (`partial` while the run goes or after an interrupt, `complete`, or
  `failed` with `error`), frames_written (rows of frames.csv the other files agree with),
  emse3_version, config_sha256 (SHA-256 of config_resolved.yaml's parameters as sorted JSON),
  frames, bridged_frames, fallback_frames (estimated by the fallback selector),
  disparity_offset_px (final) with disparity_offset_sigma_px and
  disparity_offset_converged_frame (first frame whose offset had sigma < 0.02 px; null: not
  converged), rectification (the median over frames of stereo_dy_px and stereo_dy_spread_px,
  the epipolar band and the share of true stereo matches it loses at those; `emse3 run` warns
  above 5 % or when the median is beyond half the band; epipolar_mad_k and the share of quads
  dropped off their row, null when off), distance_m (estimated path length), loop_closure_error_m
  and _pct (final vs start position, % of distance travelled), fps, selector, and `gt` (end point,
  RPE, ATE without alignment, KITTI devkit metric, motion NEES, the translation direction offset;
  null when undefined) when ground truth exists.
- `config_resolved.yaml`: every parameter of the run.
- `trajectory_top.png`: top view (x-z) with the ground truth.
- `resume.pkl`: while the run is not complete, the checkpoint `emse3 run --resume` continues from
  (deleted when the run completes).
- `.emse3.json`: the manifest: the command and every file it wrote (`--overwrite` deletes only these).
"""


def json_clean(v: Any) -> Any:
    """Recursively replace non-finite floats by None, numpy scalars by Python ones and
    undecodable path bytes in strings by ``\\xNN`` escapes."""
    if isinstance(v, dict):
        return {k: json_clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, str):     # a path with bytes that are not UTF-8: \xNN escapes, valid JSON
        return shown(v)
    return v


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def _row(rec) -> list:
    """frames.csv row (:data:`FRAME_COLUMNS`) of one FrameRecord."""
    t = rec.timings_ms
    return [rec.index, f"{rec.timestamp:.9f}", rec.status, rec.reason, rec.n_left, rec.n_right,
            rec.n_stereo, rec.n_matches, rec.n_landmarks, rec.n_hypotheses, rec.n_inliers,
            rec.iterations, _fmt(float(rec.p_inlier)), rec.method,
            _fmt(float(rec.disparity_offset_px)), _fmt(float(rec.disparity_offset_sigma_px)),
            *[_fmt(float(v)) if math.isfinite(v) else ""          # empty: too few matches
              for v in (rec.stereo_dy_px, rec.stereo_dy_spread_px)],
            rec.n_epipolar_rejected,
            *[_fmt(float(t.get(s, 0.0))) for s in ("load", "extract", "match", "landmarks",
                                                      "hypotheses", "select", "total")]]


def config_hash(config_dict: dict) -> str:
    """SHA-256 (hex) of a resolved configuration, canonical JSON (sorted keys): two runs with the
    same hash used the same parameters."""
    text = json.dumps(json_clean(config_dict), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class ResultWriter:
    """Writes the output folder; :meth:`frame` per frame (flushed), :meth:`finish` at the end.

    With ``records`` (``--resume``), frames.csv and poses_partial.txt are rebuilt from the
    checkpoint's records (rows written after the checkpoint are dropped; they are computed again)
    and grow from there; a partial result's final files are deleted.

    ``report.json`` exists from the start with ``"status": "partial"``; :meth:`write_report`
    replaces it with ``"complete"`` at the end, :meth:`fail` with ``"failed"`` when the run
    stops on an error. Every file is recorded in the folder's manifest before it is written and
    every final file is written atomically (:mod:`emse3_cli.io.output`).

    Parameters
    ----------
    out : OutputDir   the prepared folder (:func:`emse3_cli.io.output.prepare_output_dir`)
    config_dict : dict   the resolved configuration (written at once, and hashed)
    meta : dict, optional   extra fields of every report.json (the sequence, ...)
    records : list of FrameRecord, optional   the frames already done (resuming)
    """

    #: every file an ``emse3 run`` folder may hold (for the up-front name check).
    FILES = ("config_resolved.yaml", "README.md", "report.json", "frames.csv",
             "poses_partial.txt", "poses.txt", "trajectory_tum.txt", "covariances.npz",
             "trajectory_top.png", "resume.pkl")

    def __init__(self, out: OutputDir, config_dict: dict, meta: dict | None = None,
                 records: list | None = None) -> None:
        self.dir = out
        self.out = out.path
        self._head = {"status": "partial", "command": "run", "emse3_version": __version__,
                      "config_sha256": config_hash(config_dict), **(meta or {})}
        self._rows = 0
        out.claim("report.json", "config_resolved.yaml", "README.md", "frames.csv",
                  "poses_partial.txt")
        self.write_report({}, "partial")
        atomic_write_text(out.file("config_resolved.yaml"),
                          "# emse3 run: resolved configuration (units in configs/run.yaml)\n"
                          + safe_dump_yaml({"emse3_version": __version__, **config_dict},
                                           sort_keys=False))
        atomic_write_text(out.file("README.md"), README_TEXT)
        if records:       # --resume: the per-frame files rebuilt from the checkpoint's records
            for name in ("poses.txt", "trajectory_tum.txt", "covariances.npz",
                         "trajectory_top.png"):   # a partial result's, now stale
                self.out.joinpath(name).unlink(missing_ok=True)
            with atomic_open(out.file("frames.csv"), newline="") as fh:
                w = csv.writer(fh)
                w.writerow(FRAME_COLUMNS)
                w.writerows(_row(r) for r in records)
            with atomic_open(out.file("poses_partial.txt")) as fh:
                write_kitti(fh, np.stack([r.pose for r in records]))
            self._rows = len(records)
            self._csv_fh = out.file("frames.csv").open("a", newline="", encoding="utf-8")
            self._poses_fh = out.file("poses_partial.txt").open("a", encoding="utf-8")
        else:
            self._csv_fh = out.file("frames.csv").open("w", newline="", encoding="utf-8")
            with named_errors(self.out / "frames.csv"):
                csv.writer(self._csv_fh).writerow(FRAME_COLUMNS)
                self._csv_fh.flush()
            self._poses_fh = out.file("poses_partial.txt").open("w", encoding="utf-8")
        self._csv = csv.writer(self._csv_fh)

    @property
    def config_sha256(self) -> str:
        return self._head["config_sha256"]

    def frame(self, rec) -> None:
        """Append one :class:`~emse3_cli.pipeline.FrameRecord` to frames.csv and the pose log."""
        with named_errors(self.out / "frames.csv"):      # a full disk: name the file
            self._csv.writerow(_row(rec))
            self._csv_fh.flush()
        with named_errors(self.out / "poses_partial.txt"):
            write_kitti(self._poses_fh, rec.pose[None])
            self._poses_fh.flush()
        self._rows += 1

    @property
    def rows(self) -> int:
        """Frames written to frames.csv so far."""
        return self._rows

    def finish(self, result) -> None:
        """Write poses.txt, trajectory_tum.txt and covariances.npz (atomically); close the
        per-frame files. The final files hold exactly the rows frames.csv holds."""
        self.close()
        n = len(result.poses)
        if n != self._rows or len(result.frames) != n:
            raise RuntimeError(f"internal error: {n} poses and {len(result.frames)} frame records "
                               f"but {self._rows} rows written to frames.csv")
        for name, arr in (("poses", result.poses), ("pose_covs", result.pose_covs),
                          ("motion_covs", result.motion_covs)):
            if not np.all(np.isfinite(arr)):
                raise RuntimeError(f"internal error: non-finite values in {name}")
        self.dir.claim("poses.txt", "trajectory_tum.txt", "covariances.npz")
        with atomic_open(self.dir.file("poses.txt")) as fh:
            write_kitti(fh, result.poses)
        (self.out / "poses_partial.txt").unlink(missing_ok=True)
        with atomic_open(self.dir.file("trajectory_tum.txt")) as fh:
            write_tum(fh, result.timestamps, result.poses,
                      header=TUM_HEADER + "\nwritten by emse3 run; frame 0 is the identity")
        extra = {}
        wc = getattr(result, "window_motion_covs", None)
        if wc is not None:       # the window smoother's marginal motion covariances
            extra["window_motion_covs"] = wc
        atomic_save_npz(self.dir.file("covariances.npz"), motion_covs=result.motion_covs,
                        pose_covs=result.pose_covs, timestamps=result.timestamps,
                        convention=np.array(FILE_CONVENTION_TEXT),
                        status=np.array([f.status for f in result.frames]), **extra)

    def write_report(self, report: dict, status: str = "complete", error: str | None = None) -> dict:
        """Write report.json (atomically): ``status`` ("complete" | "partial" | "failed"), the
        emse3 version, the config hash, then ``report``; returns the document written."""
        if status not in ("complete", "partial", "failed"):
            raise ValueError(f"report status must be complete, partial or failed, got {status!r}")
        doc = {**self._head, "status": status, "frames_written": self._rows}
        if error is not None:
            doc["error"] = error
        doc.update(report)
        atomic_write_text(self.dir.file("report.json"),
                          json.dumps(json_clean(doc), indent=2) + "\n")
        return doc

    def fail(self, error: str) -> None:
        """Close the per-frame files and mark the folder failed (report.json status "failed")."""
        self.close()
        self.write_report({}, "failed", error=error)

    def close(self) -> None:
        for name in ("_csv_fh", "_poses_fh"):
            fh = getattr(self, name, None)
            if fh is not None and not fh.closed:
                with named_errors(fh.name):
                    fh.close()
