"""Batched unit quaternions, (w, x, y, z), and the half-angle log/exp of METHOD.md section 2.

All functions broadcast over leading axes: a quaternion array has shape (..., 4), a vector array
shape (..., 3). Nothing is mutated; every function returns new arrays.

Conventions (METHOD.md section 0): Hamilton product, active rotation ``p' = q p q*``, and the sign
of a returned quaternion fixed to w >= 0 where the function says so.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "qmul", "qconj", "qnormalize", "qcanon", "qrotate", "q_to_matrix", "matrix_to_q",
    "qlog", "qexp", "qlog_at", "qexp_at", "rotvec_to_q", "q_to_rotvec", "q_angle",
    "left_matrix", "right_matrix", "skew", "cross3",
]

_SMALL = 1e-12


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of 3-vectors (..., 3), broadcast: the same products and differences as
    ``np.cross`` (bit for bit), without its per-call axis handling (~2x faster on the small
    stacks of the refits, where it is called ~25 times per frame)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]_x``, shape (..., 3) -> (..., 3, 3): ``[v]_x u = v x u``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))   # one allocation, filled in place (a hot path)
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1] = -w
    out[..., 0, 2] = y
    out[..., 1, 0] = w
    out[..., 1, 2] = -x
    out[..., 2, 0] = -y
    out[..., 2, 1] = x
    return out


def qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q``, shapes (..., 4) broadcast, returns (..., 4)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], -1)


def qconj(q: np.ndarray) -> np.ndarray:
    """Conjugate ``q*`` (the inverse of a unit quaternion), (..., 4)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def qnormalize(q: np.ndarray) -> np.ndarray:
    """Scale to unit norm, (..., 4)."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def qcanon(q: np.ndarray) -> np.ndarray:
    """Pick the representative with w >= 0 of the antipodal pair {q, -q}, (..., 4)."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0.0, -q, q)


def left_matrix(q: np.ndarray) -> np.ndarray:
    """4x4 matrix L(q) with ``q ⊗ p = L(q) p``; (..., 4) -> (..., 4, 4)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([
        np.stack([w, -x, -y, -z], -1),
        np.stack([x, w, -z, y], -1),
        np.stack([y, z, w, -x], -1),
        np.stack([z, -y, x, w], -1),
    ], -2)


def right_matrix(q: np.ndarray) -> np.ndarray:
    """4x4 matrix R(q) with ``p ⊗ q = R(q) p``; (..., 4) -> (..., 4, 4)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (4, 4))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2], out[..., 0, 3] = w, -x, -y, -z
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2], out[..., 1, 3] = x, w, z, -y
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2], out[..., 2, 3] = y, -z, w, x
    out[..., 3, 0], out[..., 3, 1], out[..., 3, 2], out[..., 3, 3] = z, y, -x, w
    return out


def q_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion, (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_q(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix, (..., 3, 3) -> (..., 4).

    Uses the eigenvector of Bar-Itzhack's symmetric 4x4 matrix: exact for orthonormal input and the
    nearest rotation's quaternion for slightly non-orthonormal input, with no branch on the trace.
    """
    R = np.asarray(R, dtype=float)
    m = R
    K = np.empty(R.shape[:-2] + (4, 4))
    K[..., 0, 0] = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    K[..., 0, 1] = K[..., 1, 0] = m[..., 2, 1] - m[..., 1, 2]
    K[..., 0, 2] = K[..., 2, 0] = m[..., 0, 2] - m[..., 2, 0]
    K[..., 0, 3] = K[..., 3, 0] = m[..., 1, 0] - m[..., 0, 1]
    K[..., 1, 1] = m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2]
    K[..., 1, 2] = K[..., 2, 1] = m[..., 0, 1] + m[..., 1, 0]
    K[..., 1, 3] = K[..., 3, 1] = m[..., 0, 2] + m[..., 2, 0]
    K[..., 2, 2] = m[..., 1, 1] - m[..., 0, 0] - m[..., 2, 2]
    K[..., 2, 3] = K[..., 3, 2] = m[..., 1, 2] + m[..., 2, 1]
    K[..., 3, 3] = m[..., 2, 2] - m[..., 0, 0] - m[..., 1, 1]
    _, vecs = np.linalg.eigh(K / 3.0)
    return qcanon(vecs[..., :, -1])


def qrotate(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotate points ``p`` (..., 3) by unit quaternions ``q`` (..., 4): ``q p q*``."""
    q = np.asarray(q, dtype=float)
    p = np.asarray(p, dtype=float)
    w = q[..., :1]
    v = q[..., 1:]
    t = 2.0 * cross3(v, p)
    return p + w * t + cross3(v, t)


def qlog(q: np.ndarray) -> np.ndarray:
    """Half-angle log of a unit quaternion (eq. 1): ``arccos(w) v/|v|``, (..., 4) -> (..., 3).

    |log q| is half the rotation angle. The input is taken as given (no sign flip): callers that
    want the short way round pass ``qcanon(q)``. Near the identity the series
    ``v (1 + |v|^2/6)`` keeps full precision.
    """
    q = np.asarray(q, dtype=float)
    w = np.clip(q[..., 0], -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    theta = np.arctan2(s, w)  # = arccos(w) for unit q, accurate near 0 and pi
    safe = s > 1e-8
    factor = np.where(safe, theta / np.where(safe, s, 1.0), 1.0 + s * s / 6.0)
    # For w < 0 and tiny s the branch above is wrong (theta ~ pi); scale is then pi/s anyway.
    return v * factor[..., None]


def qexp(u: np.ndarray) -> np.ndarray:
    """Half-angle exp (eq. 2): ``(cos|u|, sin|u| u/|u|)``, (..., 3) -> (..., 4)."""
    u = np.asarray(u, dtype=float)
    n = np.linalg.norm(u, axis=-1)
    small = n < 1e-8
    sinc = np.where(small, 1.0 - n * n / 6.0, np.sin(n) / np.where(small, 1.0, n))
    return np.concatenate([np.cos(n)[..., None], u * sinc[..., None]], -1)


def qlog_at(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Log of q2 placed at q1 (eq. 3): ``log(q1* q2)``, with the relative quaternion taken with
    w >= 0 (antipodal handling). Shapes broadcast, (..., 4) -> (..., 3)."""
    return qlog(qcanon(qmul(qconj(q1), q2)))


def qexp_at(q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Exp placed at q1 (eq. 4): ``q1 exp(u)``, (..., 4), (..., 3) -> (..., 4)."""
    return qmul(q1, qexp(u))


def rotvec_to_q(phi: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation vector (full angle, radians): ``exp(phi / 2)``."""
    return qexp(0.5 * np.asarray(phi, dtype=float))


def q_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (full angle, radians, |phi| <= pi) of a unit quaternion."""
    return 2.0 * qlog(qcanon(q))


def q_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in radians, in [0, pi], (..., 4) -> (...)."""
    q = qcanon(q)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), q[..., 0])
