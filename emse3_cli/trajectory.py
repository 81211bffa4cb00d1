"""Chaining frame-to-frame motions and their covariances into a trajectory (METHOD.md section 0).

``T_world_cam[k] = T_world_cam[k-1] @ T_prev_curr[k]``, ``T_world_cam[0] = I`` (the world frame is
the left camera frame at frame 0).

Covariances use the ``"rotvec_left"`` convention of :mod:`emse3_cli.geometry.covariance`:
order (translation, rotation); a pose near its mean is ``(t̄ + δt, Exp(δφ) R̄)`` with δt in
metres in the parent (world) frame and δφ a rotation vector in radians applied on the left.
With the pose ``(R1, t1)`` and the relative motion ``(R2, t2)`` (both perturbed that way,
independently), the composition is ``(R1 R2, R1 t2 + t1)`` and to first order

    δt = δt1 - [R1 t2]_x δφ1 + R1 δt2,       δφ = δφ1 + R1 δφ2,

so ``Σ_k = J_pose Σ_{k-1} J_pose^T + J_rel Σ_rel J_rel^T`` with
``J_pose = [[I, -[R1 t2]_x], [0, I]]`` and ``J_rel = [[R1, 0], [0, R1]]``.

Pure numpy; no files, no printing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import SE3
from .geometry.quaternion import skew

__all__ = ["Trajectory", "chain", "compose_cov", "chain_covariances"]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A chained trajectory with covariances.

    Attributes
    ----------
    poses : array, shape (N, 4, 4)
        ``T_world_cam[k]``, metres; ``poses[0] = I``.
    pose_covs : array, shape (N, 6, 6)
        Covariance of each pose, ``"rotvec_left"`` (world frame); ``pose_covs[0] = 0``.
    motion_covs : array, shape (N, 6, 6)
        Covariance of each frame-to-frame motion ``T_prev_curr[k]``, ``"rotvec_left"`` (frame of
        camera k-1); ``motion_covs[0] = 0`` (no motion into frame 0).
    """

    poses: np.ndarray
    pose_covs: np.ndarray
    motion_covs: np.ndarray


def compose_cov(pose: np.ndarray, pose_cov: np.ndarray, rel: np.ndarray,
                rel_cov: np.ndarray) -> np.ndarray:
    """Covariance of ``pose @ rel`` (first order, independent inputs, ``"rotvec_left"``).

    Parameters
    ----------
    pose : array, shape (4, 4)   T_world_prev (R1, t1), metres
    pose_cov : array, shape (6, 6)   its covariance, rotvec_left, world frame
    rel : array, shape (4, 4)   T_prev_curr (R2, t2), metres
    rel_cov : array, shape (6, 6)   its covariance, rotvec_left, frame prev

    Returns
    -------
    array, shape (6, 6)   covariance of T_world_curr, rotvec_left, world frame (symmetric)
    """
    R1 = pose[:3, :3]
    Jp = np.eye(6)
    Jp[:3, 3:] = -skew(R1 @ rel[:3, 3])
    Jr = np.zeros((6, 6))
    Jr[:3, :3] = R1
    Jr[3:, 3:] = R1
    S = Jp @ pose_cov @ Jp.T + Jr @ rel_cov @ Jr.T
    return 0.5 * (S + S.T)


def chain(motions: np.ndarray) -> np.ndarray:
    """Chain frame-to-frame motions into poses.

    Parameters
    ----------
    motions : array, shape (N, 4, 4)
        ``T_prev_curr[k]`` for k = 0..N-1 (``motions[0]`` is ignored: frame 0 is the world).

    Returns
    -------
    array, shape (N, 4, 4)   ``T_world_cam[k]``, ``[0] = I``
    """
    M = np.asarray(motions, float)
    out = np.empty_like(M)
    out[0] = np.eye(4)
    for k in range(1, M.shape[0]):  # a loop over frames
        out[k] = out[k - 1] @ M[k]
    return out


def chain_covariances(motions: np.ndarray, motion_covs: np.ndarray) -> Trajectory:
    """Chain motions and propagate covariances (module docstring).

    Parameters
    ----------
    motions : array, shape (N, 4, 4)   T_prev_curr[k]; [0] ignored
    motion_covs : array, shape (N, 6, 6)   their covariances, rotvec_left; [0] ignored

    Returns
    -------
    Trajectory
    """
    M = np.asarray(motions, float)
    C = np.asarray(motion_covs, float).copy()
    if M.ndim != 3 or M.shape[1:] != (4, 4) or C.shape != (M.shape[0], 6, 6):
        raise ValueError(f"chain_covariances: motions (N,4,4) and covs (N,6,6) expected, got "
                         f"{M.shape}, {C.shape}")
    poses = chain(M)
    P = np.zeros_like(C)
    C[0] = 0.0
    for k in range(1, M.shape[0]):
        P[k] = compose_cov(poses[k - 1], P[k - 1], M[k], C[k])
    return Trajectory(poses, P, C)


def se3_of(T: np.ndarray) -> SE3:
    """Matrix (4, 4) -> SE3, a small convenience for callers that mix both."""
    return SE3.from_matrix(T)
