"""6x6 covariance conventions and their conversions.

Two conventions are used (translation block first, then rotation, in both):

``"half_angle_right"`` (the EM chart, METHOD.md section 2-3)
    A motion near the mean M̄ is ``(v̄ + δv, q̄ ⊗ exp(δu))``: δv in metres in the parent frame,
    δu the half-angle quaternion log of the relative rotation, right (body-side) placement.
``"rotvec_left"`` (every file, HEIV, chaining)
    ``(t̄ + δt, Exp(δφ) R̄)``: δt in metres in the parent frame, δφ a rotation vector in radians
    applied on the left (in the parent frame).

Since ``q̄ ⊗ exp(δu)`` is ``Exp(2 δu)`` applied on the right, ``δφ = 2 R̄ δu``.
"""
from __future__ import annotations

import numpy as np

from . import quaternion as Q

__all__ = ["CONVENTIONS", "convert_cov", "FILE_CONVENTION_TEXT"]

CONVENTIONS = ("half_angle_right", "rotvec_left")

FILE_CONVENTION_TEXT = (
    "6x6, order (tx, ty, tz, rx, ry, rz): translation in metres, additive in the parent frame; "
    "rotation vector in radians, left perturbation R = Exp(phi) R_mean (parent frame)"
)


def _jac_half_right_to_rotvec_left(q: np.ndarray) -> np.ndarray:
    """(..., 6, 6) Jacobian d(δt, δφ)/d(δv, δu) at mean rotation q (..., 4)."""
    q = np.asarray(q, dtype=float)
    J = np.zeros(q.shape[:-1] + (6, 6))
    J[..., :3, :3] = np.eye(3)
    J[..., 3:, 3:] = 2.0 * Q.q_to_matrix(q)
    return J


def convert_cov(cov: np.ndarray, q_mean: np.ndarray, src: str, dst: str) -> np.ndarray:
    """Convert covariance(s) (..., 6, 6) at mean rotation(s) ``q_mean`` (..., 4) from ``src``
    convention to ``dst`` (names in :data:`CONVENTIONS`)."""
    for name in (src, dst):
        if name not in CONVENTIONS:
            raise ValueError(f"unknown covariance convention {name!r}; known: {CONVENTIONS}")
    cov = np.asarray(cov, dtype=float)
    if src == dst:
        return cov.copy()
    J = _jac_half_right_to_rotvec_left(q_mean)
    if src == "rotvec_left":
        J = np.linalg.inv(J)
    return J @ cov @ np.swapaxes(J, -1, -2)
