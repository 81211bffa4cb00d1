"""Read back an ``emse3 run`` folder (what :class:`~emse3_cli.io.results.ResultWriter` wrote).

``compare`` draws its figures and tables from the run folders of its selectors, so a figure is
exactly what the files say (and can be redrawn from the folders alone).
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserError, shown
from .trajectory import read_kitti

__all__ = ["RunFolder", "read_run_folder", "TIMING_STAGES"]

#: frames.csv timing columns (ms) in pipeline order, without the total
TIMING_STAGES = ("load", "extract", "match", "landmarks", "hypotheses", "select")


@dataclass(frozen=True, eq=False)
class RunFolder:
    """One run folder, read back.

    Attributes
    ----------
    path : Path
    report : dict   report.json
    poses : array, shape (N, 4, 4)   T_world_cam (world = camera 0), metres
    motion_covs, pose_covs : array, shape (N, 6, 6)   ``rotvec_left`` (see the folder's README)
    timestamps : array, shape (N,)   s
    status : array of str, shape (N,)   first | ok | bridged
    timings_ms : dict stage -> array, shape (N,)   frames.csv ``t_<stage>_ms``, plus ``total``
    """

    path: Path
    report: dict
    poses: np.ndarray
    motion_covs: np.ndarray
    pose_covs: np.ndarray
    timestamps: np.ndarray
    status: np.ndarray
    timings_ms: dict

    @property
    def selector(self) -> str:
        return self.report["selector"]

    @property
    def motions(self) -> np.ndarray:
        """T_prev_curr[k] = inv(T_world_cam[k-1]) T_world_cam[k], shape (N, 4, 4); [0] = I."""
        P = self.poses
        M = np.tile(np.eye(4), (len(P), 1, 1))
        if len(P) > 1:
            M[1:] = np.linalg.inv(P[:-1]) @ P[1:]
        return M


def read_run_folder(path: str | Path) -> RunFolder:
    """Read poses.txt, covariances.npz, frames.csv and report.json of a complete run folder.

    Raises UserError naming the file when one is missing or the run did not complete.
    """
    p = Path(path)
    try:
        report = json.loads((p / "report.json").read_text(encoding="utf-8"))
        if report.get("status") != "complete":
            raise UserError(f"{shown(p / 'report.json')}: the run is {report.get('status')!r}, "
                            "not complete (run it again)")
        poses = read_kitti(p / "poses.txt")
        with np.load(p / "covariances.npz") as z:
            mc, pc, ts = z["motion_covs"], z["pose_covs"], z["timestamps"]
            status = np.asarray(z["status"]).astype(str)
        with (p / "frames.csv").open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except FileNotFoundError as e:
        raise UserError(f"{shown(e.filename)}: missing from the run folder (run it "
                        "again)") from None
    timings = {s: np.array([float(r[f"t_{s}_ms"]) for r in rows])
               for s in TIMING_STAGES + ("total",)}
    return RunFolder(p, report, poses, mc, pc, ts, status, timings)
