"""Minimal-set motion hypotheses estimated with HEIV, batched (METHOD.md section 4).

The model for an inlier landmark i is ``y_i = R x_i + t`` with x_i = ``Landmarks.curr`` (at t,
covariance Σx_i) and y_i = ``Landmarks.prev`` (at t-1, Σy_i): the motion is ``T_prev_curr``.

HEIV (Matei & Meer) minimises the first-order ML cost

    J(R, t) = Σ_i r_i^T (Σy_i + R Σx_i R^T)^-1 r_i,    r_i = y_i - R x_i - t

through the constraint ``A_i q - s = 0`` that is linear in the data, with q the unit quaternion of
R and s = t ⊗ q. Every kernel here works on a batch of M problems of k landmarks each, shapes
(M, k, ...); a refit on N landmarks is the batch M = 1, k = N.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import SE3
from .geometry import quaternion as Q
from .geometry.covariance import inv3
from .types import Hypotheses, Landmarks

__all__ = ["hypothesis_count", "sample_minimal_sets", "weighted_kabsch", "heiv_batch",
           "heiv_fit", "HeivFit", "generate_hypotheses", "ml_cost", "first_order_cov",
           "degenerate_mask"]

_K = np.array([1.0, -1.0, -1.0, -1.0])


def hypothesis_count(p: float = 0.99, eps: float = 0.5, k: int = 6) -> int:
    """Number of minimal sets needed for at least one outlier-free set with probability p (eq. 19).

    ``n = log(1 - p) / log(1 - (1 - eps)^k)``, rounded up; 293 at p = 0.99, eps = 0.5, k = 6.
    """
    if not (0.0 < p < 1.0):
        raise ValueError(f"p must be in (0, 1), got {p}")
    if not (0.0 <= eps < 1.0):
        raise ValueError(f"eps must be in [0, 1), got {eps}")
    clean = (1.0 - eps) ** k
    if clean >= 1.0:
        return 1
    return int(np.ceil(np.log(1.0 - p) / np.log1p(-clean)))


def sample_minimal_sets(n_landmarks: int, n_sets: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """Draw ``n_sets`` index sets of ``k`` distinct landmarks each, (n_sets, k) int.

    Batched: random keys argpartitioned for small N, else integer draws with duplicate rejection.
    """
    if n_landmarks < k:
        raise ValueError(f"need at least {k} landmarks for {k}-point sets, got {n_landmarks}")
    if n_sets == 0:
        return np.zeros((0, k), dtype=np.int64)
    if n_landmarks <= 8 * k:
        keys = rng.random((n_sets, n_landmarks))
        return np.argpartition(keys, k - 1, axis=1)[:, :k].astype(np.int64)
    out = np.empty((0, k), dtype=np.int64)
    while out.shape[0] < n_sets:
        need = n_sets - out.shape[0]
        draw = rng.integers(0, n_landmarks, size=(int(need * 1.3) + 8, k))
        s = np.sort(draw, axis=1)
        ok = np.all(s[:, 1:] != s[:, :-1], axis=1)
        out = np.concatenate([out, draw[ok]])
    return out[:n_sets]


def degenerate_mask(points: np.ndarray, min_spread_ratio: float = 1e-3,
                    min_separation: float = 1e-6) -> np.ndarray:
    """True for sets whose points are (nearly) collinear or coincident, (M, k, 3) -> (M,) bool.

    Collinear: the second principal spread is below ``min_spread_ratio`` times the first.
    Coincident: two points closer than ``min_separation`` metres.
    """
    c = points - points.mean(axis=1, keepdims=True)
    ev = np.linalg.eigvalsh(np.einsum("mki,mkj->mij", c, c))  # ascending
    collinear = np.sqrt(np.maximum(ev[:, 1], 0.0)) < min_spread_ratio * np.sqrt(np.maximum(ev[:, 2], 1e-300))
    diff = points[:, :, None, :] - points[:, None, :, :]
    d2 = np.einsum("mabi,mabi->mab", diff, diff)
    k = points.shape[1]
    d2[:, np.arange(k), np.arange(k)] = np.inf
    coincident = d2.min(axis=(1, 2)) < min_separation ** 2
    return collinear | coincident


def weighted_kabsch(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares rotation and translation with ``y ≈ R x + t`` (Kabsch/Umeyama).

    x, y : (M, k, 3); w : (M, k) non-negative scalar weights. Returns R (M, 3, 3), t (M, 3).
    """
    ws = w / w.sum(axis=1, keepdims=True)
    xm = np.einsum("mk,mki->mi", ws, x)
    ym = np.einsum("mk,mki->mi", ws, y)
    xc = x - xm[:, None]
    yc = y - ym[:, None]
    H = np.einsum("mk,mki,mkj->mij", ws, xc, yc)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = ym - np.einsum("mij,mj->mi", R, xm)
    return R, t


def _rot_cov(R: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``R c_i R^T`` for R (M, 3, 3) and c (M, k, 3, 3), as two flat matrix products."""
    M, k = c.shape[:2]
    Rc = R @ np.swapaxes(c, 1, 2).reshape(M, 3, 3 * k)  # (M, 3, k*3): columns [R c_1 | R c_2 ...]
    Rc = np.swapaxes(Rc.reshape(M, 3, k, 3), 1, 2)  # (M, k, 3, 3) = R c_i
    return (Rc.reshape(M, 3 * k, 3) @ np.swapaxes(R, -1, -2)).reshape(M, k, 3, 3)


def _residual_info(R: np.ndarray, x, y, cx, cy):
    """Σ_i = Σy_i + R Σx_i R^T and its inverse, (M, k, 3, 3)."""
    S = cy + _rot_cov(R, cx)
    return S, inv3(S)


def _translation_given_R(R, x, y, Winv):
    """ML translation for fixed R: (Σ W_i)^-1 Σ W_i (y_i - R x_i), (M, 3)."""
    M, k = x.shape[:2]
    r = y - x @ np.swapaxes(R, -1, -2)
    Wsum = Winv.sum(axis=1)
    # Σ_i W_i r_i as one (3 x 3k) @ (3k,) product (W_i symmetric, so [W_1 | W_2 ...] is the
    # transpose of W stacked by rows)
    b = (np.swapaxes(Winv.reshape(M, 3 * k, 3), -1, -2) @ r.reshape(M, 3 * k, 1))[..., 0]
    return np.einsum("mij,mj->mi", inv3(Wsum), b)


def ml_cost(R: np.ndarray, t: np.ndarray, x, y, cx, cy) -> np.ndarray:
    """The ML cost J(R, t) of METHOD.md section 4 for each problem of the batch, (M,)."""
    _, Winv = _residual_info(R, x, y, cx, cy)
    r = y - np.einsum("mij,mkj->mki", R, x) - t[:, None]
    return np.einsum("mki,mkij,mkj->m", r, Winv, r)


def _information(Sk: np.ndarray, Winv: np.ndarray) -> np.ndarray:
    """``Σ_i J_i^T W_i J_i`` for ``J_i = [-I, Sk_i]`` (translation first), (M, 6, 6).

    With Sk_i = [R x_i]_x this is the information of (t, R) under ``R <- Exp(δφ) R``,
    ``t <- t + δt``: ``[[Σ W, -Σ W S], [-Σ S^T W, Σ S^T W S]]``.
    """
    M, k = Sk.shape[:2]
    WS = Winv @ Sk
    info = np.empty(Sk.shape[:1] + (6, 6))
    info[:, :3, :3] = Winv.sum(axis=1)
    info[:, :3, 3:] = -WS.sum(axis=1)
    info[:, 3:, :3] = np.swapaxes(info[:, :3, 3:], -1, -2)
    # Σ_i S_i^T (W_i S_i) as one (3 x 3k) @ (3k x 3) product per problem
    info[:, 3:, 3:] = np.swapaxes(Sk.reshape(M, 3 * k, 3), -1, -2) @ WS.reshape(M, 3 * k, 3)
    return info


def first_order_cov(R: np.ndarray, x, Winv) -> np.ndarray:
    """First-order covariance of (t, R), convention ``"rotvec_left"``, (M, 6, 6).

    ``Σ = (Σ_i J_i^T W_i J_i)^-1`` with ``J_i = [-I, [R x_i]_x]`` (translation first), the
    residual's derivative under ``R <- Exp(δφ) R``, ``t <- t + δt`` (METHOD.md section 4).
    """
    return np.linalg.inv(_information(Q.skew(np.einsum("mij,mkj->mki", R, x)), Winv))


@dataclass(frozen=True)
class HeivBatch:
    """Result of :func:`heiv_batch`: M estimates of T_prev_curr.

    motions : SE3 (M,); covs : (M, 6, 6) rotvec_left; cost : (M,) J at the estimate;
    iterations : int (batch iterations run); converged : (M,) bool.
    """

    motions: SE3
    covs: np.ndarray
    cost: np.ndarray
    iterations: int
    converged: np.ndarray


def gauss_newton_steps(R: np.ndarray, x, y, cx, cy, steps: int = 1) -> np.ndarray:
    """Gauss-Newton steps on J(R, t) with full covariances, (M, 3, 3) -> (M, 3, 3).

    Linearised about R with ``R <- Exp(δφ) R``: ``r_i ≈ r_i(R, t) + [R x_i]_x δφ - δt``; the
    6x6 normal equations of all problems are solved at once. Used to turn the scalar-weighted
    Kabsch start into a start inside HEIV's basin: scalar weights cannot express the strongly
    anisotropic stereo depth noise, and from the Kabsch rotation alone about one clean 6-point set
    in ten drifts to a wrong fixed point.
    """
    M, k = x.shape[:2]
    for _ in range(steps):
        _, Sinv = _residual_info(R, x, y, cx, cy)
        t = _translation_given_R(R, x, y, Sinv)
        Rx = x @ np.swapaxes(R, -1, -2)
        r = y - Rx - t[:, None]
        Sk = Q.skew(Rx)
        info = _information(Sk, Sinv)
        Wr = np.einsum("mkij,mkj->mki", Sinv, r)
        SkWr = (np.swapaxes(Sk.reshape(M, 3 * k, 3), -1, -2) @ Wr.reshape(M, 3 * k, 1))[..., 0]
        g = np.concatenate([-Wr.sum(axis=1), SkWr], -1)
        # J^T W r with J = [-I, [Rx]_x]; step δ = -(J^T W J)^-1 J^T W r
        delta = -np.linalg.solve(info, g[..., None])[..., 0]
        R = Q.q_to_matrix(Q.rotvec_to_q(delta[:, 3:])) @ R
    return R


def _heiv_step(q, x, y, cx, cy, A_row):
    """One HEIV/FNS update of the rotation for a batch; returns the new q (M, 4), sign-aligned,
    and the ML cost J (M,) at the current q. ``A_row`` (M, 4, 4k) holds the A_i side by side
    (``A_row[:, :, 4i:4i+4] = A_i``), so that B^T A_i for all i is one (3 x 4) @ (4 x 4k) product.

    Products over the k landmarks are written as one flat matrix product per problem wherever
    the factor is shared (B, q, or Σ Σ_i^-1 F_i through Σ_i^-1's symmetry): numpy's stacked
    3x3 products cost 2-5x more per landmark than one (3 x 3k) product.
    """
    M, k = x.shape[:2]
    R = Q.q_to_matrix(q)
    _, Sinv = _residual_info(R, x, y, cx, cy)  # Σ_i^-1 (M, k, 3, 3), exactly symmetric
    B = Q.right_matrix(q)[..., :, 1:]  # (M, 4, 3): pure vector -> (v ⊗ q)
    Bt = np.swapaxes(B, -1, -2)  # (M, 3, 4)
    F = np.ascontiguousarray((Bt @ A_row).reshape(M, 3, k, 4).transpose(0, 2, 1, 3))  # B^T A_i
    Ssum_inv = inv3(Sinv.sum(axis=1))  # (Σ Σ_i^-1)^-1
    SinvT = np.swapaxes(Sinv.reshape(M, 3 * k, 3), -1, -2)  # (M, 3, 3k): [Σ_1^-1 | Σ_2^-1 ...]
    Fbar = Ssum_inv @ (SinvT @ F.reshape(M, 3 * k, 4))  # B^T Ā = (Σ Σ_i^-1)^-1 Σ Σ_i^-1 F_i
    G = F - Fbar[:, None]  # B^T Ã_i  (M, k, 3, 4)
    SG = Sinv @ G
    # Σ_i G_i^T (Σ_i^-1 G_i) as one (4 x 3k) @ (3k x 4) product per problem
    S = np.swapaxes(G.reshape(M, 3 * k, 4), -1, -2) @ SG.reshape(M, 3 * k, 4)  # Σ Ã^T W Ã
    r = (G.reshape(M, 3 * k, 4) @ q[:, :, None]).reshape(M, k, 3)  # B^T Ã_i q = r_i, the
    #                                                                 residual at the ML t
    zeta = np.einsum("mkij,mkj->mki", Sinv, r)  # Σ_i^-1 r_i  (M, k, 3)
    cost = np.einsum("mki,mki->m", r, zeta)  # J at the current q
    eta = zeta @ Bt  # η_i = W_i Ã_i q = B ζ_i  (M, k, 4)
    ew = eta[..., 0]
    ev = eta[..., 1:]
    sk = Q.skew(ev)
    eye = np.eye(3)
    Mx = np.empty(eta.shape[:-1] + (3, 4))
    My = np.empty_like(Mx)
    Mx[..., 0] = -ev  # M_x(η) = -P^T R(η) K = [-η_v | η_w I - [η_v]_x]
    Mx[..., 1:] = ew[..., None, None] * eye - sk
    My[..., 0] = ev  # M_y(η) = P^T L(η) K = [η_v | -η_w I - [η_v]_x]
    My[..., 1:] = -ew[..., None, None] * eye - sk
    MxT = np.swapaxes(Mx.reshape(M, 3 * k, 4), -1, -2)
    MyT = np.swapaxes(My.reshape(M, 3 * k, 4), -1, -2)
    C = MxT @ (cx @ Mx).reshape(M, 3 * k, 4) + MyT @ (cy @ My).reshape(M, 3 * k, 4)
    X = S - C
    # The eigenvector of X with eigenvalue nearest 0, by one step of inverse iteration from the
    # current q (7x cheaper than a batched eigh; at the fixed point X q = 0 it returns q exactly).
    # The tiny shift keeps X + δI invertible for noise-free data, where X q = 0 holds exactly.
    shift = 1e-13 * np.abs(X).sum(axis=(1, 2)) + 1e-300
    qn = np.linalg.solve(X + shift[:, None, None] * np.eye(4), q[..., None])[..., 0]
    qn = qn * np.where(np.einsum("mi,mi->m", qn, q) < 0, -1.0, 1.0)[:, None]
    return qn / np.linalg.norm(qn, axis=1, keepdims=True), cost


def heiv_batch(x: np.ndarray, y: np.ndarray, cx: np.ndarray, cy: np.ndarray,
               q0: np.ndarray | None = None, max_iter: int = 30, tol: float = 1e-9,
               gn_steps: int | None = None, abandon_cost: float | None = None,
               abandon_after: int = 2) -> HeivBatch:
    """HEIV rigid-motion estimates for a batch of landmark sets (METHOD.md section 4).

    Parameters
    ----------
    x : array, shape (M, k, 3)   landmarks at t (``curr``), metres, k >= 3
    y : array, shape (M, k, 3)   the same landmarks at t-1 (``prev``)
    cx, cy : array, shape (M, k, 3, 3)   their covariances, m^2
    q0 : array, shape (M, 4), optional   start rotation; default a weighted Kabsch fit
    gn_steps : full-covariance Gauss-Newton steps applied to the start (see
        :func:`gauss_newton_steps`); default 2 from the Kabsch start, 0 from a given ``q0`` (a
        refit's start, already inside HEIV's basin: there a GN step costs 0.75 of an HEIV step
        and saves less than one, so on KITTI 06 the refits ran 922 HEIV steps without them
        against 863 HEIV + 450 GN steps with them; its `--fast` poses moved by 1e-8)
    max_iter, tol : iteration cap and stop tolerance on the quaternion update (per problem:
        converged problems leave the active set, so the cost follows the slow ones only)
    abandon_cost, abandon_after : after ``abandon_after`` iterations, stop iterating problems
        whose cost J still exceeds ``abandon_cost`` (None: never). A minimal set with an outlier
        has J in the thousands where an outlier-free one has J ~ χ²(3k - 6); such sets wander
        slowly between far-apart minima and their exact fixed point serves no one. They keep
        their current estimate and ``converged = False``.

    Notes
    -----
    Each iteration: W_i from the current q (``W_i = B Σ_i^-1 B^T``, B = R(q) P the right
    multiplication by q restricted to pure quaternions, since ``C_i = B Σ_i B^T`` has rank 3 and
    ``Σ_i = Σy_i + R Σx_i R^T``); centroid ``Ā = (Σ W_i)^+ Σ W_i A_i``; scatter
    ``S = Σ Ã_i^T W_i Ã_i``; weight-derivative matrix
    ``C = Σ M_x(η_i)^T Σx_i M_x(η_i) + M_y(η_i)^T Σy_i M_y(η_i)`` with η_i = W_i Ã_i q,
    ``M_x(η) = -P^T R(η) K`` and ``M_y(η) = P^T L(η) K`` (K: conjugation); q is the eigenvector
    of ``S - C`` with eigenvalue nearest 0 (the FNS form: the same fixed point as the generalised
    eigenproblem S v = λ C v at λ = 1, and well posed for noise-free data, where C = 0). All
    products are carried out in the 3-d range of B, so the work is 3x3 and 3x4 blocks.
    """
    M, k = x.shape[:2]
    if q0 is None:
        w = 1.0 / (np.trace(cx, axis1=-2, axis2=-1) + np.trace(cy, axis1=-2, axis2=-1))
        R0, _ = weighted_kabsch(x, y, w)
        gn_steps = 2 if gn_steps is None else gn_steps
    else:
        R0 = Q.q_to_matrix(np.asarray(q0, dtype=float))
        gn_steps = 0 if gn_steps is None else gn_steps
    q = Q.matrix_to_q(gauss_newton_steps(R0, x, y, cx, cy, steps=gn_steps))
    # A_i = [[0, (x-y)^T], [y-x, [y+x]_x]]  (M, k, 4, 4)
    A = np.zeros((M, k, 4, 4))
    A[..., 0, 1:] = x - y
    A[..., 1:, 0] = y - x
    A[..., 1:, 1:] = Q.skew(x + y)
    A_row = np.ascontiguousarray(A.transpose(0, 2, 1, 3)).reshape(M, 4, 4 * k)  # [A_1 | A_2 ...]
    active = np.arange(M)
    converged = np.zeros(M, dtype=bool)
    it = 0
    for it in range(1, max_iter + 1):
        qa = q[active]
        qn, cost = _heiv_step(qa, x[active], y[active], cx[active], cy[active],
                                A_row[active])
        q[active] = qn
        done = np.linalg.norm(qn - qa, axis=1) < tol
        converged[active[done]] = True
        keep = ~done
        if abandon_cost is not None and it >= abandon_after:
            keep &= cost <= abandon_cost
        active = active[keep]
        if active.size == 0:
            break
    q = Q.qcanon(q)
    R = Q.q_to_matrix(q)
    _, Sinv = _residual_info(R, x, y, cx, cy)
    t = _translation_given_R(R, x, y, Sinv)
    r = y - np.einsum("mij,mkj->mki", R, x) - t[:, None]
    cost = np.einsum("mki,mkij,mkj->m", r, Sinv, r)
    covs = first_order_cov(R, x, Sinv)
    return HeivBatch(SE3(q, t), covs, cost, it, converged)


@dataclass(frozen=True)
class HeivFit:
    """A HEIV fit of one motion T_prev_curr on N landmarks.

    motion : SE3 (); cov : (6, 6) rotvec_left; cost : J at the estimate (≈ χ²(3N-6));
    iterations : int; converged : bool; n : number of landmarks used.
    """

    motion: SE3
    cov: np.ndarray
    cost: float
    iterations: int
    converged: bool
    n: int


def heiv_fit(lms: Landmarks, start: SE3 | None = None, max_iter: int = 100,
             tol: float = 1e-12) -> HeivFit:
    """HEIV on all landmarks of ``lms`` (N >= 3), e.g. a refit on the inliers of a selector."""
    n = len(lms)
    if n < 3:
        raise ValueError(f"heiv_fit needs at least 3 landmarks, got {n}")
    q0 = None if start is None else start.quat_wxyz[None]
    res = heiv_batch(lms.curr[None], lms.prev[None], lms.cov_curr[None], lms.cov_prev[None],
                     q0=q0, max_iter=max_iter, tol=tol)
    return HeivFit(res.motions[0], res.covs[0], float(res.cost[0]), res.iterations,
                   bool(res.converged[0]), n)


def draw_minimal_sets(lms: Landmarks, n: int, rng: np.random.Generator, k: int = 6) -> np.ndarray:
    """``n`` non-degenerate minimal sets of ``k`` landmark indices, (n, k) int (fewer only when
    the landmarks cannot supply them). Degenerate sets (collinear or coincident points, see
    :func:`degenerate_mask`) are replaced by fresh draws from ``rng``."""
    N = len(lms)
    if N < k:
        raise ValueError(f"need at least {k} landmarks to draw {k}-point hypotheses, got {N}")
    keep_idx = np.zeros((0, k), dtype=np.int64)
    for _ in range(5):
        need = n - keep_idx.shape[0]
        if need <= 0:
            break
        idx = sample_minimal_sets(N, int(need * 1.05) + 2, k, rng)
        ok = ~degenerate_mask(lms.curr[idx]) & ~degenerate_mask(lms.prev[idx])
        keep_idx = np.concatenate([keep_idx, idx[ok]])
    return keep_idx[:n]


def fit_hypotheses(lms: Landmarks, idx: np.ndarray, max_iter: int = 12, tol: float = 1e-6,
                   abandon_cost: float = 100.0) -> Hypotheses:
    """HEIV on every minimal set of ``idx`` (M, k), batched; non-finite fits are dropped. Each
    set's fit is independent of the others in the batch (a prefix of ``idx`` gives exactly the
    first hypotheses of the whole)."""
    res = heiv_batch(lms.curr[idx], lms.prev[idx], lms.cov_curr[idx], lms.cov_prev[idx],
                     max_iter=max_iter, tol=tol, abandon_cost=abandon_cost)
    finite = (np.isfinite(res.motions.trans).all(axis=1)
              & np.isfinite(res.motions.quat_wxyz).all(axis=1)
              & np.isfinite(res.covs).all(axis=(1, 2)))
    return Hypotheses(res.motions[finite], idx[finite], res.covs[finite], res.cost[finite])


def generate_hypotheses(lms: Landmarks, n: int, rng: np.random.Generator, k: int = 6,
                        max_iter: int = 12, tol: float = 1e-6,
                        abandon_cost: float = 100.0) -> Hypotheses:
    """Draw ``n`` minimal sets of ``k`` landmarks and estimate each with HEIV (batched):
    :func:`draw_minimal_sets` then :func:`fit_hypotheses`.

    Degenerate sets are replaced by fresh draws and non-finite fits dropped; fewer than ``n``
    hypotheses come back only when the landmarks cannot supply them (too few or all degenerate).
    HEIV runs to a quaternion step below ``tol`` (1e-6: far below the spread of 6-point
    hypotheses, about 1e-3) or ``max_iter`` iterations after two Gauss-Newton start steps; sets
    whose cost J is still above ``abandon_cost`` after 2 iterations stop iterating there (see
    :func:`heiv_batch`): J ~ χ²(12) for a clean 6-point set (99.9 % below 33), so 100 abandons
    only sets with an outlier among them, whose J runs from hundreds to tens of thousands.
    """
    return fit_hypotheses(lms, draw_minimal_sets(lms, n, rng, k), max_iter, tol, abandon_cost)
