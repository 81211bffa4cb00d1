"""Eq. 18: the gradient Grammian (structure tensor) and the image-feature covariance Σ = c s G^-1.

Covariance (eq. 18) [ours normalisation]: Σ_i = c s_i G_i^-1, s_i the keypoint size (diameter in
px, OpenCV ``KeyPoint.size``), G_i the gradient Grammian sum_w ∇I ∇I^T over a
(2r+1)^2 window (Sobel 3x3 gradients in intensity levels per px). The constant is
c = σ0^2 g_ref / s_ref with σ0 = ``feature_sigma_px``, s_ref the median size and g_ref the median
of tr(G_i)/2 (the mean eigenvalue, the "strength") over all stereo-matched features of the frame,
left and right pooled; so a feature of median size whose G is isotropic with median strength gets
Σ = σ0^2 I. Eigenvalues of G are clamped from below at ``grammian_min_eig_ratio`` g_ref.
Shared by every feature kind.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["structure_tensor", "sample_grammian", "grammian_at", "grammian_covariance",
           "clamped_inv2"]


def structure_tensor(image: np.ndarray, radius: int) -> np.ndarray:
    """Per-pixel gradient Grammian summed over a (2r+1)^2 box (eq. 18).

    Parameters
    ----------
    image : array, shape (H, W)   grey image (any real dtype), intensity levels
    radius : int                  box radius r in px

    Returns
    -------
    array of float32, shape (3, H, W)
        (Gxx, Gxy, Gyy) = sum_w (Ix^2, Ix Iy, Iy^2), in (intensity levels / px)^2, with Ix, Iy
        the 3x3 Sobel derivatives scaled to levels per px.
    """
    img = np.asarray(image, dtype=np.float32)
    ix = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3, scale=0.125, borderType=cv2.BORDER_REFLECT)
    iy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3, scale=0.125, borderType=cv2.BORDER_REFLECT)
    ks = (2 * radius + 1, 2 * radius + 1)
    box = lambda a: cv2.boxFilter(a, -1, ks, normalize=False, borderType=cv2.BORDER_REFLECT)
    return np.stack([box(ix * ix), box(ix * iy), box(iy * iy)])


def sample_grammian(tensor: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """The Grammian at the nearest pixel of each point: (3, H, W), (N, 2) px -> (N, 2, 2)."""
    _, h, w = tensor.shape
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    c = np.clip(np.rint(p[:, 0]).astype(np.int64), 0, w - 1)
    r = np.clip(np.rint(p[:, 1]).astype(np.int64), 0, h - 1)
    gxx, gxy, gyy = (tensor[i, r, c].astype(np.float64) for i in range(3))
    return np.stack([np.stack([gxx, gxy], -1), np.stack([gxy, gyy], -1)], -2)


def _reflect(i: np.ndarray, n: int, symmetric: bool) -> np.ndarray:
    """Indices ``i`` (any shape, less than n outside 0..n-1) mapped into 0..n-1 by symmetric
    reflection (-1 -> 0, n -> n-1, as ``np.pad(mode="symmetric")``), or clipped (as
    ``mode="edge"``)."""
    if not symmetric:
        return np.clip(i, 0, n - 1)
    return np.where(i < 0, -i - 1, np.where(i >= n, 2 * n - 1 - i, i))


def grammian_at(image: np.ndarray, pts: np.ndarray, radius: int) -> np.ndarray:
    """The gradient Grammian (eq. 18) at the nearest pixel of each point, from gathered patches.

    Same numbers as ``sample_grammian(structure_tensor(image, radius), pts)`` (the full-image
    reference) for points at least r + 1 px inside the image (at the border this reflects the
    image, the reference reflects the gradient products), but only (2r+3)^2 pixels per point are
    touched: the patches are gathered with
    one fancy index (the border's indices reflected) and differentiated with the 3x3 Sobel kernel.

    Parameters
    ----------
    image : array, shape (H, W)   grey image, intensity levels
    pts : array, shape (N, 2)     (x, y) px
    radius : int                  window radius r, px

    Returns
    -------
    array, shape (N, 2, 2)   (levels / px)^2
    """
    img = np.asarray(image)
    h, w = img.shape
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        return np.zeros((0, 2, 2))
    m = radius + 1
    c = np.clip(np.rint(p[:, 0]).astype(np.int64), 0, w - 1)
    r = np.clip(np.rint(p[:, 1]).astype(np.int64), 0, h - 1)
    o = np.arange(-m, m + 1)
    # the patches' pixel indices, reflected at the border as np.pad(mode="symmetric") would
    # (edge-replicated when a side is not longer than the margin), so the image is neither
    # padded nor converted as a whole: only the N (2r+3)^2 gathered pixels become float32
    sym = min(h, w) > m
    P = img[_reflect(r[:, None] + o, h, sym)[:, :, None],
            _reflect(c[:, None] + o, w, sym)[:, None, :]].astype(np.float32)
    # 3x3 Sobel / 8 on the interior (2r+1)^2 of each (2r+3)^2 patch
    sy = P[:, :-2, :] + 2.0 * P[:, 1:-1, :] + P[:, 2:, :]       # smooth along y
    ix = (sy[:, :, 2:] - sy[:, :, :-2]) * 0.125
    sx = P[:, :, :-2] + 2.0 * P[:, :, 1:-1] + P[:, :, 2:]       # smooth along x
    iy = (sx[:, 2:, :] - sx[:, :-2, :]) * 0.125
    gxx = (ix * ix).sum(axis=(1, 2), dtype=np.float64)
    gxy = (ix * iy).sum(axis=(1, 2), dtype=np.float64)
    gyy = (iy * iy).sum(axis=(1, 2), dtype=np.float64)
    return np.stack([np.stack([gxx, gxy], -1), np.stack([gxy, gyy], -1)], -2)


def grammian_covariance(G: np.ndarray, sizes: np.ndarray, sigma_px: float, min_eig_ratio: float,
                        size_ref: float | None = None,
                        strength_ref: float | None = None) -> np.ndarray:
    """Image-feature covariance Σ = c s G^-1 (eq. 18), normalised as in the module docstring.

    Parameters
    ----------
    G : array, shape (N, 2, 2)   gradient Grammians, (levels / px)^2
    sizes : array, shape (N,)    feature scale s (keypoint diameter), px
    sigma_px : float             σ0, px: Σ = σ0^2 I for s = size_ref and G = strength_ref I
    min_eig_ratio : float        eigenvalue floor of G, as a fraction of strength_ref
    size_ref, strength_ref : float, optional
        s_ref (px) and g_ref (levels^2/px^2); default: the medians of ``sizes`` and of tr(G)/2.

    Returns
    -------
    array, shape (N, 2, 2)   px^2, symmetric positive definite
    """
    G = np.asarray(G, dtype=np.float64).reshape(-1, 2, 2)
    s = np.asarray(sizes, dtype=np.float64).reshape(-1)
    if len(s) == 0:
        return np.zeros((0, 2, 2))
    if size_ref is None:
        size_ref = float(np.median(s))
    if strength_ref is None:
        strength_ref = float(np.median(0.5 * (G[:, 0, 0] + G[:, 1, 1])))
    size_ref = max(size_ref, 1e-6)
    strength_ref = max(strength_ref, 1e-9)
    c = sigma_px ** 2 * strength_ref / size_ref
    return (c * s)[:, None, None] * clamped_inv2(G, min_eig_ratio * strength_ref)


def clamped_inv2(G: np.ndarray, floor: float) -> np.ndarray:
    """``V diag(1 / max(λ, floor)) V^T`` for symmetric 2x2 matrices ``G = V diag(λ) V^T``
    (N, 2, 2), in closed form (``np.linalg.eigh`` pays a LAPACK call per matrix).

    λ1,2 = m ± sqrt(((a - d)/2)^2 + b^2), m = (a + d)/2, for G = [[a, b], [b, d]]; with both
    eigenvalues above the floor it is G's inverse (adjugate / det), with both at or below it
    I / floor, and with only λ2 below it ``P / λ1 + (I - P) / floor``, P = (G - λ2 I) / (λ1 - λ2)
    the projector on λ1's eigenvector (λ1 > λ2 there: λ2 < floor <= λ1).
    """
    a, b, d = G[:, 0, 0], G[:, 0, 1], G[:, 1, 1]
    m = 0.5 * (a + d)
    r = np.hypot(0.5 * (a - d), b)
    l1, l2 = m + r, m - r
    f = float(floor)
    out = np.empty(G.shape)
    both = l2 > f
    one = ~both & (l1 > f)
    det = np.where(both, a * d - b * b, 1.0)
    i1 = 1.0 / np.maximum(l1, f)
    inv_f = 1.0 / f
    gap = np.where(one, l1 - l2, 1.0)
    # P / λ1 + (I - P) / f = I / f + P (1/λ1 - 1/f), P = (G - λ2 I) / gap
    k = np.where(one, (i1 - inv_f) / gap, 0.0)
    out[:, 0, 0] = np.where(both, d / det, inv_f + k * (a - l2))
    out[:, 1, 1] = np.where(both, a / det, inv_f + k * (d - l2))
    out[:, 0, 1] = out[:, 1, 0] = np.where(both, -b / det, k * b)
    return out

