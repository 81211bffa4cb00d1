"""Descriptor features (SIFT, ORB): detect on both images, match by descriptors (METHOD.md section 1).

Matching rules
--------------
* Stereo (one frame): candidates are restricted to the epipolar band |y_l - y_r| <= band and to
  min_disparity <= x_l - x_r <= max_disparity *before* the descriptor search (a sparse candidate
  mask built from the y-sorted right features, then a masked k-NN in OpenCV's ``batchDistance``).
  A match must pass the descriptor-distance threshold and Lowe's ratio test in both directions and
  be the mutual best (left-right consistency). x_r is then refined to sub-pixel
  (:mod:`emse3_cli.features.subpixel`) and eq. 18 covariances attached with the keypoint sizes
  (:mod:`emse3_cli.features.covariance`).
* ``stereo_search="lk"``: SIFT/ORB on the left image only; the right point by the fast mode's
  LK along the row and the ZNCC refinement (:func:`_extract_left_lk`). Faster, not as accurate
  on every clip (README).
* Temporal (left images of t-1 and t): the same mutual-best + two-sided ratio test on the left
  descriptors of the stereo matches (back-and-forth consistency), optionally gated by the image
  displacement.
* SIFT reports one location several times with different orientations. Keypoints at the same
  location form a *group*; the second-best neighbour of the ratio test is the best one outside
  the best neighbour's group, and quads are made unique per group (see :func:`match_descriptors`).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from ..types import Matches
from .common import DETECTORS, MatcherConfig, _Detector, _empty_frame
from .types import FrameFeatures, Prediction
from .covariance import grammian_at, grammian_covariance
from .klt import lk_stereo, track_images
from .subpixel import refine_disparity

__all__ = ["extract_descriptors", "match_descriptors"]


def _location_groups(pts: np.ndarray) -> np.ndarray:
    """Group id per point; points at the same location (to 1e-3 px) share an id. (N, 2) -> (N,)."""
    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    key = np.round(np.asarray(pts, dtype=np.float64) * 1e3).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    return inv.reshape(-1)


def _knn(q: np.ndarray, t: np.ndarray, det: _Detector, k: int,
         mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Masked k nearest neighbours of each query descriptor among the train descriptors.

    Returns dist (Nq, k) float64 (inf where fewer than k allowed candidates) and idx (Nq, k)
    int64 (-1 there).
    """
    if len(q) == 0 or len(t) == 0:
        return np.full((len(q), k), np.inf), np.full((len(q), k), -1, dtype=np.int64)
    kk = min(k, len(t))
    kwargs = {} if mask is None else {"mask": mask}
    dist, idx = cv2.batchDistance(q, t, det.dist_dtype, normType=det.norm, K=kk, **kwargs)
    dist = dist.astype(np.float64)
    idx = idx.astype(np.int64)
    dist[idx < 0] = np.inf
    if kk < k:
        dist = np.pad(dist, ((0, 0), (0, k - kk)), constant_values=np.inf)
        idx = np.pad(idx, ((0, 0), (0, k - kk)), constant_values=-1)
    return dist, idx


def _best_with_ratio(dist: np.ndarray, idx: np.ndarray, groups_t: np.ndarray, ratio: float,
                     max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    """Best neighbour per query and whether it passes the threshold and the ratio test.

    The second-best distance is the best one whose train feature lies outside the best one's
    location group (duplicated SIFT orientations are not competitors). (Nq, k) -> (Nq,), (Nq,).
    """
    best = idx[:, 0]
    d1 = dist[:, 0]
    if len(groups_t) == 0:
        return best, np.zeros(len(best), dtype=bool)
    g = np.where(idx >= 0, groups_t[np.maximum(idx, 0)], -1)
    other = (g != g[:, :1]) & (idx >= 0)
    other[:, 0] = False
    d2 = np.where(other, dist, np.inf).min(axis=1)
    ok = (best >= 0) & (d1 <= max_dist) & (d1 < ratio * d2)
    return best, ok


def _mutual_matches(dq: np.ndarray, dt: np.ndarray, mask: np.ndarray | None,
                    groups_q: np.ndarray, groups_t: np.ndarray, det: _Detector,
                    config: MatcherConfig, k: int = 4, mask_t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual-best matches passing the distance threshold and the ratio test in both directions.

    Parameters
    ----------
    dq, dt : array, shape (Nq, D), (Nt, D)   query and train descriptors
    mask : array of uint8, shape (Nq, Nt) or None   allowed pairs (1) for the search
    mask_t : array of uint8, shape (Nt, Nq), optional   ``mask.T`` in C order, if at hand
    groups_q, groups_t : array of int, shape (Nq,), (Nt,)   location groups

    Returns
    -------
    iq, it : array of int, shape (M,)   matched query and train indices
    dist : array, shape (M,)            their descriptor distances
    """
    fd, fi = _knn(dq, dt, det, k, mask)
    if mask is not None and mask_t is None:
        mask_t = np.ascontiguousarray(mask.T)
    bd, bi = _knn(dt, dq, det, k, mask_t)
    thr = config.descriptor_threshold
    fbest, fok = _best_with_ratio(fd, fi, groups_t, config.ratio, thr)
    bbest, bok = _best_with_ratio(bd, bi, groups_q, config.ratio, thr)
    iq = np.nonzero(fok)[0]
    it = fbest[iq]
    keep = bok[it] & (bbest[it] == iq)
    iq, it = iq[keep], it[keep]
    return iq, it, fd[iq, 0]



def _detect(det: _Detector, config: MatcherConfig, img: np.ndarray):
    """Keypoints of one image -> (pts (N, 2) float64, sizes (N,), desc (N, D))."""
    if min(img.shape) < config.min_image_size_px or int(img.max()) == int(img.min()):
        return (np.zeros((0, 2)), np.zeros(0), np.zeros((0, det.desc_dim), det.desc_dtype))
    scale = config.sift_detect_scale if config.detector == "sift" else 1.0
    src = img if scale == 1.0 else cv2.resize(
        img, (max(1, round(img.shape[1] * scale)), max(1, round(img.shape[0] * scale))),
        interpolation=cv2.INTER_AREA)
    kps, desc = det.create(config).detectAndCompute(src, None)
    if desc is None or len(kps) == 0:
        return (np.zeros((0, 2)), np.zeros(0), np.zeros((0, det.desc_dim), det.desc_dtype))
    pts = cv2.KeyPoint_convert(kps).astype(np.float64).reshape(-1, 2)
    # cv2 exposes KeyPoint.size only per object: one attribute read each (no array accessor).
    sizes = np.fromiter((kp.size for kp in kps), dtype=np.float64, count=len(kps))
    if config.detector == "sift":
        # OpenCV's SIFT reports every point 0.25 px right of and below its true position in the
        # image it is given: its first octave is the image doubled by cv2.resize, whose pixel u
        # sits at u / 2 - 0.25 (pixel centres: x = (x' + 0.5) W / W' - 0.5), and a point found
        # at u is reported at u / 2 (opencv/opencv#23123). Left uncorrected, the shift is common
        # to both images and every frame: disparities keep, but every bearing turns by 0.25 / f
        # rad about the image axes, so every motion comes out conjugated by that rotation and
        # the trajectory turned by it about its start (position errors of 0.25 / f times the
        # distance from the start: 3.5e-4 on KITTI, f = 718 px).
        # Here the points move to their true positions, in the small image pt - 0.25 and in the
        # given image (pt + 0.25) W / W' - 0.5 (cv2.resize's centres again): pt - 0.25 at scale 1.
        sx, sy = img.shape[1] / src.shape[1], img.shape[0] / src.shape[0]
        pts = (pts + 0.25) * (sx, sy) - 0.5
        sizes *= sx                      # in image px (KeyPoint.size is in the small image's)
    if config.detector == "orb" and config.orb_subpixel_radius_px > 0:
        # ORB keypoints sit on the pixel grid of their pyramid level: refine them to sub-pixel
        # corner positions (the temporal and stereo geometry need it; SIFT is sub-pixel already)
        r = int(config.orb_subpixel_radius_px)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 0.01)
        ref = cv2.cornerSubPix(img, pts.astype(np.float32).reshape(-1, 1, 2), (r, r), (-1, -1),
                               crit).reshape(-1, 2).astype(np.float64)
        moved = np.linalg.norm(ref - pts, axis=1) <= r  # keep the refinement only within the window
        pts = np.where(moved[:, None], ref, pts)
    return pts, sizes, np.ascontiguousarray(desc, dtype=det.desc_dtype)


def _stereo_mask(pl: np.ndarray, pr: np.ndarray, band: float, dmin: float,
                 dmax: float) -> tuple[np.ndarray, np.ndarray]:
    """Allowed stereo pairs as (Nl, Nr) and (Nr, Nl) uint8 masks, built sparsely (y-sorted)."""
    nl, nr = len(pl), len(pr)
    mask = np.zeros((nl, nr), dtype=np.uint8)
    mask_t = np.zeros((nr, nl), dtype=np.uint8)
    if nl == 0 or nr == 0:
        return mask, mask_t
    order = np.argsort(pr[:, 1], kind="stable")
    ys = pr[order, 1]
    lo = np.searchsorted(ys, pl[:, 1] - band, side="left")
    hi = np.searchsorted(ys, pl[:, 1] + band, side="right")
    cnt = hi - lo
    total = int(cnt.sum())
    if total == 0:
        return mask, mask_t
    i = np.repeat(np.arange(nl), cnt)
    start = np.cumsum(cnt) - cnt
    j = order[lo[i] + np.arange(total) - start[i]]
    d = pl[i, 0] - pr[j, 0]
    keep = (d >= dmin) & (d <= dmax)
    mask[i[keep], j[keep]] = 1
    mask_t[j[keep], i[keep]] = 1
    return mask, mask_t



def _stereo_cov(L: np.ndarray, R: np.ndarray, obs: np.ndarray, size_l: np.ndarray,
                size_r: np.ndarray, config: MatcherConfig) -> np.ndarray:
    """Eq. 18 covariances (K, 2, 2, 2) px^2 of stereo observations obs (K, 4) with the feature
    sizes (K,) of the left and right points; one normalisation per frame (left and right pooled)."""
    r = config.grammian_radius_px
    G = np.concatenate([grammian_at(L, obs[:, 0:2], r), grammian_at(R, obs[:, 2:4], r)])
    cov = grammian_covariance(G, np.concatenate([size_l, size_r]), config.feature_sigma_px,
                              config.grammian_min_eig_ratio)
    k = len(obs)
    return np.stack([cov[:k], cov[k:]], axis=1)


def extract_descriptors(L: np.ndarray, R: np.ndarray, config: MatcherConfig,
                        t0: float) -> FrameFeatures:
    """SIFT / ORB features of one grey stereo pair (see :func:`emse3_cli.features.extract_frame`).

    L, R : array of uint8, shape (H, W)   checked grey images; t0 : perf_counter at the start.
    """
    det = DETECTORS[config.detector]
    if config.stereo_search == "lk":
        return _extract_left_lk(L, R, config, t0)
    if config.parallel_detect:
        with ThreadPoolExecutor(max_workers=2) as ex:
            fl = ex.submit(_detect, det, config, L)
            fr = ex.submit(_detect, det, config, R)
            (pl, sl, dl), (pr, sr, dr) = fl.result(), fr.result()
    else:
        pl, sl, dl = _detect(det, config, L)
        pr, sr, dr = _detect(det, config, R)
    t1 = time.perf_counter()
    timings = {"detect": (t1 - t0) * 1e3}

    # stereo matching in the band; raw keypoint disparities get the sub-pixel search as margin
    margin = float(config.subpixel_search_px) if config.subpixel else 0.0
    mask, mask_t = _stereo_mask(pl, pr, config.epipolar_band_px,
                        max(config.min_disparity_px - margin, 1e-3),
                        config.max_disparity_px + margin)
    il, ir, _ = _mutual_matches(dl, dr, mask, _location_groups(pl), _location_groups(pr),
                                det, config, mask_t=mask_t)
    obs = np.concatenate([pl[il], pr[ir]], axis=1) if len(il) else np.zeros((0, 4))
    t2 = time.perf_counter()
    timings["stereo"] = (t2 - t1) * 1e3

    keep = np.ones(len(obs), dtype=bool)
    if config.subpixel and len(obs):
        Lf = L.astype(np.float32)
        Rf = R.astype(np.float32)
        xr, z, ok = refine_disparity(Lf, Rf, obs, config.subpixel_patch_radius_px,
                                     config.subpixel_search_px, config.subpixel_iterations)
        obs = obs.copy()
        obs[:, 2] = xr
        keep = ok & (z >= config.subpixel_min_zncc)
    disp = obs[:, 0] - obs[:, 2]
    keep &= (disp >= config.min_disparity_px) & (disp <= config.max_disparity_px)
    obs, il, ir = obs[keep], il[keep], ir[keep]
    t3 = time.perf_counter()
    timings["subpixel"] = (t3 - t2) * 1e3
    if len(obs) == 0:
        timings["covariance"] = 0.0
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return _empty_frame(det, len(pl), len(pr), timings)

    cov = _stereo_cov(L, R, obs, sl[il], sr[ir], config)
    t4 = time.perf_counter()
    timings["covariance"] = (t4 - t3) * 1e3
    timings["total"] = (t4 - t0) * 1e3
    return FrameFeatures(obs, cov, dl[il], len(pl), len(pr), timings)



def _extract_left_lk(L: np.ndarray, R: np.ndarray, config: MatcherConfig,
                     t0: float) -> FrameFeatures:
    """``stereo_search="lk"``: descriptors on the left image only; each left keypoint's right
    point by pyramidal Lucas-Kanade along the rectified row (the fast mode's stereo track,
    :func:`emse3_cli.features.klt.lk_stereo`: left-right round trip, epipolar band, disparity
    range), then the ZNCC row refinement of x_r (:mod:`.subpixel`). The right point takes the
    left keypoint's size for eq. 18. L, R : array of uint8, shape (H, W)."""
    det = DETECTORS[config.detector]
    pl, sl, dl = _detect(det, config, L)
    t1 = time.perf_counter()
    timings = {"detect": (t1 - t0) * 1e3}
    sub = bool(config.subpixel)
    obs, ok = lk_stereo(track_images(L, R, config, sub), pl, pl[:, 0] - config.min_disparity_px,
                        config, L.shape[1], sub)
    il = np.flatnonzero(ok)
    obs = obs[il]
    t2 = time.perf_counter()
    timings["stereo"] = (t2 - t1) * 1e3
    timings["subpixel"] = 0.0            # part of "stereo"
    if len(obs) == 0:
        timings["covariance"] = 0.0
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return _empty_frame(det, len(pl), 0, timings)
    cov = _stereo_cov(L, R, obs, sl[il], sl[il], config)   # the right point: the left's size
    t3 = time.perf_counter()
    timings["covariance"] = (t3 - t2) * 1e3
    timings["total"] = (t3 - t0) * 1e3
    return FrameFeatures(obs, cov, dl[il], len(pl), len(pl), timings)


def match_descriptors(prev: FrameFeatures, curr: FrameFeatures, config: MatcherConfig,
                      empty: Matches, prediction: Prediction | None = None) -> Matches:
    """Quads by temporal mutual-best descriptor matching (see
    :func:`emse3_cli.features.match_frames`); ``empty`` is returned when nothing matches.
    ``prediction`` is not used (descriptors need no start)."""
    det = DETECTORS[config.detector]
    if len(prev) == 0 or len(curr) == 0:
        return empty
    pp, pc = prev.obs[:, :2], curr.obs[:, :2]
    mask = None
    if config.max_temporal_motion_px is not None:
        pp32, pc32 = pp.astype(np.float32), pc.astype(np.float32)
        dx = np.subtract.outer(pp32[:, 0], pc32[:, 0])
        dy = np.subtract.outer(pp32[:, 1], pc32[:, 1])
        dx *= dx
        dy *= dy
        dx += dy
        mask = (dx <= np.float32(config.max_temporal_motion_px ** 2)).view(np.uint8)
    gp, gc = _location_groups(pp), _location_groups(pc)
    ip, ic, dist = _mutual_matches(prev.desc, curr.desc, mask, gp, gc, det, config)
    if len(ip) == 0:
        return empty
    # one quad per group pair: smallest distance, ties broken by a swap-symmetric key
    tie = (prev.obs[ip] + curr.obs[ic]).sum(axis=1)
    order = np.lexsort((tie, dist))
    ip, ic = ip[order], ic[order]
    _, first = np.unique(np.stack([gp[ip], gc[ic]], 1), axis=0, return_index=True)
    first = np.sort(first)
    ip, ic = ip[first], ic[first]
    # a group matched to more than one other group is ambiguous: drop all its quads
    _, inv_p, cnt_p = np.unique(gp[ip], return_inverse=True, return_counts=True)
    _, inv_c, cnt_c = np.unique(gc[ic], return_inverse=True, return_counts=True)
    keep = (cnt_p[inv_p.reshape(-1)] == 1) & (cnt_c[inv_c.reshape(-1)] == 1)
    ip, ic = ip[keep], ic[keep]
    return Matches(prev.obs[ip], curr.obs[ic], prev.cov[ip], curr.cov[ic])
