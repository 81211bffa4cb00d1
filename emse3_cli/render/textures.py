"""Procedural, seeded, band-limited textures evaluated at each pixel's exact surface point.

Every texture is a function of surface coordinates in metres, so a surface point looks the same
from every camera (what feature matching needs). Anti-aliasing is analytic where it can be: each
noise octave of cell size ``s`` fades out as the pixel footprint ``fp`` (m per supersampled
pixel) approaches it (full weight at s >= 3 fp, none at s <= 1.5 fp), and lines and rectangles
(mortar, windows, road markings, tiles) use the exact 1-D box-filter coverage of a band of
half-width w, ``|[d - fp/2, d + fp/2] ∩ [-w, w]| / fp``. Supersampling does the rest.

Patterns: multi-scale value noise (bicubic interpolation of a seeded 256 x 256 lattice per
octave), bricks with per-brick tint, window grids, asphalt with lane markings and zebra
crossings, paving tiles, and blotched vehicle and clothing textures.
"""
from __future__ import annotations

import cv2
import numpy as np

from .path import LoopPath
from .raster import ViewBuffers
from .scene import ADVERT, BRICKS, FACADE, FOLIAGE, GROUND, PERSON, VEHICLE, WINDOWS, Quads

__all__ = ["NoiseBank", "shade"]

_LATTICE = 256


class NoiseBank:
    """Seeded value-noise lattices; ``octave(i, u, v)`` in about [-1, 1]."""

    def __init__(self, seed: int, n: int = 6):
        rng = np.random.default_rng([seed, 3])
        self.grids = [rng.uniform(-1, 1, (_LATTICE, _LATTICE)).astype(np.float32)
                      for _ in range(n)]

    def _remap(self, i: int, u: np.ndarray, v: np.ndarray, interp: int) -> np.ndarray:
        n = u.size
        if n == 0:
            return np.zeros(0, np.float32)
        cols = 1024
        rows = -(-n // cols)
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        mx[:n] = u.ravel()
        my[:n] = v.ravel()
        # wrap into the lattice here: cv2.remap's BORDER_WRAP only wraps coordinates near the
        # image (far ones come back constant)
        for m in (mx, my):
            m -= _LATTICE * np.floor(m * (1.0 / _LATTICE))
        out = cv2.remap(self.grids[i % len(self.grids)], mx.reshape(rows, cols),
                        my.reshape(rows, cols), interp, borderMode=cv2.BORDER_WRAP)
        return out.ravel()[:n].reshape(u.shape)

    def octave(self, i: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Lattice i at lattice coordinates (u, v) (any real values; wraps), shape of u."""
        return self._remap(i, u, v, cv2.INTER_CUBIC)

    def cell(self, i: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """A value in [0, 1) constant on each unit cell (floor(u), floor(v)) (a hash)."""
        return 0.5 + 0.5 * self._remap(i, u - 0.5, v - 0.5, cv2.INTER_NEAREST)

    def fbm(self, u, v, fp, scales, amps, first: int = 0) -> np.ndarray:
        """Sum of octaves of cell size ``scales`` (m) and amplitude ``amps``, band-limited by fp."""
        out = np.zeros_like(u)
        fmin, fmax = float(fp.min()) if fp.size else 1.0, float(fp.max()) if fp.size else 1.0
        for k, (s, a) in enumerate(zip(scales, amps)):
            if s <= 1.5 * fmin:
                continue                    # too fine everywhere: faded out
            oct_ = self.octave(first + k, u * (1.0 / s), v * (1.0 / s))
            if s >= 3.0 * fmax:
                out += a * oct_             # resolved everywhere: full weight
            else:
                out += a * np.clip((s / fp - 1.5) * (1 / 1.5), 0.0, 1.0) * oct_
        return out


def _band(d: np.ndarray, w: float | np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Box-filtered coverage of the band |x| <= w at distance d (m) for footprint fp (m)."""
    d = np.abs(d)
    return np.clip((np.minimum(d + fp / 2, w) - np.maximum(d - fp / 2, -w)) / fp, 0.0, 1.0)


def _periodic(x: np.ndarray, period: float) -> np.ndarray:
    """Signed distance of x to the nearest multiple of period."""
    return x - period * np.round(x / period)


def _fade(cell: float, fp: np.ndarray) -> np.ndarray:
    return np.clip((cell / fp - 1.5) / 1.5, 0.0, 1.0)


def _ground(nb: NoiseBank, path: LoopPath, lane: float, stops, x, z, fp, look=None):
    s, l = path.coords(x, z)
    c = 1.0 if look is None else look.contrast
    road_lo, road_hi = -lane / 2 - 0.3, 1.5 * lane + 0.3
    on_road = (l > road_lo) & (l < road_hi)
    out = np.empty_like(x)
    r = on_road
    xr, zr, fr, sr, lr = x[r], z[r], fp[r], s[r], l[r]
    asphalt = 0.33 + nb.fbm(xr, zr, fr, (0.012, 0.035, 0.11, 0.5), _amps((0.10, 0.13, 0.12, 0.09), c))
    # patches and stains: blobs of 0.3-1 m
    asphalt = asphalt * (1 + _amp(0.25, c) * np.tanh(3.0 * nb.fbm(xr, zr, fr, (0.3, 1.1), (1.0, 0.6),
                                                         first=4)) * _fade(0.3, fr))
    # markings: dashed centre line, solid edge lines, zebra crossings where the walkers cross
    centre = _band(lr - lane / 2, 0.07, fr) * _band(_periodic(sr, 6.0), 1.5, fr)
    edges = np.maximum(_band(lr - (-lane / 2 + 0.2), 0.08, fr),
                       _band(lr - (1.5 * lane - 0.2), 0.08, fr))
    zebra = np.zeros_like(sr)
    for st in stops:
        ds = _periodic(sr - (st + 8.6), path.length)
        near = np.abs(ds) < 2.0
        if np.any(near):
            zebra[near] = _band(ds[near], 1.5, fr[near]) * _band(
                _periodic(lr[near] - 0.25, 1.0), 0.25, fr[near])
    mark = np.clip(centre + edges + zebra, 0, 1)
    curb = np.clip(_band(lr - road_lo, 0.08, fr) + _band(lr - road_hi, 0.08, fr), 0, 1)
    out[r] = (asphalt * (1 - mark) + 0.85 * mark) * (1 - 0.3 * curb)
    # paving tiles elsewhere (sidewalks, squares): 0.45 m tiles, dark joints, per-tile tint
    p = ~on_road
    xp, zp, fpp = x[p], z[p], fp[p]
    tile = 0.45
    joint = np.maximum(_band(_periodic(xp, tile), 0.012, fpp), _band(_periodic(zp, tile), 0.012, fpp))
    paving = (0.55 + _amp(0.12, c) * (nb.cell(5, xp / tile, zp / tile) - 0.5) * _fade(tile, fpp)
              + nb.fbm(xp, zp, fpp, (0.02, 0.08, 0.6), _amps((0.06, 0.05, 0.05), c), first=2))
    out[p] = paving * (1 - 0.5 * joint)
    if look is not None and look.darkness > 0:
        out *= look.ground_shadow(nb, path, x, z, s, l, fp)
    return np.clip(out, 0, 1)


def _facade(nb: NoiseBank, su, sv, fp, albedo, pattern, height, look=None):
    c = 1.0 if look is None else look.contrast
    base = albedo * (1 + nb.fbm(su, sv, fp, (0.04, 0.15, 0.6), _amps((0.12, 0.18, 0.17), c)))
    # stains, posters and weathering: high-contrast blobs at 0.2-1 m (SIFT-scale structure)
    blob = np.tanh(3.0 * nb.fbm(su, sv, fp, (0.25, 0.9), (1.0, 0.7), first=5))
    base = base * (1 + _amp(0.28, c) * blob * _fade(0.25, fp))
    bricks = (pattern & BRICKS) != 0
    if np.any(bricks):
        bh, bw = 0.15, 0.45            # m, oversized bricks (visible to a 640 px camera)
        row = np.floor(sv / bh)
        uu = su + 0.5 * bw * np.mod(row, 2)
        mortar = np.maximum(_band(_periodic(sv, bh), 0.012, fp), _band(_periodic(uu, bw), 0.012, fp))
        tint = 1 + 0.25 * (nb.cell(4, uu / bw, row + 0.5) - 0.5) * _fade(bh, fp)
        b = base * tint * (1 - mortar) + 0.8 * mortar * albedo
        base = np.where(bricks, b, base)
    win = (pattern & WINDOWS) != 0
    if np.any(win):
        sx, sy, ww, wh, v0 = 3.0, 3.2, 1.3, 1.7, 1.1
        du = _periodic(su - 1.5, sx)
        dv = _periodic(sv - v0 - wh / 2, sy)
        inside = _band(du, ww / 2, fp) * _band(dv, wh / 2, fp)
        frame = np.clip(_band(du, ww / 2 + 0.1, fp) * _band(dv, wh / 2 + 0.1, fp) - inside, 0, 1)
        rows_ok = (sv > 0.6) & (sv < height - 0.8)
        if look is not None and look.repeated_windows:
            glass = np.full_like(su, 0.15)     # every window the same: ambiguous matches
        else:
            glass = 0.12 + 0.08 * nb.cell(3, (su - 1.5) / sx + 0.5, (sv - v0 - wh / 2) / sy
                                          + 0.5) + nb.fbm(su, sv, fp, (0.5,), (0.07,), first=4)
        w = base * (1 - inside - frame) + glass * inside + 0.85 * frame
        base = np.where(win & rows_ok, w, base)
    return np.clip(base, 0, 1)


def _amp(a: float, c: float) -> float:
    return a if c == 1.0 else a * c


def _amps(a: tuple, c: float) -> tuple:
    return a if c == 1.0 else tuple(x * c for x in a)


def _foliage(nb: NoiseBank, su, sv, fp, albedo):
    """Leaves: dense, high-frequency light and dark blobs (5-30 cm) with dark gaps; a texture
    whose features repeat and match ambiguously, as a tree crown's do."""
    n = nb.fbm(su, sv, fp, (0.05, 0.12, 0.3), (1.0, 0.7, 0.4), first=2)
    return np.clip(albedo * (0.55 + 0.6 * np.tanh(2.0 * n)), 0, 1)


def _blotches(nb: NoiseBank, su, sv, fp, albedo, scales, first):
    n = nb.fbm(su, sv, fp, scales, (1.0,) * len(scales), first=first)
    return np.clip(albedo * (0.6 + 0.6 * np.tanh(2.5 * n)), 0, 1)


def _vehicle(nb: NoiseBank, su, sv, fp, albedo, height, wall):
    """Car paint: a uniform body with faint noise, a dark glass band, a dark wheel band and a
    bright plate-like patch every 4.5 m of perimeter (few, distinct features, like a real car)."""
    body = albedo * (1 + nb.fbm(su, sv, fp, (0.3, 1.0), (0.03, 0.04), first=1))
    glass = _band(sv - 0.78 * height, 0.12 * height, fp)
    wheels = _band(sv - 0.2, 0.2, fp)
    plate = _band(_periodic(su, 4.5), 0.25, fp) * _band(sv - 0.5, 0.06, fp)
    val = body * (1 - glass) + 0.1 * glass
    val = val * (1 - wheels) + 0.06 * wheels
    val = val * (1 - plate) + 0.9 * plate
    return np.where(wall, val, body)


def _person(nb: NoiseBank, su, sv, fp, albedo, height):
    """Plain clothes: trousers, a shirt of its own shade, a lighter head; faint fabric noise
    (a walker has few distinct features, as in real images)."""
    legs = _band(sv - 0.45, 0.45, fp)
    head = _band(sv - (height - 0.12), 0.12, fp)
    shirt = np.clip(1 - legs - head, 0, 1)
    val = 0.35 * albedo * legs + albedo * shirt + 0.7 * head
    return np.clip(val * (1 + nb.fbm(su, sv, fp, (0.1, 0.3), (0.03, 0.03), first=3)), 0, 1)


def shade(buf: ViewBuffers, quads: Quads, nb: NoiseBank, path: LoopPath, lane: float,
          stops, sun: np.ndarray, look=None) -> np.ndarray:
    """Intensity in [0, 1] of every pixel of ``buf`` (same shape); sky is a smooth gradient.

    ``look``: a street's shading (:class:`.street.StreetLook`: shadows, texture contrast,
    repeated windows, foliage), None for the demo's."""
    H, W = buf.qid.shape
    img = np.empty((H, W), np.float32)
    img[:] = 0.82 - 0.12 * np.arange(H, dtype=float)[:, None] / H     # sky
    qid = buf.qid.ravel()
    nV = np.linalg.norm(quads.V, axis=1)
    nw = np.cross(quads.U, quads.V)
    nw /= np.linalg.norm(nw, axis=1, keepdims=True)
    light = (0.55 + 0.45 * np.clip(nw @ sun, 0, None)).astype(np.float32)   # per quad
    albedo = quads.albedo.astype(np.float32)
    height = nV.astype(np.float32)
    mat = np.where(qid >= 0, quads.material[np.maximum(qid, 0)], -1)
    su, sv, fp = buf.su.ravel(), buf.sv.ravel(), buf.fp.ravel()
    flat = img.ravel()
    for m in (GROUND, FACADE, VEHICLE, PERSON) + ((FOLIAGE,) if look is not None else ()):
        idx = np.flatnonzero(mat == m)
        if len(idx) == 0:
            continue
        q = qid[idx]
        u, v, f = su[idx], sv[idx], fp[idx]
        if m == GROUND:
            val = _ground(nb, path, lane, stops, u, v, f, look)
        elif m == FACADE:
            val = _facade(nb, u, v, f, albedo[q], quads.pattern[q], height[q], look)
        elif m == FOLIAGE:
            val = _foliage(nb, u, v, f, albedo[q])
        elif m == VEHICLE:
            wall = np.abs(nw[q, 1]) < 0.5
            val = _vehicle(nb, u, v, f, albedo[q], height[q], wall)
            ad = wall & ((quads.pattern[q] & ADVERT) != 0)
            if np.any(ad):
                val[ad] = _blotches(nb, u[ad], v[ad], f[ad], albedo[q][ad], (0.08, 0.25, 0.6), 1)
        else:
            val = _person(nb, u, v, f, albedo[q], height[q])
        flat[idx] = val * light[q]
    return img
