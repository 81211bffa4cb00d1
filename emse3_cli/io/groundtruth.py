"""Ground truth of a sequence: poses of the rectified left camera at the frames, relative to
frame 0, from a KITTI or TUM file (read by the one reader of each format,
:mod:`emse3_cli.io.trajectory`) or from a bag's pose topic (:mod:`emse3_cli.io.bags`).

KITTI files (12 numbers a line) are indexed by frame number: line k is frame k. TUM files
(``t tx ty tz qx qy qz qw``) are associated by time: each frame takes the ground-truth sample
nearest in time if it is within :data:`GT_MATCH_TOL_S` = 1e-3 s; otherwise the pose is
interpolated (linear in translation, slerp in rotation) between the two samples around it if
they are at most :data:`GT_MAX_GAP_S` = 0.1 s apart; a frame outside that is a UserError (no
partial ground truth). The samples need not be in time order in the file.

Poses (METHOD.md section 0): ``T_cam0_camk``, the rectified left camera at frame k in the
rectified left camera frame of frame 0, metres; the first is ``I``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UserError
from ..geometry.quaternion import matrix_to_q, q_to_matrix, qcanon, qconj, qexp, qlog, qmul
from .trajectory import count_columns, read_kitti, read_tum

__all__ = ["gt_from_file", "associate", "relative", "GT_MATCH_TOL_S", "GT_MAX_GAP_S"]

GT_MATCH_TOL_S = 1e-3       # s, nearest ground-truth sample accepted as is
GT_MAX_GAP_S = 0.1          # s, largest gap between two samples we interpolate across


def relative(T: np.ndarray) -> np.ndarray:
    """Poses (N, 4, 4) relative to the first: ``inv(T[0]) @ T``."""
    return np.einsum("ij,njk->nik", np.linalg.inv(T[0]), T)


def associate(t_frames: np.ndarray, t_gt: np.ndarray, T_gt: np.ndarray, where: str) -> np.ndarray:
    """Ground-truth poses at the frame times: nearest within GT_MATCH_TOL_S, else interpolated
    between neighbours at most GT_MAX_GAP_S apart; (N, 4, 4).

    Parameters
    ----------
    t_frames : array, shape (N,)   s, the frames' times
    t_gt : array, shape (M,)   s, the samples' times, sorted
    T_gt : array, shape (M, 4, 4)   the samples' poses
    where : str   the file or topic, for the message
    """
    m = len(t_gt)
    j = np.clip(np.searchsorted(t_gt, t_frames), 1, max(m - 1, 1))
    i0 = np.clip(j - 1, 0, m - 1)
    i1 = np.clip(j, 0, m - 1)
    d0, d1 = np.abs(t_frames - t_gt[i0]), np.abs(t_gt[i1] - t_frames)
    nearest = np.where(d0 <= d1, i0, i1)
    exact = np.minimum(d0, d1) <= GT_MATCH_TOL_S
    inside = (t_gt[i0] <= t_frames) & (t_frames <= t_gt[i1]) & (t_gt[i1] - t_gt[i0] <= GT_MAX_GAP_S)
    ok = exact | inside
    if not ok.all():
        bad = np.flatnonzero(~ok)
        raise UserError(f"{where}: {bad.size} of {len(t_frames)} frames have no ground truth "
                        f"(first frame {bad[0]} at t={t_frames[bad[0]]:.6f} s, samples cover "
                        f"{t_gt[0]:.3f}..{t_gt[-1]:.3f} s); give a ground truth that covers "
                        "the sequence, or pass gt_path")
    out = T_gt[nearest].copy()
    interp = ~exact
    if interp.any():
        a, b = i0[interp], i1[interp]
        s = ((t_frames[interp] - t_gt[a]) / np.maximum(t_gt[b] - t_gt[a], 1e-300))[:, None]
        qa, qb = matrix_to_q(T_gt[a, :3, :3]), matrix_to_q(T_gt[b, :3, :3])
        rel = qcanon(qmul(qconj(qa), qb))
        q = qmul(qa, qexp(s * qlog(rel)))
        out[interp, :3, :3] = q_to_matrix(q)
        out[interp, :3, 3] = (1 - s) * T_gt[a, :3, 3] + s * T_gt[b, :3, 3]
    return out


def gt_from_file(path: Path, frames: np.ndarray, times: np.ndarray,
                 T_pose_cam: np.ndarray) -> np.ndarray:
    """Ground truth of the rectified left camera from a KITTI or TUM file.

    KITTI files (12 columns) are indexed by ``frames`` (frame numbers); TUM files (8 columns) are
    associated by ``times``. Each pose is right-multiplied by ``T_pose_cam`` (the rectified left
    camera in the frame the file describes), then made relative to frame 0.
    """
    if not path.is_file():
        raise UserError(f"{path}: ground-truth file not found")
    ncol = count_columns(path)
    if ncol == 12:
        T = read_kitti(path)
        if frames.max() >= len(T):
            raise UserError(f"{path}: has {len(T)} poses but the sequence has frame "
                            f"{int(frames.max())}; use the ground truth of this sequence")
        T = T[frames]
    elif ncol == 8:
        t_gt, T_gt = read_tum(path)
        o = np.argsort(t_gt, kind="stable")
        T = associate(times, t_gt[o], T_gt[o], str(path))
    else:
        raise UserError(f"{path}: ground truth must be KITTI (12 numbers a line) or TUM "
                        f"(t tx ty tz qx qy qz qw), got {ncol} columns")
    return relative(T @ T_pose_cam)
