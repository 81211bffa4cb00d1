"""The front end: frames -> evidence (METHOD.md section 1, eq. 15-18; LIBVISO2's split).

Per frame k:

1. ``load``: rectified gray images (:meth:`Sequence.load`).
2. ``extract``: features, stereo matches, sub-pixel disparity, eq. 18 covariances
   (:func:`emse3_cli.features.extract_frame`); frame k-1's features are reused, so every image
   is processed once.
3. ``match``: quad matches k-1 -> k (:func:`emse3_cli.features.match_frames`), then the
   optional row test (:func:`emse3_cli.stereo.epipolar_gate`).
4. ``landmarks``: the disparity offset applied, the depth gate, the systematic disparity
   variance added and the triangulation with covariances (eq. 15-17,
   :func:`emse3_cli.stereo.landmarks_from_matches`): :func:`landmarks_at_offset`.

Steps 1-3 are shared by every tracker of a pass (:mod:`.passes`); step 4 depends on a tracker's
disparity offset and depth limit, so each tracker calls it (:mod:`.tracker`, which caches equal
results across trackers). No printing and no files here.
"""
from __future__ import annotations

import time

import numpy as np

from ..features import FrameFeatures, MatcherConfig, Prediction, extract_frame, match_frames
from ..offset import add_disparity_variance, apply_disparity_offset
from ..stereo import band_loss, epipolar_gate, landmarks_from_matches, vertical_disparity
from ..types import Landmarks, Matches, StereoCalib

__all__ = ["load_and_extract", "frame_counts", "match_pair", "depth_gate", "landmarks_at_offset",
           "rectification_summary"]


def load_and_extract(seq, i: int, config: MatcherConfig) -> tuple[FrameFeatures, float, float]:
    """Load and extract frame ``i`` of ``seq``: (features, load ms, extract ms)."""
    a = time.perf_counter()
    left, right = seq.load(i)
    b = time.perf_counter()
    f = extract_frame(left, right, seq.calib, config)
    return f, (b - a) * 1e3, (time.perf_counter() - b) * 1e3


def frame_counts(feat: FrameFeatures) -> dict:
    """A frame's feature counts and vertical disparity, the FrameRecord fields of the front end."""
    dy, dy_spread = vertical_disparity(feat.obs)
    return dict(n_left=feat.n_left, n_right=feat.n_right, n_stereo=len(feat),
                stereo_dy_px=dy, stereo_dy_spread_px=dy_spread)


def match_pair(prev: FrameFeatures, curr: FrameFeatures, config: MatcherConfig,
               prediction: Prediction | None) -> tuple[Matches, int | None]:
    """Quad matches k-1 -> k and, with ``config.epipolar_mad_k``, the quads off their row
    dropped: (matches, number dropped or None when the row test is off)."""
    raw = match_frames(prev, curr, config, prediction)
    if config.epipolar_mad_k is None:
        return raw, None
    on_row, _ = epipolar_gate(raw, config.epipolar_mad_k, config.epipolar_floor_px)
    return raw.subset(on_row), int((~on_row).sum())


def depth_gate(m: Matches, calib: StereoCalib, max_depth: float | None) -> Matches:
    """Drop quads whose depth f b / d at t-1 or t is beyond ``max_depth`` metres (None: keep)."""
    if max_depth is None or len(m) == 0:
        return m
    d_min = calib.f * calib.baseline / max_depth
    keep = ((m.prev[:, 0] - m.prev[:, 2]) > d_min) & ((m.curr[:, 0] - m.curr[:, 2]) > d_min)
    return m.subset(keep)


def landmarks_at_offset(raw: Matches, offset_px: float, var_sys: float, calib: StereoCalib,
                        max_depth: float | None, min_disparity_px: float,
                        bias_correction: bool) -> tuple[Matches, Matches, Landmarks | None]:
    """A tracker's landmarks from the raw quads: the disparity offset ``offset_px`` applied
    (quads below ``min_disparity_px`` dropped), the depth gate, the systematic disparity variance
    ``var_sys`` (px²) added to x_r, then triangulated (eq. 15-17).

    Returns (matches with the offset, the same with the added variance, landmarks or None when
    no quad is left); the two match sets have the landmarks' rows.
    """
    matches = depth_gate(apply_disparity_offset(raw, offset_px, min_disparity_px), calib,
                         max_depth)
    m_est = add_disparity_variance(matches, var_sys)   # the offset update: raw noise
    lms = landmarks_from_matches(m_est, calib, bias_correction) if len(m_est) else None
    return matches, m_est, lms


def rectification_summary(frames, matcher) -> dict:
    """report.json's ``rectification``: the vertical disparity y_l - y_r of the stereo matches
    (:func:`emse3_cli.stereo.vertical_disparity`), the median over frames of each frame's median
    and spread (px), the share of true matches the epipolar band ``matcher.epipolar_band_px``
    loses at those (:func:`emse3_cli.stereo.band_loss`), and the share of quads the row test
    dropped (:func:`emse3_cli.stereo.epipolar_gate`, ``matcher.epipolar_mad_k``; None when
    off). None figures when no frame had enough matches."""
    band_px = matcher.epipolar_band_px
    dy = np.array([f.stereo_dy_px for f in frames], dtype=float)
    sp = np.array([f.stereo_dy_spread_px for f in frames], dtype=float)
    ok = np.isfinite(dy) & np.isfinite(sp)
    rejected = sum(f.n_epipolar_rejected for f in frames)
    quads = rejected + sum(f.n_matches for f in frames)
    out = {"vertical_disparity_px": None, "vertical_disparity_spread_px": None,
           "epipolar_band_px": float(band_px), "frames": int(ok.sum()), "band_loss_share": None,
           "epipolar_mad_k": matcher.epipolar_mad_k,
           "epipolar_rejected_share": (rejected / quads if matcher.epipolar_mad_k is not None
                                       and quads else None)}
    if ok.any():
        med, spread = float(np.median(dy[ok])), float(np.median(sp[ok]))
        out.update(vertical_disparity_px=med, vertical_disparity_spread_px=spread,
                   band_loss_share=band_loss(med, spread, band_px))
    return out
