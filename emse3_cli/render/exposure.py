"""Time inside a frame (:class:`~.imperfections.ExposureConfig`): poses between frames, motion
blur over the exposure, rolling-shutter readout.

A view rendered globally at its nominal pose ``T_c`` (the centre of the exposure, the centre
row) is re-sampled: output pixel (u, v) of the sample taken at time offset ``tau_j + rho(v)``
(``tau_j`` spread evenly over the exposure, ``rho(v) = readout (v - cy) / H``) shows the surface
point ``X = T_c^-1 T(t + tau_j + rho(v)) (Z(u, v) K^-1 (u, v, 1))`` of the global view, where
Z is the global view's depth at (u, v) (sky: a point at 1e6 m, rotation only); the image is
the mean of the samples (each bilinearly interpolated). Using the global depth at the output
pixel is first-order exact in the motion during the exposure (a 2 ms exposure at 12 m/s is
2.4 cm); moving objects are blurred by the ego-motion only.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["PoseTrack", "exposure_warp", "row_time_offsets"]

SKY_DEPTH_M = 1e6


def _log_so3(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.ascontiguousarray(R))[0].ravel()


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors -> (..., 3, 3) (Rodrigues, batched)."""
    w = np.asarray(w, float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = w / np.maximum(th[..., 0], 1e-300)
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


class PoseTrack:
    """Poses of a camera at any time: between frame k and k+1 translation is linear and the
    rotation a slerp (constant angular rate); before frame 0 and after the last frame the first
    and last intervals are extrapolated.

    Parameters
    ----------
    T : array (N, 4, 4)   T_world_cam at the frame times
    rate_hz : float   frames per second (frame k at k / rate_hz s)
    """

    def __init__(self, T: np.ndarray, rate_hz: float):
        self.T = T
        self.rate = rate_hz

    def at(self, times: np.ndarray) -> np.ndarray:
        """(M, 4, 4) T_world_cam at ``times`` (M,) s."""
        x = np.asarray(times, float) * self.rate
        k = np.clip(np.floor(x).astype(int), 0, len(self.T) - 2)
        a = (x - k)[:, None]
        T0, T1 = self.T[k], self.T[k + 1]
        w = np.stack([_log_so3(T0[i, :3, :3].T @ T1[i, :3, :3]) for i in range(len(k))])
        out = np.tile(np.eye(4), (len(k), 1, 1))
        out[:, :3, :3] = T0[:, :3, :3] @ _exp_so3(a * w)
        out[:, :3, 3] = T0[:, :3, 3] + a * (T1[:, :3, 3] - T0[:, :3, 3])
        return out


def row_time_offsets(height: int, cy: float, readout_s: float) -> np.ndarray:
    """(H,) s, each row's exposure time relative to the centre row (rolling shutter)."""
    return readout_s * (np.arange(height) - cy) / height


def exposure_warp(img: np.ndarray, depth: np.ndarray, f: float, cx: float, cy: float,
                  T_c: np.ndarray, track: PoseTrack, t_c: float, exposure_s: float,
                  samples: int, readout_s: float, T_cam_extra: np.ndarray | None = None
                  ) -> np.ndarray:
    """The view ``img`` (H, W) float, rendered at ``T_c`` (time ``t_c``), as the exposure and
    readout see it (module docstring).

    ``depth`` (H, W) m, the global view's camera z (inf: sky); ``T_cam_extra`` (4, 4) the fixed
    transform from the track's camera to this view's camera (the right camera: T_left_right),
    so this view's pose at time t is ``track.at(t) @ T_cam_extra``.
    """
    H, W = img.shape
    taus = (np.linspace(-0.5, 0.5, samples) * exposure_s) if exposure_s > 0 else np.zeros(1)
    rho = row_time_offsets(H, cy, readout_s)
    per_row = readout_s > 0
    Z = np.where(np.isfinite(depth), depth, SKY_DEPTH_M).astype(np.float64)
    xs = (np.arange(W) - cx) / f
    ys = (np.arange(H) - cy) / f
    X = np.empty((3, H, W))
    X[0] = Z * xs[None, :]
    X[1] = Z * ys[:, None]
    X[2] = Z
    Tc_inv = np.linalg.inv(T_c)
    extra = np.eye(4) if T_cam_extra is None else T_cam_extra
    acc = np.zeros((H, W), np.float32)
    for tau in taus:
        times = t_c + tau + (rho if per_row else np.zeros(1))
        Ts = track.at(times) @ extra                    # (H or 1, 4, 4) this view's poses
        Trel = Tc_inv @ Ts                              # sample camera -> nominal camera
        R, t = Trel[:, :3, :3], Trel[:, :3, 3]
        if per_row:
            Xc = np.einsum("hij,jhw->ihw", R, X) + t.T[:, :, None]
        else:
            Xc = np.einsum("ij,jhw->ihw", R[0], X) + t[0][:, None, None]
        zc = np.maximum(Xc[2], 1e-6)
        mx = (f * Xc[0] / zc + cx).astype(np.float32)
        my = (f * Xc[1] / zc + cy).astype(np.float32)
        acc += cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return acc / len(taus)
