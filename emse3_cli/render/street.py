"""A street's hard parts (:class:`~.imperfections.StreetConfig`): parked cars, trees, shadows,
weak texture and repeated windows.

Parked cars and trees are static quads added to the scene (their own seeded stream, so the
rest of the scene is the demo's); shadows, texture contrast and repeated windows are how the
ground and facades are shaded (:class:`StreetLook`, read by :func:`.textures.shade`).

Geometry in loop coordinates (s along the driven lane, l to its left, m): the right curb's
parking row at ``l = -lane/2 - 1.3`` (on the sidewalk edge), the left one at
``1.5 lane + 1.3``; trees 2.2 m from the road edge, every place on a straight side (no corners,
none within 15 m of a stop, where the walkers cross).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .path import LoopPath
from .scene import FOLIAGE, VEHICLE, Quads, _box_quads, _u_offset

__all__ = ["FOLIAGE", "StreetLook", "street_quads", "street_look"]

TRUNK_ALBEDO = 0.18
CROWN = (2.6, 3.0)   # m, crown width (square) and height
CROWN_BOTTOM_M = 2.8  # m above the ground
PARKED_SIZE = (1.8, 1.5, 4.5)


@dataclass(frozen=True, eq=False)
class StreetLook:
    """How the ground and facades are shaded in a street (arrays: one row per tree)."""

    contrast: float            # 1, scale of the fine texture of road and facades
    repeated_windows: bool
    darkness: float            # 1, brightness lost in shadow (0: none)
    width_m: float             # m, the facades' shadow band on the ground
    sun_h: np.ndarray          # (2,) unit (x, z) towards the sun
    l_in: float                # m, lateral of the inner facades
    l_out: float               # m, lateral of the outer facades
    tree_xz: np.ndarray        # (T, 2) m, the trees' trunks

    def ground_shadow(self, nb, path: LoopPath, x, z, s, l, fp) -> np.ndarray:
        """Brightness factor in (0, 1] of ground points (x, z) (loop coords s, l; footprint fp)."""
        if self.darkness == 0:
            return np.ones_like(x)
        _, psi = path.at(s)
        left = np.stack([-np.cos(psi), np.sin(psi)], -1)
        toward = left @ self.sun_h             # > 0: the sun is beyond the left facades
        # the band's width varies +-50 % along the street (building heights), smooth edge 0.3 m
        w = self.width_m * np.abs(toward) * (1 + 0.5 * nb.octave(2, s * (1 / 23.0), 0.5 + 0 * s))
        d = np.where(toward > 0, l - (self.l_out - w), (self.l_in + w) - l)
        edge = np.maximum(0.3, fp)
        shade = np.clip(0.5 + d / edge, 0.0, 1.0)
        if len(self.tree_xz):
            # crown shadows: discs of 1.4 m radius, 3.5 m away from the sun, ragged edge
            c = self.tree_xz - 3.5 * self.sun_h
            r = np.full_like(x, np.inf)
            for cx, cz in c:
                np.minimum(r, np.hypot(x - cx, z - cz), out=r)
            rag = 0.35 * nb.octave(1, x * 2.5, z * 2.5)
            shade = np.maximum(shade, np.clip(0.5 + (1.4 + rag - r) / edge, 0.0, 1.0))
        return 1.0 - self.darkness * shade


def _tree(xz: np.ndarray, rng) -> Quads:
    """A trunk (a thin dark box) and a crown (a box with a bottom face, foliage texture)."""
    trunk = _box_quads(xz, 0.0, (0.3, CROWN_BOTTOM_M + 0.3, 0.3), VEHICLE, TRUNK_ALBEDO,
                       _u_offset(rng), 0, -1, roof=False)
    w, h = CROWN
    psi = float(rng.uniform(0, np.pi))
    crown = _box_quads(xz, psi, (w, h, w), FOLIAGE, float(rng.uniform(0.25, 0.45)),
                       _u_offset(rng), 0, -1, roof=False)
    lift = np.array([0.0, -CROWN_BOTTOM_M, 0.0])
    # the bottom face, seen from below: U x V points down (+y)
    c, s = np.cos(psi), np.sin(psi)
    e1, e2 = w * np.array([c, 0.0, -s]), w * np.array([s, 0.0, c])
    if np.cross(e1, e2)[1] < 0:
        e1, e2 = e2, e1
    p0 = np.array([xz[0], 0.0, xz[1]]) + lift - 0.5 * (e1 + e2)
    bottom = Quads(p0[None], e1[None], e2[None], np.array([FOLIAGE]), crown.albedo[:1],
                   crown.offset[:1], np.array([0]), np.array([-1]))
    crown = Quads(crown.P0 + lift, crown.U, crown.V, crown.material, crown.albedo,
                  crown.offset, crown.pattern, crown.obj)
    return Quads.concat([trunk, crown, bottom])


def _places(path: LoopPath, rng, spacing: float, per_100m: float, stops, lat: float):
    """(x, z), heading of the bays of one row that are taken (straights, away from stops)."""
    s = np.arange(spacing / 2, path.length, spacing) + rng.uniform(-0.2, 0.2) * spacing
    s = s[(rng.random(len(s)) < per_100m * spacing / 100.0)]
    # straights only (a bay's whole length), none within 15 m of a stop
    ok = np.all([path.curvature(np.mod(s + d, path.length)) == 0 for d in (-3, 0, 3)], 0)
    for st in stops:
        ok &= np.abs((s - st - 4.0 + path.length / 2) % path.length - path.length / 2) > 15.0
    s = s[ok]
    xz, psi = path.at(s, np.full(len(s), lat))
    return xz, psi


def street_quads(cfg, path: LoopPath) -> tuple[Quads, np.ndarray]:
    """The parked cars and trees of ``cfg.street`` (static quads), and the trees' (T, 2) xz."""
    st, lp = cfg.street, cfg.loop
    rng = np.random.default_rng([cfg.seed, 17])
    road_lo, road_hi = -lp.lane_width_m / 2 - 0.3, 1.5 * lp.lane_width_m + 0.3
    parts: list[Quads] = []
    if st.parked_cars_per_100m > 0:
        for lat in (road_lo - 1.0, road_hi + 1.0):
            xz, psi = _places(path, rng, 6.0, st.parked_cars_per_100m, cfg.drive.stops_m, lat)
            for p, h in zip(xz, psi):
                parts.append(_box_quads(p, float(h), PARKED_SIZE, VEHICLE,
                                        float(rng.uniform(0.15, 0.8)), _u_offset(rng), 0, -1))
    trees = np.zeros((0, 2))
    if st.trees_per_100m > 0:
        rows = []
        for lat in (road_lo - 2.2, road_hi + 2.2):
            xz, _ = _places(path, rng, 12.0, st.trees_per_100m, cfg.drive.stops_m, lat)
            rows.append(xz)
        trees = np.concatenate(rows) if rows else trees
        parts += [_tree(p, rng) for p in trees]
    if not parts:
        return Quads(*(np.zeros((0, 3)),) * 3, *(np.zeros(0, int), np.zeros(0),
                     np.zeros((0, 2)), np.zeros(0, int), np.zeros(0, int))), trees
    return Quads.concat(parts), trees


def street_look(cfg, sun: np.ndarray, tree_xz: np.ndarray) -> StreetLook | None:
    """The shading of ``cfg.street`` (None when it is all off: the demo's look)."""
    st, lp = cfg.street, cfg.loop
    if not st.active:
        return None
    sh = np.array([sun[0], sun[2]])
    sh = sh / max(np.linalg.norm(sh), 1e-9)
    return StreetLook(st.texture_contrast, st.repeated_windows, st.shadow_darkness,
                      st.shadow_width_m, sh, -(lp.lane_width_m / 2 + lp.sidewalk_m),
                      1.5 * lp.lane_width_m + lp.sidewalk_m, tree_xz)
