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

__all__ = ["CONVENTIONS", "convert_cov", "FILE_CONVENTION_TEXT", "inv2", "inv3"]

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


def inv2(c: np.ndarray) -> np.ndarray:
    """Inverses of 2x2 matrices (..., 2, 2), in closed form."""
    det = c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] * c[..., 1, 0]
    out = np.empty_like(c)
    out[..., 0, 0] = c[..., 1, 1] / det
    out[..., 1, 1] = c[..., 0, 0] / det
    out[..., 0, 1] = -c[..., 0, 1] / det
    out[..., 1, 0] = -c[..., 1, 0] / det
    return out


def inv3(a: np.ndarray) -> np.ndarray:
    """Inverse of symmetric positive-definite 3x3 matrices (..., 3, 3), in closed form.

    By the LDL^T factorisation (Cholesky without square roots; reads the upper triangle):
    ``a = L D L^T`` with ``l10 = a01/a00``, ``l20 = a02/a00``, ``d1 = a11 - l10 a01``,
    ``l21 = (a12 - l20 a01)/d1``, ``d2 = a22 - l20 a02 - l21 (a12 - l20 a01)``, and
    ``a^-1 = L^-T D^-1 L^-1``. Backward stable like LAPACK's: on stereo landmark covariances of
    condition up to 1e8 (far points, long along the ray) it stays within 4e-9 of the exact
    inverse, as ``np.linalg.inv`` does, where the adjugate formula erred by 6e-3
    (``tests/test_geometry.py``); and it is ~6x faster than ``np.linalg.inv`` on a stack of 600,
    whose per-matrix LAPACK call dominates at this size.
    """
    a00, a01, a02 = a[..., 0, 0], a[..., 0, 1], a[..., 0, 2]
    a11, a12, a22 = a[..., 1, 1], a[..., 1, 2], a[..., 2, 2]
    l10 = a01 / a00
    l20 = a02 / a00
    d1 = a11 - l10 * a01
    e12 = a12 - l20 * a01
    l21 = e12 / d1
    d2 = a22 - l20 * a02 - l21 * e12
    i0, i1, i2 = 1.0 / a00, 1.0 / d1, 1.0 / d2
    p = l10 * l21 - l20                      # L^-1 = [[1, 0, 0], [-l10, 1, 0], [p, -l21, 1]]
    inv = np.empty(a.shape)                  # one allocation, filled in place (a hot path)
    inv[..., 2, 2] = i2
    inv[..., 1, 2] = inv[..., 2, 1] = -l21 * i2
    inv[..., 0, 2] = inv[..., 2, 0] = p * i2
    inv[..., 1, 1] = i1 + l21 * l21 * i2
    inv[..., 0, 1] = inv[..., 1, 0] = -l10 * i1 - p * l21 * i2
    inv[..., 0, 0] = i0 + l10 * l10 * i1 + p * p * i2
    return inv
