"""Figures of ``emse3 run``: the top view of a trajectory.

:func:`trajectory_top_view` draws with OpenCV (already loaded by the front end): importing
matplotlib and drawing one figure costs 0.7-1.4 s of wall and CPU time, more than the whole frame
loop of a short clip in the fast mode (issue 11), and ``run`` writes this figure every time.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..io.output import atomic_write_bytes

__all__ = ["trajectory_top_view"]

# BGR colours of the matplotlib defaults used elsewhere (tab: blue, green, red, orange)
_BLUE, _GREEN, _RED, _ORANGE = (180, 119, 31), (44, 160, 44), (40, 39, 214), (14, 127, 255)
_BLACK, _GRID, _WHITE = (0, 0, 0), (225, 225, 225), (255, 255, 255)
_W, _H = 760, 720                       # px, the figure
_L, _R, _T, _B = 78, 18, 40, 56         # px, margins: left (tick labels), right, title, bottom


def _nice_step(span: float, n: int = 6) -> float:
    """A 1-2-5 tick step giving about ``n`` ticks over ``span`` (> 0)."""
    raw = span / n
    e = 10.0 ** math.floor(math.log10(raw))
    return next(m * e for m in (1.0, 2.0, 5.0, 10.0) if m * e >= raw)


def _tick_label(v: float, step: float) -> str:
    digits = max(0, -int(math.floor(math.log10(step)))) if step < 1 else 0
    return f"{v:.{digits}f}"


def _dashed(img, pts: np.ndarray, color, thickness: int, on: float = 9.0, off: float = 6.0):
    """A dashed polyline through pts (N, 2) px."""
    import cv2
    if len(pts) < 2:
        return
    seg = np.diff(pts, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    s = np.concatenate([[0.0], np.cumsum(length)])
    if s[-1] <= 0:
        return
    starts = np.arange(0.0, s[-1], on + off)
    for a in starts:                    # one short segment per dash (a few hundred at most)
        b = min(a + on, s[-1])
        q = np.stack([np.interp(np.linspace(a, b, 6), s, pts[:, k]) for k in (0, 1)], axis=1)
        cv2.polylines(img, [np.round(q * 16).astype(np.int32)], False, color, thickness,
                      cv2.LINE_AA, shift=4)


def trajectory_top_view(poses: np.ndarray, path: str | Path, gt: np.ndarray | None = None,
                        bridged: np.ndarray | None = None, title: str = "") -> None:
    """Top view (x right, z forward: the ground plane of a forward-looking camera) of poses.

    Equal scale on both axes, a metre grid with 1-2-5 ticks, the ground truth dashed, start
    (circle), end (square) and bridged frames (crosses) marked, a legend; PNG written atomically.

    Parameters
    ----------
    poses : array, shape (N, 4, 4)   estimated T_world_cam, metres (world = camera 0)
    path : str or Path   PNG written
    gt : array, shape (N, 4, 4), optional   ground truth in the same world frame
    bridged : array of bool, shape (N,), optional   frames bridged by the prediction (marked)
    title : str
    """
    import cv2
    P = np.asarray(poses, float)[:, [0, 2], 3]
    G = None if gt is None else np.asarray(gt, float)[:, [0, 2], 3]
    allp = P if G is None else np.concatenate([P, G])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if len(allp) == 0:
        allp = np.zeros((1, 2))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = max(float((hi - lo).max()), 1.0) * 1.08
    pw, ph = _W - _L - _R, _H - _T - _B
    scale = min(pw, ph) / span                           # px per metre, both axes
    centre = 0.5 * (lo + hi)
    half = np.array([pw, ph]) / (2 * scale)              # metres shown either side of the centre
    x0, x1 = centre[0] - half[0], centre[0] + half[0]
    z0, z1 = centre[1] - half[1], centre[1] + half[1]

    def px(q):                                           # metres (N, 2) -> px (N, 2)
        q = np.asarray(q, float).reshape(-1, 2)
        return np.stack([_L + (q[:, 0] - x0) * scale, _T + (z1 - q[:, 1]) * scale], axis=1)

    img = np.full((_H, _W, 3), 255, np.uint8)
    font, fs = cv2.FONT_HERSHEY_SIMPLEX, 0.42
    step = _nice_step(max(x1 - x0, z1 - z0))
    for v in np.arange(math.ceil(x0 / step) * step, x1, step):
        u = int(round(px([[v, z0]])[0, 0]))
        cv2.line(img, (u, _T), (u, _T + ph), _GRID, 1)
        t = _tick_label(v, step)
        (tw, _), _ = cv2.getTextSize(t, font, fs, 1)
        cv2.putText(img, t, (u - tw // 2, _T + ph + 16), font, fs, _BLACK, 1, cv2.LINE_AA)
    for v in np.arange(math.ceil(z0 / step) * step, z1, step):
        w = int(round(px([[x0, v]])[0, 1]))
        cv2.line(img, (_L, w), (_L + pw, w), _GRID, 1)
        t = _tick_label(v, step)
        (tw, th), _ = cv2.getTextSize(t, font, fs, 1)
        cv2.putText(img, t, (_L - tw - 6, w + th // 2), font, fs, _BLACK, 1, cv2.LINE_AA)
    cv2.rectangle(img, (_L, _T), (_L + pw, _T + ph), _BLACK, 1)
    xl = "x (m, right)"
    (tw, _), _ = cv2.getTextSize(xl, font, 0.5, 1)
    cv2.putText(img, xl, (_L + (pw - tw) // 2, _H - 14), font, 0.5, _BLACK, 1, cv2.LINE_AA)
    zl = "z (m, forward)"
    (tw, th), _ = cv2.getTextSize(zl, font, 0.5, 1)
    lab = np.full((th + 8, tw + 4, 3), 255, np.uint8)
    cv2.putText(lab, zl, (2, th + 2), font, 0.5, _BLACK, 1, cv2.LINE_AA)
    lab = cv2.rotate(lab, cv2.ROTATE_90_COUNTERCLOCKWISE)
    r0 = _T + (ph - lab.shape[0]) // 2
    img[r0:r0 + lab.shape[0], 4:4 + lab.shape[1]] = lab
    if title:
        (tw, _), _ = cv2.getTextSize(title, font, 0.5, 1)
        cv2.putText(img, title, (max(4, (_W - tw) // 2), 26), font, 0.5, _BLACK, 1, cv2.LINE_AA)

    plot = img[_T:_T + ph, _L:_L + pw]                   # a view: drawing clips to the axes
    off = np.array([_L, _T], float)
    legend = []
    if G is not None:
        _dashed(plot, px(G) - off, _BLACK, 1)
        legend.append(("ground truth", "dash", _BLACK))
    q = np.round((px(P) - off) * 16).astype(np.int32)
    cv2.polylines(plot, [q], False, _BLUE, 2, cv2.LINE_AA, shift=4)
    legend.append(("emse3", "line", _BLUE))
    s, e = np.round(px(P[[0, -1]]) - off).astype(int)
    cv2.circle(plot, tuple(int(v) for v in s), 5, _GREEN, -1, cv2.LINE_AA)
    legend.append(("start", "circle", _GREEN))
    cv2.rectangle(plot, (int(e[0]) - 4, int(e[1]) - 4), (int(e[0]) + 4, int(e[1]) + 4), _RED, -1)
    legend.append(("end", "square", _RED))
    if bridged is not None and np.any(bridged):
        for b in np.round(px(P[np.asarray(bridged, bool)]) - off).astype(int):
            cv2.drawMarker(plot, (int(b[0]), int(b[1])), _ORANGE, cv2.MARKER_TILTED_CROSS, 10, 2)
        legend.append(("bridged frame", "cross", _ORANGE))

    lw, lh = 150, 18 * len(legend) + 8                   # legend box, top left of the axes
    cv2.rectangle(plot, (8, 8), (8 + lw, 8 + lh), _WHITE, -1)
    cv2.rectangle(plot, (8, 8), (8 + lw, 8 + lh), (190, 190, 190), 1)
    for i, (name, kind, col) in enumerate(legend):
        y = 8 + 14 + 18 * i
        if kind == "line":
            cv2.line(plot, (16, y - 4), (44, y - 4), col, 2, cv2.LINE_AA)
        elif kind == "dash":
            cv2.line(plot, (16, y - 4), (26, y - 4), col, 1, cv2.LINE_AA)
            cv2.line(plot, (33, y - 4), (44, y - 4), col, 1, cv2.LINE_AA)
        elif kind == "circle":
            cv2.circle(plot, (30, y - 4), 5, col, -1, cv2.LINE_AA)
        elif kind == "square":
            cv2.rectangle(plot, (26, y - 8), (34, y), col, -1)
        else:
            cv2.drawMarker(plot, (30, y - 4), col, cv2.MARKER_TILTED_CROSS, 10, 2)
        cv2.putText(plot, name, (52, y), font, fs, _BLACK, 1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{path}: the top view could not be encoded as PNG")
    atomic_write_bytes(path, png.tobytes())
