"""An immutable, batched rigid motion type and the tangent maps of METHOD.md section 2.

A motion ``M = (v, q)`` maps a point p of frame b into frame a: ``p_a = R(q) p_b + v``
(``T_a_b``). ``SE3`` holds ``quat_wxyz`` (..., 4) and ``trans`` (..., 3) and is batched over the
leading axes; ``T_a_b @ T_b_c`` composes and ``T_a_b @ points`` (..., N, 3) applies.

The tangent chart of the paper (eq. 5, 6) maps only the rotation: ``log_M1(M2) = (v2, log(q1* q2))``
with the half-angle quaternion log. A 6-vector is (translation, rotation).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quaternion as Q

__all__ = ["SE3", "log_at", "exp_at", "weighted_mean"]


@dataclass(frozen=True, eq=False)
class SE3:
    """Rigid motion(s) ``T_a_b``.

    Attributes
    ----------
    quat_wxyz : array, shape (..., 4)
        Unit quaternion of the rotation R_a_b, (w, x, y, z), w >= 0.
    trans : array, shape (..., 3)
        Translation t_a_b in metres: the origin of b expressed in a.
    """

    quat_wxyz: np.ndarray
    trans: np.ndarray

    def __post_init__(self) -> None:
        q = np.asarray(self.quat_wxyz, dtype=float)
        t = np.asarray(self.trans, dtype=float)
        if q.shape[-1:] != (4,) or t.shape[-1:] != (3,):
            raise ValueError(f"SE3 needs quat (...,4) and trans (...,3), got {q.shape}, {t.shape}")
        if q.shape[:-1] != t.shape[:-1]:
            raise ValueError(f"SE3 batch shapes differ: quat {q.shape}, trans {t.shape}")
        q = Q.qcanon(q)
        q.setflags(write=False)
        t = np.array(t, dtype=float)  # own copy: never freeze the caller's array
        t.setflags(write=False)
        object.__setattr__(self, "quat_wxyz", q)
        object.__setattr__(self, "trans", t)

    # construction -----------------------------------------------------------------------------
    @staticmethod
    def identity(shape: tuple[int, ...] = ()) -> "SE3":
        q = np.zeros(shape + (4,))
        q[..., 0] = 1.0
        return SE3(q, np.zeros(shape + (3,)))

    @staticmethod
    def from_matrix(T: np.ndarray) -> "SE3":
        """From homogeneous matrices (..., 4, 4) or (..., 3, 4)."""
        T = np.asarray(T, dtype=float)
        if T.shape[-2:] not in ((4, 4), (3, 4)):
            raise ValueError(f"expected (...,4,4) or (...,3,4) matrices, got {T.shape}")
        return SE3(Q.matrix_to_q(T[..., :3, :3]), T[..., :3, 3])

    @staticmethod
    def from_rt(R: np.ndarray, t: np.ndarray) -> "SE3":
        return SE3(Q.matrix_to_q(R), t)

    @staticmethod
    def from_rotvec(phi: np.ndarray, t: np.ndarray) -> "SE3":
        """From a rotation vector (full angle, radians) and a translation."""
        return SE3(Q.rotvec_to_q(phi), t)

    @staticmethod
    def stack(motions: "list[SE3]") -> "SE3":
        return SE3(np.stack([m.quat_wxyz for m in motions]), np.stack([m.trans for m in motions]))

    # views ------------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, ...]:
        return self.quat_wxyz.shape[:-1]

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, idx) -> "SE3":
        return SE3(self.quat_wxyz[idx], self.trans[idx])

    @property
    def rotation(self) -> np.ndarray:
        """R, (..., 3, 3)."""
        return Q.q_to_matrix(self.quat_wxyz)

    def matrix(self) -> np.ndarray:
        """Homogeneous matrices, (..., 4, 4)."""
        T = np.zeros(self.shape + (4, 4))
        T[..., :3, :3] = self.rotation
        T[..., :3, 3] = self.trans
        T[..., 3, 3] = 1.0
        return T

    def rotvec(self) -> np.ndarray:
        """Rotation vectors (full angle, radians), (..., 3)."""
        return Q.q_to_rotvec(self.quat_wxyz)

    def angle(self) -> np.ndarray:
        """Rotation angles in radians, (...)."""
        return Q.q_angle(self.quat_wxyz)

    # group operations -------------------------------------------------------------------------
    def inverse(self) -> "SE3":
        qi = Q.qconj(self.quat_wxyz)
        return SE3(qi, -Q.qrotate(qi, self.trans))

    def compose(self, other: "SE3") -> "SE3":
        """``self @ other``: T_a_b @ T_b_c = T_a_c (broadcast over batch axes)."""
        return SE3(Q.qmul(self.quat_wxyz, other.quat_wxyz),
                   Q.qrotate(self.quat_wxyz, other.trans) + self.trans)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points of frame b into frame a.

        points : array, shape (..., N, 3) or (3,); batch axes of the motion broadcast against the
        leading axes of ``points`` (a motion of shape S applies to points of shape S + (N, 3)).
        """
        p = np.asarray(points, dtype=float)
        if p.ndim == 1:
            return Q.qrotate(self.quat_wxyz, p) + self.trans
        return Q.qrotate(self.quat_wxyz[..., None, :], p) + self.trans[..., None, :]

    def __matmul__(self, other):
        if isinstance(other, SE3):
            return self.compose(other)
        return self.apply(other)

    def __repr__(self) -> str:
        if self.shape == ():
            return (f"SE3(quat_wxyz={np.array2string(self.quat_wxyz, precision=6)}, "
                    f"trans={np.array2string(self.trans, precision=6)})")
        return f"SE3(batch shape={self.shape})"


def log_at(M1: SE3, M2: SE3) -> np.ndarray:
    """Tangent vector of M2 at M1 (eq. 5): ``(v2, log(q1* q2))``, broadcast, returns (..., 6).

    Only the rotation is mapped (half-angle chart, antipodal sign fixed so the relative
    quaternion has w >= 0); the translation stays in R^3.
    """
    return np.concatenate([np.broadcast_to(M2.trans, np.broadcast_shapes(M1.trans.shape,
                                                                         M2.trans.shape)),
                           Q.qlog_at(M1.quat_wxyz, M2.quat_wxyz)], -1)


def exp_at(M1: SE3, m: np.ndarray) -> SE3:
    """Inverse of :func:`log_at` (eq. 6): ``(m[:3], q1 exp(m[3:]))``."""
    m = np.asarray(m, dtype=float)
    return SE3(Q.qexp_at(M1.quat_wxyz, m[..., 3:]), m[..., :3])


def weighted_mean(motions: SE3, weights: np.ndarray, start: SE3 | None = None,
                  tol: float = 1e-12, max_iter: int = 50) -> tuple[SE3, int]:
    """Iterated weighted mean of motions (eq. 7, 8).

    ``M_j = exp_{M_{j-1}}(sum_i w_i log_{M_{j-1}}(M_i) / sum_i w_i)``, from ``start`` (default: the
    motion of largest weight) until the rotation update is below ``tol`` (half-angle radians).

    Parameters
    ----------
    motions : SE3, shape (n,)
    weights : array, shape (n,), non-negative, not all zero.

    Returns
    -------
    (mean, iterations) : (SE3 of shape (), int)
    """
    w = np.asarray(weights, dtype=float)
    wsum = w.sum()
    if not wsum > 0:
        raise ValueError("weighted_mean needs a positive total weight")
    w = w / wsum
    M = motions[int(np.argmax(w))] if start is None else start
    trans = w @ motions.trans
    it = 0
    for it in range(1, max_iter + 1):
        u = Q.qlog_at(M.quat_wxyz, motions.quat_wxyz)
        du = w @ u
        M = SE3(Q.qexp_at(M.quat_wxyz, du), trans)
        if np.linalg.norm(du) < tol:
            break
    return M, it
