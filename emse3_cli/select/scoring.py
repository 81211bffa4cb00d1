"""Per-landmark consistency of motions, batched over (M motions, N landmarks) (METHOD.md 4, 5)."""
from __future__ import annotations

import numpy as np

from ..geometry import SE3
from ..geometry.covariance import inv3
from ..hypotheses import _rot_cov
from ..types import Landmarks

__all__ = ["bhattacharyya", "bhattacharyya_reference", "mahalanobis2"]


def _det3(a: np.ndarray) -> np.ndarray:
    return (a[..., 0, 0] * (a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
            - a[..., 0, 1] * (a[..., 1, 0] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 0])
            + a[..., 0, 2] * (a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]))


def _moved(motions: SE3, lms: Landmarks):
    """R x_i + t and R Σx_i R^T for every motion and landmark: (M, N, 3), (M, N, 3, 3)."""
    R = motions.rotation.reshape(-1, 3, 3)
    M = R.shape[0]
    N = len(lms)
    mu = np.einsum("mij,nj->mni", R, lms.curr) + motions.trans.reshape(M, 1, 3)
    cx = np.broadcast_to(lms.cov_curr, (M, N, 3, 3))
    return mu, _rot_cov(R, cx)


def bhattacharyya(motions: SE3, lms: Landmarks) -> np.ndarray:
    """Bhattacharyya distance (eq. 20) between N(R x_i + t, R Σx_i R^T) and N(y_i, Σy_i).

    ``D = 1/4 Δ^T (Σ1 + Σ2)^-1 Δ + 1/2 ln(|Σ1 + Σ2| / (8 sqrt(|Σ1| |Σ2|)))``, with |Σ1| = |Σx|.
    motions : SE3 (M,) ; returns (M, N).
    """
    mu, c1 = _moved(motions, lms)
    S = c1 + lms.cov_prev
    d = mu - lms.prev
    quad = np.einsum("mni,mnij,mnj->mn", d, inv3(S), d)
    log_norm = np.log(_det3(S)) - np.log(8.0) - 0.5 * (np.log(_det3(lms.cov_curr))
                                                       + np.log(_det3(lms.cov_prev)))
    return 0.25 * quad + 0.5 * log_norm


def bhattacharyya_reference(mu1, S1, mu2, S2) -> float:
    """The textbook formula for two Gaussians, directly: 1/8 Δ^T Σ̄^-1 Δ + 1/2 ln(|Σ̄|/sqrt(|Σ1||Σ2|))."""
    Sb = 0.5 * (S1 + S2)
    d = mu1 - mu2
    return float(d @ np.linalg.solve(Sb, d) / 8.0
                 + 0.5 * np.log(np.linalg.det(Sb) / np.sqrt(np.linalg.det(S1) * np.linalg.det(S2))))


def mahalanobis2(motion: SE3, lms: Landmarks) -> np.ndarray:
    """Squared Mahalanobis residual r_i^T (Σy_i + R Σx_i R^T)^-1 r_i for one motion, (N,)."""
    mu, c1 = _moved(motion, lms)
    S = c1[0] + lms.cov_prev
    r = lms.prev - mu[0]
    return np.einsum("ni,nij,nj->n", r, inv3(S), r)
