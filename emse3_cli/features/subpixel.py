"""Sub-pixel disparity along the rectified row: ZNCC search, parabola, Gauss-Newton [ours].

x_r is re-estimated by zero-mean normalised cross-correlation (ZNCC)
of a (2h+1)^2 left patch around (x_l, y_l) against right patches on the same rectified row y_l:
integer shifts around the keypoint's x_r, a 1-D parabola through the cost 1 - ZNCC at the best
shift and its neighbours, then a few 1-D Gauss-Newton (Lucas-Kanade) steps on the normalised
patches (:func:`refine_disparity`). All patches of all features are sampled in one bilinear
``cv2.remap`` call per image and step; no Python loop over features. Shared by every feature kind.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["refine_disparity"]


def _patches(image: np.ndarray, x: np.ndarray, y: np.ndarray, h: int) -> np.ndarray:
    """Bilinear (2h+1)^2 patches centred at (x, y) (any equal leading shape) -> (..., P, P)."""
    u = np.arange(-h, h + 1, dtype=np.float32)
    shape = x.shape
    mx = (x.reshape(-1, 1, 1).astype(np.float32) + u[None, None, :])
    my = (y.reshape(-1, 1, 1).astype(np.float32) + u[None, :, None])
    mx, my = np.broadcast_arrays(mx, my)
    p = 2 * h + 1
    # remap is pointwise: lay all samples out as one (rows, 1024) map (cv2 needs rows < 32767)
    total = mx.size
    cols = 1024
    rows = -(-total // cols)
    fx = np.zeros(rows * cols, np.float32)
    fy = np.zeros(rows * cols, np.float32)
    fx[:total] = mx.reshape(-1)
    fy[:total] = my.reshape(-1)
    out = cv2.remap(image, fx.reshape(rows, cols), fy.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE).reshape(-1)[:total]
    return out.reshape(*shape, p, p)


def _normalised(p: np.ndarray) -> np.ndarray:
    """Zero-mean, unit-norm patches (..., P, P) (flat patches stay ~0)."""
    p = p - p.mean(axis=(-1, -2), keepdims=True)
    return p / np.maximum(np.sqrt((p * p).sum(axis=(-1, -2), keepdims=True)), 1e-6)


def _zncc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """ZNCC of patches a (N, 1, P, P) and b (N, S, P, P) -> (N, S), -1 for flat patches."""
    a = a - a.mean(axis=(-1, -2), keepdims=True)
    b = b - b.mean(axis=(-1, -2), keepdims=True)
    num = (a * b).sum(axis=(-1, -2))
    den = np.sqrt((a * a).sum(axis=(-1, -2)) * (b * b).sum(axis=(-1, -2)))
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), -1.0)


def refine_disparity(left: np.ndarray, right: np.ndarray, obs: np.ndarray, patch_radius: int,
                     search: int, iterations: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel x_r along the rectified row: ZNCC search + parabola, then Gauss-Newton [ours].

    1. Integer shifts -S..S around the starting x_r; the cost 1 - ZNCC gets a 1-D parabola
       through the best shift and its two neighbours (needs an interior minimum).
    2. ``iterations`` Gauss-Newton (1-D Lucas-Kanade) steps on the zero-mean, unit-norm patches:
       ``δ = Σ g (a - b) / Σ g^2`` with a the left patch, b the right patch at x_r and g its
       x-derivative (difference of the normalised patches at x_r ± 0.5). This removes the
       parabola's model error (about 0.03 px median, 0.3 px worst on random texture, against
       0.01 / 0.08 px after three steps; see tests).

    Parameters
    ----------
    left, right : array of float32, shape (H, W)   rectified grey images
    obs : array, shape (N, 4)   (x_l, y_l, x_r, y_r) px; x_r is the starting estimate
    patch_radius : int   h, px: patches are (2h+1)^2, sampled bilinearly on the row y_l
    search : int         S, px: integer shifts of step 1
    iterations : int     Gauss-Newton steps (0 = parabola only)

    Returns
    -------
    x_r : array, shape (N,)     refined right x, px
    zncc : array, shape (N,)    correlation at the final x_r, in [-1, 1]
    ok : array of bool, (N,)    interior minimum in step 1 and Gauss-Newton moved < 1 px
    """
    obs = np.asarray(obs, dtype=np.float64)
    n = len(obs)
    if n == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
    xl, yl, xr = obs[:, 0], obs[:, 1], obs[:, 2].copy()
    pl = _patches(left, xl, yl, patch_radius)[:, None]            # (N, 1, P, P)
    sh = np.arange(-search, search + 1, dtype=np.float64)
    xs = xr[:, None] + sh[None, :]
    pr = _patches(right, xs, np.broadcast_to(yl[:, None], xs.shape), patch_radius)
    cost = 1.0 - _zncc(pl, pr)                                    # (N, 2S+1)
    k = np.argmin(cost, axis=1)
    ok = (k > 0) & (k < 2 * search)
    kc = np.clip(k, 1, 2 * search - 1)
    rows = np.arange(n)
    cm, c0, cp = cost[rows, kc - 1], cost[rows, kc], cost[rows, kc + 1]
    den = cm - 2.0 * c0 + cp
    delta = np.where(den > 1e-12, 0.5 * (cm - cp) / np.where(den > 1e-12, den, 1.0), 0.0)
    xr = xr + np.where(ok, sh[kc] + np.clip(delta, -0.5, 0.5), sh[k])
    an = _normalised(pl[:, 0])
    x_gn = xr.copy()
    half = np.array([-0.5, 0.0, 0.5])
    for _ in range(iterations):
        xs = x_gn[:, None] + half[None, :]
        b = _normalised(_patches(right, xs, np.broadcast_to(yl[:, None], xs.shape),
                                 patch_radius))                   # (N, 3, P, P)
        g = b[:, 2] - b[:, 0]
        step = ((an - b[:, 1]) * g).sum(axis=(1, 2)) / np.maximum((g * g).sum(axis=(1, 2)), 1e-9)
        x_gn = x_gn + np.clip(step, -0.5, 0.5)
    ok &= np.abs(x_gn - xr) < 1.0
    xr = np.where(ok, x_gn, xr)
    z = _zncc(pl, _patches(right, xr, yl, patch_radius)[:, None])[:, 0]
    return xr, z, ok

