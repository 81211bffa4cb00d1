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

__all__ = ["structure_tensor", "sample_grammian", "grammian_at", "grammian_covariance"]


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


def grammian_at(image: np.ndarray, pts: np.ndarray, radius: int) -> np.ndarray:
    """The gradient Grammian (eq. 18) at the nearest pixel of each point, from gathered patches.

    Same numbers as ``sample_grammian(structure_tensor(image, radius), pts)`` (the full-image
    reference) for points at least r + 1 px inside the image (at the border this reflects the
    image, the reference reflects the gradient products), but only (2r+3)^2 pixels per point are
    touched: the patches are gathered with
    one fancy index from the reflect-padded image and differentiated with the 3x3 Sobel kernel.

    Parameters
    ----------
    image : array, shape (H, W)   grey image, intensity levels
    pts : array, shape (N, 2)     (x, y) px
    radius : int                  window radius r, px

    Returns
    -------
    array, shape (N, 2, 2)   (levels / px)^2
    """
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if len(p) == 0:
        return np.zeros((0, 2, 2))
    m = radius + 1
    pad = np.pad(img, m, mode="symmetric") if min(h, w) > m else np.pad(img, m, mode="edge")
    c = np.clip(np.rint(p[:, 0]).astype(np.int64), 0, w - 1)
    r = np.clip(np.rint(p[:, 1]).astype(np.int64), 0, h - 1)
    o = np.arange(-m, m + 1)
    P = pad[(r + m)[:, None, None] + o[None, :, None], (c + m)[:, None, None] + o[None, None, :]]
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
    lam, vec = np.linalg.eigh(G)
    lam = np.maximum(lam, min_eig_ratio * strength_ref)
    c = sigma_px ** 2 * strength_ref / size_ref
    inv = (vec / lam[:, None, :]) @ np.swapaxes(vec, -1, -2)
    return (c * s)[:, None, None] * inv

