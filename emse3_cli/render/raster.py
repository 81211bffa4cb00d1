"""Exact pinhole rasterisation of planar quads with a z-buffer (numpy + OpenCV).

Per quad (a loop over scene primitives, each step vectorised over its pixels): transform to the
camera frame, cull back faces and quads outside the frustum, clip the polygon against the near
plane and the four image borders (Sutherland-Hodgman), fill it (``cv2.fillPoly``, 4 bits of
sub-pixel precision) and depth-test every covered pixel with the exact ray-plane depth
``z = c / (n . d)``, ``d = ((u - cx) / f, (v - cy) / f, 1)``, ``c = n . P0`` (camera frame).
The surface point of every pixel is then recovered from its depth, so texture and geometry
agree to floating-point precision: what is drawn at pixel (u, v) is exactly the surface point
that projects there.

Pixel convention: pixel centres at integer coordinates (OpenCV's). A supersampled image of
factor s has ``f_s = s f``, ``c_s = s (c + 0.5) - 0.5``; ``cv2.resize(..., INTER_AREA)`` by 1/s
then averages s x s samples whose mean position is the final pixel centre.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .scene import Quads

__all__ = ["Intrinsics", "ViewBuffers", "rasterize"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera (px): focal length, principal point, image size."""

    f: float
    cx: float
    cy: float
    width: int
    height: int

    def supersampled(self, s: int) -> "Intrinsics":
        return Intrinsics(self.f * s, s * (self.cx + 0.5) - 0.5, s * (self.cy + 0.5) - 0.5,
                          self.width * s, self.height * s)


@dataclass(frozen=True, eq=False)
class ViewBuffers:
    """What one camera sees, per pixel (arrays of shape (H, W)).

    qid : int32, index of the visible quad (-1: sky); depth : camera z, m (inf: sky);
    su, sv : surface coordinates of the visible point, m (``(X - P0) . U/|U| + offset_u``, and
    likewise with V); fp : footprint of the pixel on the surface, m (distance / f / |cos| with the
    cosine floored at 0.1).
    """

    qid: np.ndarray
    depth: np.ndarray
    su: np.ndarray
    sv: np.ndarray
    fp: np.ndarray
    K: Intrinsics
    T_world_cam: np.ndarray  # (4, 4)


def _clip(poly: np.ndarray, n: np.ndarray, d: float) -> np.ndarray:
    """Clip a convex polygon (k, 3) to the half-space n . p + d >= 0."""
    if len(poly) == 0:
        return poly
    s = poly @ n + d
    out = []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        sa, sb = s[i], s[(i + 1) % k]
        if sa >= 0:
            out.append(a)
        if (sa >= 0) != (sb >= 0):
            out.append(a + (b - a) * (sa / (sa - sb)))
    return np.array(out) if out else np.zeros((0, 3))


def rasterize(quads: Quads, K: Intrinsics, T_world_cam: np.ndarray, near: float) -> ViewBuffers:
    """Z-buffered visibility of ``quads`` in the camera ``T_world_cam`` (maps camera to world).

    Returns per pixel the index of the nearest quad and its depth (camera z, m).
    """
    R = T_world_cam[:3, :3]
    t = T_world_cam[:3, 3]
    P0 = (quads.P0 - t) @ R                 # camera frame: R^T (p - t)
    U = quads.U @ R
    V = quads.V @ R
    nrm = np.cross(U, V)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    c = np.einsum("ij,ij->i", nrm, P0)      # plane n . p = c
    corners = np.stack([P0, P0 + U, P0 + U + V, P0 + V], 1)   # (Q, 4, 3)
    m = 2.0   # px of margin beyond the border
    planes = np.array([[K.f, 0, K.cx + m], [-K.f, 0, K.width - 1 - K.cx + m],
                       [0, K.f, K.cy + m], [0, -K.f, K.height - 1 - K.cy + m]])
    side = corners @ planes.T                # (Q, 4 corners, 4 planes)
    visible = (c < 0) & np.any(corners[..., 2] > near, axis=1) & ~np.any(
        np.all(side < 0, axis=1), axis=1)
    H, W = K.height, K.width
    depth = np.full((H, W), np.inf)
    qid = np.full((H, W), -1, np.int32)
    su = np.zeros((H, W), np.float32)   # float32: 1e-4 m at 1 km, plenty for textures
    sv = np.zeros((H, W), np.float32)
    fp = np.ones((H, W), np.float32)
    Uh = U / np.linalg.norm(U, axis=1, keepdims=True)
    Vh = V / np.linalg.norm(V, axis=1, keepdims=True)
    for q in np.flatnonzero(visible):
        poly = _clip(corners[q], np.array([0.0, 0.0, 1.0]), -near)
        for pl in planes:
            poly = _clip(poly, pl, 0.0)
        if len(poly) < 3:
            continue
        u = K.f * poly[:, 0] / poly[:, 2] + K.cx
        v = K.f * poly[:, 1] / poly[:, 2] + K.cy
        x0, x1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())), W - 1)
        y0, y1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())), H - 1)
        if x1 < x0 or y1 < y0:
            continue
        mask = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        pts = np.round(np.stack([u - x0, v - y0], 1) * 16).astype(np.int32)
        cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=4)
        # the whole bounding box at once (contiguous views), the polygon as a mask
        dx = ((np.arange(x0, x1 + 1) - K.cx) / K.f)[None, :]
        dy = ((np.arange(y0, y1 + 1) - K.cy) / K.f)[:, None]
        den = nrm[q, 0] * dx + nrm[q, 1] * dy + nrm[q, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = c[q] / den
        dep = depth[y0:y1 + 1, x0:x1 + 1]
        better = mask.view(bool) & (z > near) & (z < dep)
        if not better.any():
            continue
        np.copyto(dep, z, where=better)
        qid[y0:y1 + 1, x0:x1 + 1][better] = q
        # the surface point z (dx, dy, 1) in the quad's texture axes (camera frame)
        pu = P0[q] @ Uh[q] - quads.offset[q, 0]
        pv = P0[q] @ Vh[q] - quads.offset[q, 1]
        np.copyto(su[y0:y1 + 1, x0:x1 + 1],
                  z * (dx * Uh[q, 0] + dy * Uh[q, 1] + Uh[q, 2]) - pu, where=better,
                  casting="same_kind")
        np.copyto(sv[y0:y1 + 1, x0:x1 + 1],
                  z * (dx * Vh[q, 0] + dy * Vh[q, 1] + Vh[q, 2]) - pv, where=better,
                  casting="same_kind")
        dn2 = dx * dx + dy * dy + 1.0
        np.copyto(fp[y0:y1 + 1, x0:x1 + 1],
                  z * dn2 / (K.f * np.maximum(np.abs(den), 0.1 * np.sqrt(dn2))), where=better,
                  casting="same_kind")
    return ViewBuffers(qid, depth, su, sv, fp, K, T_world_cam)
