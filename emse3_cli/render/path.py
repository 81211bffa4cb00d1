"""The street loop and the vehicle driving it: exact poses at every frame time.

The driven lane's centre line is a rounded rectangle centred on the world origin, traversed
clockwise seen from above (right turns), starting at the middle of the west side heading north.
Loop coordinates: arc length ``s`` (m, along the driving direction, 0 at the start) and lateral
offset ``l`` (m, positive to the left of the driven lane's centre = outwards of the loop).

Heading ψ (rad) is measured from north (+z) towards east (+x); the camera of a vehicle with
heading ψ, pitch θ (nose up positive) and roll φ has ``R_world_cam = R_ψ @ R_x(θ) @ R_z(φ)``
with ``R_ψ = [right, down, forward]`` as columns: right = (cos ψ, 0, -sin ψ), down = (0, 1, 0),
forward = (sin ψ, 0, cos ψ) (world frame x east, y down, z north; camera frame x right, y down,
z forward, METHOD.md section 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import DriveConfig, LoopConfig

__all__ = ["LoopPath", "Drive", "drive_loop", "rot_x", "rot_z", "heading_matrix"]


def heading_matrix(psi: np.ndarray) -> np.ndarray:
    """R_world_vehicle for headings ψ (rad), shape (...) -> (..., 3, 3); columns right, down, fwd."""
    psi = np.asarray(psi, float)
    c, s = np.cos(psi), np.sin(psi)
    z, o = np.zeros_like(psi), np.ones_like(psi)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def rot_x(a: np.ndarray) -> np.ndarray:
    """Rotation about x by a (rad), (...) -> (..., 3, 3); positive turns +z towards -y."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    """Rotation about z by a (rad), (...) -> (..., 3, 3); positive turns +x towards +y."""
    a = np.asarray(a, float)
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


@dataclass(frozen=True)
class LoopPath:
    """Rounded rectangle: straights 2a (east-west) and 2b (north-south), corner radius R (m)."""

    a: float
    b: float
    R: float

    @classmethod
    def from_config(cls, c: LoopConfig) -> "LoopPath":
        return cls(c.length_x_m / 2, c.length_z_m / 2, c.corner_radius_m)

    @property
    def length(self) -> float:
        """Loop length, m."""
        return 4 * self.a + 4 * self.b + 2 * np.pi * self.R

    def _segments(self):
        """(start s, length, kind, start point (x, z), start heading) per segment."""
        a, b, R = self.a, self.b, self.R
        q = np.pi * R / 2
        segs = [("line", b, (-a - R, 0.0), 0.0), ("arc", q, (-a - R, b), 0.0),
                ("line", 2 * a, (-a, b + R), np.pi / 2), ("arc", q, (a, b + R), np.pi / 2),
                ("line", 2 * b, (a + R, b), np.pi), ("arc", q, (a + R, -b), np.pi),
                ("line", 2 * a, (a, -b - R), 1.5 * np.pi), ("arc", q, (-a, -b - R), 1.5 * np.pi),
                ("line", b, (-a - R, -b), 0.0)]
        out, s0 = [], 0.0
        for kind, ln, p0, h0 in segs:
            out.append((s0, ln, kind, np.array(p0), h0))
            s0 += ln
        return out

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, right turns positive) at arc lengths s (m), shape kept."""
        s = np.mod(np.asarray(s, float), self.length)
        k = np.zeros_like(s)
        for s0, ln, kind, _, _ in self._segments():
            if kind == "arc":
                k[(s >= s0) & (s < s0 + ln)] = 1.0 / self.R
        return k

    def at(self, s: np.ndarray, lateral: np.ndarray | float = 0.0):
        """Position and heading of loop coordinates.

        Parameters
        ----------
        s : array (...)   arc length, m (any value; taken modulo the loop length)
        lateral : array (...) or float   m to the left of the driven lane's centre

        Returns
        -------
        xz : array (..., 2)   world x, z (m)
        psi : array (...)   heading of the lane at s, rad
        """
        s = np.mod(np.asarray(s, float), self.length)
        lat = np.broadcast_to(np.asarray(lateral, float), s.shape)
        xz = np.zeros(s.shape + (2,))
        psi = np.zeros(s.shape)
        for s0, ln, kind, p0, h0 in self._segments():
            m = (s >= s0) & (s <= s0 + ln)
            d = s[m] - s0
            if kind == "line":
                xz[m] = p0 + d[:, None] * np.array([np.sin(h0), np.cos(h0)])
                psi[m] = h0
            else:
                c = p0 + self.R * np.array([np.cos(h0), -np.sin(h0)])
                h = h0 + d / self.R
                xz[m] = c + self.R * np.stack([-np.cos(h), np.sin(h)], -1)
                psi[m] = h
        left = np.stack([-np.cos(psi), np.sin(psi)], -1)
        return xz + lat[..., None] * left, psi

    def coords(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Loop coordinates (s, l) of world points (x, z), m: the nearest centre-line point.

        Exact for the rounded rectangle: corner regions (both |x| > a and |z| > b) map to the
        corner arcs, the others to the nearer straight.
        """
        a, b, R = self.a, self.b, self.R
        x = np.asarray(x)
        z = np.asarray(z)
        qx, qz = np.abs(x) - a, np.abs(z) - b
        q = np.pi * R / 2
        L = self.length
        ew = qx > qz                   # nearer to the west or east straight
        l = np.where(ew, qx, qz) - R
        s = np.where(ew, np.where(x < 0, z, b + 2 * q + 2 * a + (b - z)),
                     np.where(z > 0, b + q + (x + a), 3 * b + 3 * q + 2 * a + (a - x)))
        corner = np.flatnonzero(((qx > 0) & (qz > 0)).ravel())
        if len(corner):               # corner regions map to the arcs
            xc, zc = x.ravel()[corner], z.ravel()[corner]
            cx, cz = np.where(xc > 0, a, -a), np.where(zc > 0, b, -b)
            l.ravel()[corner] = np.hypot(xc - cx, zc - cz) - R
            # heading on the arc: psi = atan2(dz, -dx) in [0, 2 pi)
            psi = np.mod(np.arctan2(zc - cz, cx - xc), 2 * np.pi)
            s.ravel()[corner] = np.select(
                [(xc < 0) & (zc > 0), (xc > 0) & (zc > 0), (xc > 0) & (zc < 0)],
                [b + R * psi, b + q + 2 * a + R * (psi - np.pi / 2),
                 3 * b + 2 * q + 2 * a + R * (psi - np.pi)],
                3 * b + 3 * q + 4 * a + R * (psi - 1.5 * np.pi))
        return np.mod(s, L), l


@dataclass(frozen=True)
class Drive:
    """The vehicle's exact state at every frame (arrays of length N)."""

    t: np.ndarray          # (N,) s
    s: np.ndarray          # (N,) m, arc length of the vehicle
    speed: np.ndarray      # (N,) m/s
    T_world_cam: np.ndarray  # (N, 4, 4) left camera
    loop_length: float     # m
    stop_times: tuple[float, ...]  # s, time each stop begins


def _speed_profile(path: LoopPath, d: DriveConfig, ds: float = 0.05):
    """Arc-length grid, speed on it (forward/backward acceleration limits), m and m/s."""
    L = path.length
    n = int(np.ceil(L / ds))
    s = np.linspace(0.0, L, n + 1)
    curv = path.curvature(s)
    vmax = np.where(curv > 0, float(d.corner_mps), float(d.cruise_mps))
    vmax[0] = vmax[-1] = 0.0
    stop_idx = [int(np.argmin(np.abs(s - x))) for x in d.stops_m if 0 < x < L]
    vmax[stop_idx] = 0.0
    v = vmax.copy()
    h = np.diff(s)
    for i in range(n):                      # forward: acceleration limit (once per loop)
        v[i + 1] = min(v[i + 1], np.sqrt(v[i] ** 2 + 2 * d.accel_mps2 * h[i]))
    for i in range(n - 1, -1, -1):          # backward: braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * d.brake_mps2 * h[i]))
    return s, v, stop_idx


def _smooth_noise(rng: np.random.Generator, x: np.ndarray, amp: float, wavelengths,
                  period: float):
    """Sum of sinusoids in x with random phases, max amplitude about amp; and its derivative.

    Each wavelength is rounded so that ``period`` (the loop length) holds a whole number of
    them: the road's bumps and the lane wander are functions of the place on the loop, equal at
    its start and end, so the last pose of a loop equals the first.
    """
    y = np.zeros_like(x)
    dy = np.zeros_like(x)
    for w in wavelengths:
        w = period / max(1, round(period / w))
        ph = rng.uniform(0, 2 * np.pi)
        k = 2 * np.pi / w
        y += np.sin(k * x + ph)
        dy += k * np.cos(k * x + ph)
    return amp * y / len(wavelengths), amp * dy / len(wavelengths)


def drive_loop(path: LoopPath, d: DriveConfig, height_m: float, seed: int) -> Drive:
    """The vehicle's poses at frame times 0, 1/rate, ...: one full loop, ending where it started.

    The time axis of the acceleration-limited profile is scaled (by less than 1 / (2 N)) so that
    the last frame is exactly at the end of the loop; stops add ``stop_s`` of standing.
    """
    rng = np.random.default_rng([seed, 101])
    L = path.length
    s_grid, v_grid, stop_idx = _speed_profile(path, d)
    vm = 0.5 * (v_grid[1:] + v_grid[:-1])
    dt = np.diff(s_grid) / np.maximum(vm, 1e-9)
    t_grid = np.concatenate([[0.0], np.cumsum(dt)])
    # standing: insert the dwell times (duplicate grid points)
    ts, ss, vs = [0.0], [0.0], [0.0]
    t_off = d.start_standing_s
    stop_times = []
    stops = set(stop_idx)
    for i in range(len(s_grid)):
        ts.append(t_grid[i] + t_off)
        ss.append(s_grid[i])
        vs.append(v_grid[i])
        if i in stops:
            stop_times.append(t_grid[i] + t_off)
            t_off += d.stop_s
            ts.append(t_grid[i] + t_off)
            ss.append(s_grid[i])
            vs.append(0.0)
    ts.append(ts[-1] + d.start_standing_s)  # and standing at the end: the loop ends at rest
    ss.append(ss[-1])
    vs.append(0.0)
    ts, ss, vs = np.array(ts), np.array(ss), np.array(vs)
    T = ts[-1]
    n_frames = int(round(T * d.rate_hz)) + 1
    scale = (n_frames - 1) / d.rate_hz / T
    t = np.arange(n_frames) / d.rate_hz
    s = np.interp(t / scale, ts, ss)
    v = np.interp(t / scale, ts, vs) / scale
    # accelerations: longitudinal from the profile, lateral from v^2 kappa (smoothed over ~2 m)
    a_long = np.gradient(v, t)
    kap = np.convolve(path.curvature(s_grid), np.ones(41) / 41, mode="same")
    a_lat = v ** 2 * np.interp(s, s_grid, kap)
    bump_p, _ = _smooth_noise(rng, s, np.deg2rad(d.bump_deg), (3.1, 7.3, 17.0), L)
    bump_r, _ = _smooth_noise(rng, s, np.deg2rad(d.bump_deg), (2.7, 6.1, 13.0), L)
    heave, _ = _smooth_noise(rng, s, d.bump_height_m, (2.3, 5.9), L)
    weave, dweave = _smooth_noise(rng, s, d.weave_m, (37.0, 71.0), L)
    pitch = np.deg2rad(d.pitch_per_mps2_deg) * a_long + bump_p
    roll = -np.deg2rad(d.roll_per_mps2_deg) * a_lat + bump_r
    xz, psi = path.at(s, weave)
    psi = psi - np.arctan(dweave)          # wandering left turns the heading left
    R = heading_matrix(psi) @ rot_x(pitch) @ rot_z(roll)
    T_wc = np.tile(np.eye(4), (n_frames, 1, 1))
    T_wc[:, :3, :3] = R
    T_wc[:, 0, 3] = xz[:, 0]
    T_wc[:, 1, 3] = -(height_m + heave)
    T_wc[:, 2, 3] = xz[:, 1]
    return Drive(t, s, v, T_wc, path.length, tuple(x * scale for x in stop_times))
