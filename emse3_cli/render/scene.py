"""The 3-D scene: textured planar quads, static (ground, facades, far ring) and moving (boxes).

A quad is the parallelogram ``P0 + a U + b V`` for a, b in [0, 1] (world frame, m; x east, y
down, z north). ``U`` runs along the surface's horizontal texture axis, ``V`` along its second
axis (up for walls), and ``U x V`` points out of the visible side. Surface coordinates for
texturing are ``(a |U|, b |V|)`` in metres; the ground uses world (x, z) and loop coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import MovingObject, RenderConfig
from .path import Drive, LoopPath, heading_matrix

__all__ = ["Quads", "Scene", "build_scene", "GROUND", "FACADE", "VEHICLE", "PERSON", "FOLIAGE",
           "OBJECT_SIZES", "BRICKS", "WINDOWS", "ADVERT"]

GROUND, FACADE, VEHICLE, PERSON = 0, 1, 2, 3
FOLIAGE = 4     # tree crowns (street.py, the hard preset)
#: (width across, height, length along the heading), m
OBJECT_SIZES = {"car": (1.8, 1.5, 4.5), "truck": (2.5, 3.5, 10.0), "pedestrian": (0.6, 1.8, 0.4)}
#: texture pattern bits (ADVERT: a lorry's printed sides and back, rich in features)
BRICKS, WINDOWS, ADVERT = 1, 2, 4


@dataclass(frozen=True, eq=False)
class Quads:
    """Q quads and their texture parameters (arrays of length Q)."""

    P0: np.ndarray        # (Q, 3) m
    U: np.ndarray         # (Q, 3) m
    V: np.ndarray         # (Q, 3) m
    material: np.ndarray  # (Q,) int: GROUND | FACADE | VEHICLE | PERSON
    albedo: np.ndarray    # (Q,) 1, base reflectance
    offset: np.ndarray    # (Q, 2) m, texture offset (decorrelates surfaces)
    pattern: np.ndarray   # (Q,) int, BRICKS | WINDOWS bits
    obj: np.ndarray       # (Q,) int, moving object index, -1 for the static scene

    def __len__(self) -> int:
        return len(self.P0)

    @staticmethod
    def concat(parts: list["Quads"]) -> "Quads":
        parts = [p for p in parts if len(p)]
        return Quads(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in ("P0", "U", "V", "material", "albedo", "offset", "pattern",
                                 "obj")))


def _box_quads(center: np.ndarray, psi: float, size, material: int, albedo: float,
               offset: np.ndarray, pattern: int, obj: int, roof: bool = True) -> Quads:
    """The 4 walls (and roof) of a box standing on the ground.

    center : (x, z) of the footprint's centre; psi : heading of the box's length axis (rad);
    size : (width across, height, length along psi), m.
    """
    w, h, ln = size
    R = heading_matrix(psi)                 # columns right, down, forward
    right, fwd = R[:, 0], R[:, 2]
    c = np.array([center[0], 0.0, center[1]])
    up = np.array([0.0, -h, 0.0])
    hw, hl = w / 2, ln / 2
    # bottom corners, counter-clockwise seen from above (so U x V points outwards)
    corners = [c + hw * right - hl * fwd, c + hw * right + hl * fwd,
               c - hw * right + hl * fwd, c - hw * right - hl * fwd]
    P0, U, V = [], [], []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        P0.append(a)
        U.append(b - a)
        V.append(up)
    # check the orientation once (outward normal) and flip the winding if needed
    n = np.cross(U[0], V[0])
    mid = P0[0] + 0.5 * U[0]
    if np.dot(n, mid - c) < 0:
        P0 = [p + u for p, u in zip(P0, U)]
        U = [-u for u in U]
    if roof:
        a = corners[0] + up
        P0.append(a)
        e1, e2 = corners[1] - corners[0], corners[3] - corners[0]
        if np.cross(e1, e2)[1] > 0:      # roof normal must point up (-y)
            e1, e2 = e2, e1
        U.append(e1)
        V.append(e2)
    q = len(P0)
    return Quads(np.array(P0), np.array(U), np.array(V), np.full(q, material),
                 np.full(q, albedo), np.tile(offset, (q, 1)), np.full(q, pattern),
                 np.full(q, obj))


def _u_offset(rng) -> np.ndarray:
    """A random texture offset along U (V stays 0: for walls sv is the height above ground)."""
    return np.array([rng.uniform(0, 100), 0.0])


def _facade_row(path: LoopPath, rng, side_start_s: float, lo: float, hi: float, face_l: float,
                outward: float, cfg: RenderConfig, skip: list[tuple[float, float]]) -> list[Quads]:
    """Buildings along a straight side: along-coordinates [lo, hi] m from the side's start,
    facade at lateral ``face_l``, the box extending ``outward`` (+1 left, -1 right)."""
    c = cfg.city
    (p0,), (psi,) = path.at(np.array([side_start_s]))
    fwd = np.array([np.sin(psi), np.cos(psi)])
    left = np.array([-np.cos(psi), np.sin(psi)])
    start = p0 + face_l * left
    out = []
    x = lo
    while x < hi:
        w = rng.uniform(*c.building_width_m)
        g = rng.uniform(*c.gap_m)
        x1 = min(x + w, hi)
        mid = 0.5 * (x + x1)
        if not any(a <= mid <= b for a, b in skip) and x1 - x > 2.0:
            h = rng.uniform(*c.building_height_m)
            centre = start + mid * fwd + outward * left * c.building_depth_m / 2
            pat = (BRICKS if rng.random() < 0.5 else 0) | (WINDOWS if rng.random()
                                                            < c.window_share else 0)
            out.append(_box_quads(centre, psi, (c.building_depth_m, h, x1 - x), FACADE,
                                  rng.uniform(0.3, 0.75), _u_offset(rng), pat, -1,
                                  roof=False))
        x = x1 + g
    return out


@dataclass(frozen=True, eq=False)
class Scene:
    """The static quads, the moving objects and the loop; ``quads_at(t)`` for one instant."""

    cfg: RenderConfig
    path: LoopPath
    drive: Drive
    static: Quads
    objects: tuple[MovingObject, ...]
    object_albedo: np.ndarray   # (M,)
    object_offset: np.ndarray   # (M, 2)

    def object_poses(self, t: float) -> list[tuple[np.ndarray, float] | None]:
        """(centre (x, z), heading) of every moving object at time t (s), None when absent."""
        out = []
        for o in self.objects:
            if not o.t_start_s <= t <= o.t_end_s:
                out.append(None)
                continue
            if o.follow_gap_m is not None:
                s_ego = float(np.interp(t, self.drive.t, self.drive.s))
                gap = o.follow_gap_m * (1 + 0.3 * np.sin(2 * np.pi * s_ego / 60.0))
                s, lat = s_ego + gap, o.lateral_m
            else:
                tau = max(t - o.t_move_s, 0.0)
                s = o.s0_m + o.speed_mps * tau
                lat = o.lateral_m + o.lateral_mps * tau
            xz, psi = self.path.at(np.array([s]), np.array([lat]))
            heading = float(psi[0]) + (np.pi if o.speed_mps < 0 else 0.0)
            if o.lateral_mps != 0 and o.speed_mps == 0 and o.follow_gap_m is None:
                heading = float(psi[0]) - np.sign(o.lateral_mps) * np.pi / 2
            out.append((xz[0], heading))
        return out

    def quads_at(self, t: float) -> Quads:
        """All quads at time t (s): the static scene and the moving objects where they are."""
        parts = [self.static]
        for i, pose in enumerate(self.object_poses(t)):
            if pose is None:
                continue
            o = self.objects[i]
            mat = PERSON if o.kind == "pedestrian" else VEHICLE
            parts.append(_box_quads(pose[0], pose[1], OBJECT_SIZES[o.kind], mat,
                                    float(self.object_albedo[i]), self.object_offset[i],
                                    ADVERT if o.kind == "truck" else 0, i))
        return Quads.concat(parts)


def _traffic(cfg: RenderConfig, drive: Drive, rng) -> list[MovingObject]:
    tr = cfg.traffic
    lane = cfg.loop.lane_width_m
    L = drive.loop_length
    objs: list[MovingObject] = []
    if tr.lead_car:
        objs.append(MovingObject("car", follow_gap_m=tr.lead_gap_m))
    for k in range(tr.oncoming_cars):
        objs.append(MovingObject("car", s0_m=float((k + rng.uniform(0, 0.8)) * L
                                                   / max(tr.oncoming_cars, 1)),
                                 speed_mps=-tr.oncoming_mps * rng.uniform(0.8, 1.2),
                                 lateral_m=lane))
    stops = list(zip(cfg.drive.stops_m, drive.stop_times))
    for k in range(tr.crossing_pedestrians if stops else 0):
        s_stop, t_stop = stops[k % len(stops)]
        j = k // len(stops)
        t0 = t_stop - 2.0 + 0.8 * j
        v = rng.uniform(1.1, 1.7)       # m/s, each at its own pace
        l0 = -lane / 2 - 2.0
        objs.append(MovingObject("pedestrian", s0_m=s_stop + 8.0 + 1.2 * j, lateral_m=l0,
                                 lateral_mps=v, t_move_s=t0, t_end_s=t0 + 10.0))
    return objs + list(tr.extra)


def build_scene(cfg: RenderConfig) -> Scene:
    """The deterministic scene of ``cfg`` (same seed, same scene)."""
    from .path import drive_loop
    rng = np.random.default_rng([cfg.seed, 7])
    path = LoopPath.from_config(cfg.loop)
    drive = drive_loop(path, cfg.drive, cfg.camera.height_m, cfg.seed)
    lp = cfg.loop
    a, b, R = path.a, path.b, path.R
    l_in = -(lp.lane_width_m / 2 + lp.sidewalk_m)
    l_out = 1.5 * lp.lane_width_m + lp.sidewalk_m
    L = path.length
    parts: list[Quads] = []
    # ground: one quad under everything (texture from world and loop coordinates)
    ext = max(a, b) + R + cfg.city.far_distance_m + 80.0
    parts.append(Quads(np.array([[-ext, 0.0, -ext]]), np.array([[2 * ext, 0.0, 0.0]]),
                       np.array([[0.0, 0.0, 2 * ext]]), np.array([GROUND]), np.array([0.45]),
                       np.array([[-ext, -ext]]), np.array([0]), np.array([-1])))
    # (its texture offset makes its surface coordinates the world x and z)
    assert np.cross(parts[0].U[0], parts[0].V[0])[1] < 0   # faces up
    # the four straight sides: (start s, straight length)
    q = np.pi * R / 2
    sides = [(-b, 2 * b), (b + q, 2 * a), (b + 2 * q + 2 * a, 2 * b), (3 * b + 3 * q + 2 * a, 2 * a)]
    squares = rng.uniform(0, L, cfg.city.open_squares)
    for s0, ln in sides:
        s0 = s0 % L
        # open squares on this side's outer row, in along-coordinates
        skip = [(x - cfg.city.square_m / 2, x + cfg.city.square_m / 2)
                for x in ((sq - s0) % L for sq in squares) if x <= ln + R]
        parts += _facade_row(path, rng, s0, 0.0, ln, l_in, -1.0, cfg, [])
        parts += _facade_row(path, rng, s0, -R - l_out, ln + R + l_out, l_out, 1.0, cfg, skip)
    # inner corner buildings: inside the corner arc, faces (R + l_in) / sqrt 2 from its centre
    d = 0.95 * (R + l_in) / np.sqrt(2)
    for sx, sz in ((-1, 1), (1, 1), (1, -1), (-1, -1)):
        half = 5.0
        centre = np.array([sx * (a - d + half), sz * (b - d + half)])
        parts.append(_box_quads(centre, 0.0, (2 * half, rng.uniform(*cfg.city.building_height_m),
                                              2 * half), FACADE, rng.uniform(0.3, 0.75),
                                _u_offset(rng), WINDOWS, -1, roof=False))
    # far ring: big boxes beyond the outer facades (depths up to ~100 m through the squares)
    for s in rng.uniform(0, L, cfg.city.far_buildings):
        (xz,), (psi,) = path.at(np.array([s]), np.array([cfg.city.far_distance_m
                                                          + rng.uniform(0, 20)]))
        parts.append(_box_quads(xz, float(psi), (15.0, rng.uniform(15, 40), rng.uniform(15, 40)),
                                FACADE, rng.uniform(0.3, 0.75), _u_offset(rng), WINDOWS,
                                -1, roof=False))
    objs = tuple(_traffic(cfg, drive, rng))
    return Scene(cfg, path, drive, Quads.concat(parts), objs,
                 rng.uniform(0.25, 0.8, len(objs)), np.stack([_u_offset(rng) for _ in objs]) if objs else np.zeros((0, 2)))
