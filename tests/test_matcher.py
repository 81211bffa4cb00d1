"""Feature matcher (METHOD.md section 1, issue 4), checked against independent truths.

* Stereo disparities on KITTI 06 against OpenCV's semi-global block matcher (a different method).
* Quad matches on KITTI 06 frames 0 -> 1 against the ground-truth motion T_prev_curr = inv(P0) P1.
  (These real-image claims read ../shared; every other check runs on two rendered frames of the
  built-in world, conftest.render_moving_clip, frames 5 -> 6: 1.1 m apart, exact ground truth.)
* Sub-pixel disparity against a synthetic pair with a known fractional shift.
* Eq. 18 covariances against their definition, a synthetic edge and the full-image reference.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from emse3_cli.errors import UserError
from emse3_cli.io.open import open_sequence
from emse3_cli.features import (FrameFeatures, MatcherConfig, extract_frame, grammian_at,
                               grammian_covariance, match_frames, refine_disparity,
                               sample_grammian, structure_tensor)
from emse3_cli.stereo import triangulate
from emse3_cli.types import Matches, StereoCalib

DETECTORS = ["sift", "orb"]          # descriptor modes; the tracked-corner mode "klt" below
# descriptor configs the real-data checks run on: both detectors, SIFT with the right point
# found by LK along the row (stereo_search="lk"), and SIFT with no octave finer than the image
DESCRIPTOR_CONFIGS = {"sift": {}, "orb": {"detector": "orb"}, "sift-lk": {"stereo_search": "lk"},
                      "sift-half": {"sift_detect_scale": 0.5, "sift_contrast_threshold": 0.02}}


# ---------------------------------------------------------------------------------------------
# KITTI 06 fixtures (read once per module)
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def kitti(shared_data):
    seq = shared_data / "kitti_odometry" / "sequences" / "06"
    calib = open_sequence(seq).calib  # the project's KITTI loader (tested in test_io_sequences)
    imgs = [(cv2.imread(str(seq / "image_0" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE),
             cv2.imread(str(seq / "image_1" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE))
            for i in (0, 1)]
    poses = np.loadtxt(shared_data / "kitti_odometry" / "poses" / "06.txt").reshape(-1, 3, 4)
    T = [np.vstack([p, [0, 0, 0, 1]]) for p in poses[:2]]
    return {"calib": calib, "imgs": imgs, "T_prev_curr": np.linalg.inv(T[0]) @ T[1]}


@pytest.fixture(scope="module", params=sorted(DESCRIPTOR_CONFIGS))
def kitti_frames(request, kitti):
    cfg = MatcherConfig(**DESCRIPTOR_CONFIGS[request.param])
    frames = [extract_frame(left, right, kitti["calib"], cfg) for left, right in kitti["imgs"]]
    return cfg, frames


# ---------------------------------------------------------------------------------------------
# rendered fixtures (the built-in world, for the checks whose claim is not about KITTI)
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rendered(moving_clip):
    """Frames 5 and 6 of the session's rendered clip (1.1 m apart), read as `emse3 run` reads
    them: calibration and the (left, right) image pairs, as :func:`kitti` holds them."""
    seq = open_sequence(moving_clip)
    return {"calib": seq.calib, "imgs": [seq.load(i) for i in (5, 6)]}


@pytest.fixture(scope="module", params=sorted(DESCRIPTOR_CONFIGS))
def rendered_frames(request, rendered):
    cfg = MatcherConfig(**DESCRIPTOR_CONFIGS[request.param])
    return cfg, [extract_frame(left, right, rendered["calib"], cfg)
                 for left, right in rendered["imgs"]]


@pytest.fixture(scope="module")
def rendered_klt_frames(rendered):
    cfg = MatcherConfig(detector="klt")
    return cfg, [extract_frame(left, right, rendered["calib"], cfg)
                 for left, right in rendered["imgs"]]


# ---------------------------------------------------------------------------------------------
# stereo matches on real data
# ---------------------------------------------------------------------------------------------

def test_stereo_matches_obey_the_constraints(rendered_frames):
    cfg, (f0, _) = rendered_frames
    assert isinstance(f0, FrameFeatures)
    assert len(f0) >= 300, f"only {len(f0)} stereo matches"
    assert f0.n_left >= len(f0) and f0.n_right >= len(f0)
    o = f0.obs
    assert np.all(np.abs(o[:, 1] - o[:, 3]) <= cfg.epipolar_band_px)
    d = o[:, 0] - o[:, 2]
    assert np.all(d >= cfg.min_disparity_px) and np.all(d <= cfg.max_disparity_px)
    assert f0.desc.shape[0] == len(f0)
    assert f0.cov.shape == (len(f0), 2, 2, 2)
    assert np.all(np.linalg.eigvalsh(f0.cov.reshape(-1, 2, 2)) > 0)
    for key in ("detect", "stereo", "subpixel", "covariance", "total"):
        assert f0.timings_ms[key] >= 0


def test_kitti_disparities_agree_with_semi_global_matching(kitti, kitti_frames):
    """An independent dense matcher (SGBM, 1/16 px) agrees with our sparse sub-pixel disparity."""
    _, (f0, _) = kitti_frames
    left, right = kitti["imgs"][0]
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=128, blockSize=5, P1=200,
                                 P2=800, uniquenessRatio=10, mode=cv2.STEREO_SGBM_MODE_HH)
    dense = sgbm.compute(left, right).astype(float) / 16.0
    o = f0.obs
    ref = dense[np.rint(o[:, 1]).astype(int), np.rint(o[:, 0]).astype(int)]
    valid = ref > 0
    assert valid.mean() > 0.8
    err = (o[:, 0] - o[:, 2])[valid] - ref[valid]
    assert np.median(np.abs(err)) < 0.3
    assert np.mean(np.abs(err) < 1.0) > 0.9


# ---------------------------------------------------------------------------------------------
# quad matches on real data
# ---------------------------------------------------------------------------------------------

def _gt_mahalanobis(m: Matches, calib: StereoCalib, T: np.ndarray) -> np.ndarray:
    """Squared 3D Mahalanobis distance of R p_curr + t - p_prev under the ground-truth motion.

    The covariance is the stereo one (eq. 16, 17) plus the ground truth's own frame-to-frame
    error, which is not negligible at the pixel level: σ_t = 5 cm per axis and σ_θ = 0.1 deg per
    axis (on 06 frames 0 -> 1 a visual fit differs from it by 0.14 deg in yaw, i.e. ~1.7 px).
    """
    p_prev, c_prev = triangulate(m.prev, m.cov_prev, calib)
    p_curr, c_curr = triangulate(m.curr, m.cov_curr, calib)
    R, t = T[:3, :3], T[:3, 3]
    q = p_curr @ R.T + t
    r = q - p_prev
    sig_t, sig_th = 0.05, np.radians(0.1)
    qx = np.zeros((len(q), 3, 3))
    qx[:, 0, 1], qx[:, 0, 2], qx[:, 1, 2] = -q[:, 2], q[:, 1], -q[:, 0]
    qx = qx - np.swapaxes(qx, 1, 2)
    C = (c_prev + R @ c_curr @ R.T + sig_t ** 2 * np.eye(3)
         + sig_th ** 2 * qx @ np.swapaxes(qx, 1, 2))
    return np.einsum("ni,nij,nj->n", r, np.linalg.inv(C), r)


def test_kitti_quads_agree_with_ground_truth_motion(kitti, kitti_frames):
    cfg, (f0, f1) = kitti_frames
    m = match_frames(f0, f1, cfg)
    assert isinstance(m, Matches)
    assert len(m) >= 100, f"only {len(m)} quad matches"
    m2 = _gt_mahalanobis(m, kitti["calib"], kitti["T_prev_curr"])
    chi2_3dof_99 = 11.345
    assert np.mean(m2 < chi2_3dof_99) > 0.8, np.percentile(m2, [50, 80, 90])


def test_the_ground_truth_check_has_teeth(kitti, kitti_frames):
    """A 1 deg yaw error, or shuffled quads, make most quads inconsistent under the same check."""
    cfg, (f0, f1) = kitti_frames
    m = match_frames(f0, f1, cfg)
    a = np.radians(1.0)
    Ry = np.array([[np.cos(a), 0, np.sin(a), 0], [0, 1, 0, 0], [-np.sin(a), 0, np.cos(a), 0],
                   [0, 0, 0, 1]])
    assert np.mean(_gt_mahalanobis(m, kitti["calib"], Ry @ kitti["T_prev_curr"]) < 11.345) < 0.25
    perm = np.random.default_rng(0).permutation(len(m))
    shuffled = Matches(m.prev, m.curr[perm], m.cov_prev, m.cov_curr[perm])
    assert np.mean(_gt_mahalanobis(shuffled, kitti["calib"], kitti["T_prev_curr"]) < 11.345) < 0.2


def test_temporal_matching_is_symmetric(rendered_frames):
    cfg, (f0, f1) = rendered_frames
    fwd = match_frames(f0, f1, cfg)
    bwd = match_frames(f1, f0, cfg)
    key = lambda a, b: {tuple(r) for r in np.round(np.concatenate([a, b], 1), 6)}
    assert len(fwd) == len(bwd)
    assert key(fwd.prev, fwd.curr) == key(bwd.curr, bwd.prev)


def test_quads_are_unique_and_take_the_frames_rows(rendered_frames):
    cfg, (f0, f1) = rendered_frames
    m = match_frames(f0, f1, cfg)
    assert len(np.unique(np.round(m.prev[:, :2], 3), axis=0)) == len(m)
    assert len(np.unique(np.round(m.curr[:, :2], 3), axis=0)) == len(m)
    rows0 = {tuple(r) for r in f0.obs}
    assert all(tuple(r) in rows0 for r in m.prev)


def test_temporal_gate_limits_the_displacement(rendered_frames):
    cfg, (f0, f1) = rendered_frames
    gated = MatcherConfig(detector=cfg.detector, max_temporal_motion_px=20.0)
    m = match_frames(f0, f1, gated)
    assert len(m) > 0
    assert np.all(np.hypot(*(m.prev[:, :2] - m.curr[:, :2]).T) <= 20.0 + 1e-9)


def test_match_frames_rejects_descriptors_of_another_detector(rendered_frames):
    cfg, (f0, f1) = rendered_frames
    other = MatcherConfig(detector="orb" if cfg.detector == "sift" else "sift")
    with pytest.raises(ValueError, match="desc"):
        match_frames(f0, f1, other)


# ---------------------------------------------------------------------------------------------
# sub-pixel disparity on a synthetic pair
# ---------------------------------------------------------------------------------------------

def _shifted_pair(d: float, seed: int = 3, size=(240, 480), blur: float = 1.5):
    """A smoothed random texture and a copy with right(x, y) = left(x + d, y)."""
    rng = np.random.default_rng(seed)
    h, w = size
    left = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32) * 255.0, (0, 0), blur)
    A = np.float32([[1, 0, d], [0, 1, 0]])
    right = cv2.warpAffine(left, A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REFLECT)
    return left, right


@pytest.mark.parametrize("d_true", [6.5, 9.25, 12.8])
def test_refine_disparity_recovers_a_fractional_shift(d_true):
    left, right = _shifted_pair(d_true)
    rng = np.random.default_rng(0)
    n = 400
    xl = rng.uniform(30, 450, n)
    yl = rng.uniform(20, 220, n)
    x0 = xl - d_true + rng.uniform(-1.5, 1.5, n)          # integer-level starting error
    obs = np.stack([xl, yl, x0, yl], 1)
    xr, zncc, ok = refine_disparity(left, right, obs, 4, 2, 3)
    assert ok.mean() > 0.98
    err = np.abs((xl - xr) - d_true)[ok]
    assert np.all(err < 0.1), err.max()
    assert np.median(err) < 0.03
    assert np.all(zncc[ok] > 0.95)


def test_subpixel_refinement_reduces_the_disparity_error_end_to_end():
    """SIFT on a pair with independent sensor noise (σ = 2 levels), with and without refinement."""
    d_true = 8.37
    left, right = _shifted_pair(d_true, blur=1.2)
    rng = np.random.default_rng(5)
    left8 = np.clip(left + rng.normal(0, 2.0, left.shape), 0, 255).astype(np.uint8)
    right8 = np.clip(right + rng.normal(0, 2.0, left.shape), 0, 255).astype(np.uint8)
    calib = StereoCalib(500.0, 240.0, 120.0, 0.5, 480, 240)
    errs = {}
    for sub in (False, True):
        f = extract_frame(left8, right8, calib, MatcherConfig(subpixel=sub))
        inner = (f.obs[:, 0] > 30) & (f.obs[:, 0] < 450)
        assert inner.sum() > 50
        errs[sub] = np.abs((f.obs[:, 0] - f.obs[:, 2])[inner] - d_true)
    assert np.median(errs[True]) < 0.6 * np.median(errs[False])
    assert np.mean(errs[True] < 0.1) > 0.95, np.percentile(errs[True], [50, 90, 99])


@pytest.mark.parametrize("scale", [1.0, 0.7, 0.5])
def test_sift_detect_scale_keeps_feature_positions_and_sizes(scale):
    """Gaussian blobs at known sub-pixel centres: each found at its centre (OpenCV's SIFT alone
    reports it 0.25 px right of and below, as its doubled first octave's pixel u sits at
    u / 2 - 0.25 and is reported at u / 2; checked below, so the correction cannot go stale) and
    at the same size at every ``sift_detect_scale`` (the image resized before SIFT, points
    mapped back)."""
    from emse3_cli.features.descriptors import _detect        # the per-image detector itself
    from emse3_cli.features import DETECTORS as DET
    h, w, sigma = 240, 320, 4.0
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    rng = np.random.default_rng(1)
    centres = np.array([(cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5))
                        for cx in np.arange(30, w - 20, 40) for cy in np.arange(30, h - 20, 40)])
    img = np.full((h, w), 128.0)
    for x, y in centres:
        img += 100 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2))
    img = np.clip(img, 0, 255).astype(np.uint8)
    pts, sizes, _ = _detect(DET["sift"], MatcherConfig(sift_detect_scale=scale), img)
    d = np.linalg.norm(pts[:, None] - centres[None], axis=2)
    near = d.min(1) < 1.5
    assert near.sum() >= len(centres)             # every blob found (some twice, two orientations)
    err = pts[near] - centres[d.argmin(1)[near]]
    assert np.allclose(np.median(err, axis=0), 0.0, atol=0.03), np.median(err, axis=0)
    assert np.percentile(np.abs(err), 90) < 0.1
    if scale == 1.0:   # OpenCV's own positions: the +0.25 px the correction takes off
        raw = cv2.KeyPoint_convert(cv2.SIFT_create().detect(img, None)).reshape(-1, 2)
        dr = np.linalg.norm(raw[:, None] - centres[None], axis=2)
        rn = dr.min(1) < 1.5
        assert np.allclose(np.median(raw[rn] - centres[dr.argmin(1)[rn]], axis=0), 0.25,
                           atol=0.03)
    # sizes in image px whatever the scale (7.1 px for these blobs with OpenCV's own scale 1)
    assert 6.6 < np.median(sizes[near]) < 7.6, np.median(sizes[near])


# ---------------------------------------------------------------------------------------------
# eq. 18 covariances
# ---------------------------------------------------------------------------------------------

def test_covariance_normalisation_scale_and_anisotropy():
    rng = np.random.default_rng(1)
    n = 101
    g = rng.uniform(50, 150, n)
    sizes = rng.uniform(2, 20, n)
    G = g[:, None, None] * np.eye(2)
    cov = grammian_covariance(G, sizes, 0.3, 0.05)
    # the feature with median size and median strength: isotropic with σ = 0.3 px
    s_ref, g_ref = np.median(sizes), np.median(g)
    probe = grammian_covariance(np.array([g_ref * np.eye(2)]), [s_ref], 0.3, 0.05,
                                size_ref=s_ref, strength_ref=g_ref)[0]
    np.testing.assert_allclose(probe, 0.09 * np.eye(2), rtol=1e-12)
    # Σ = c s G^-1: proportional to the size and inversely to the strength
    np.testing.assert_allclose(cov[:, 0, 0] * g / sizes, cov[0, 0, 0] * g[0] / sizes[0])
    two = grammian_covariance(np.array([G[0], G[0]]), [5.0, 10.0], 0.3, 0.05, 5.0, g_ref)
    np.testing.assert_allclose(two[1], 2 * two[0])
    # anisotropic G: the weak direction gets the large variance; a singular G stays finite
    A = np.array([[[100.0, 0.0], [0.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]])
    c = grammian_covariance(A, [5.0, 5.0], 0.3, 0.05, 5.0, 100.0)
    assert c[0, 1, 1] > 10 * c[0, 0, 0]
    assert np.all(np.isfinite(c)) and np.all(np.linalg.eigvalsh(c) > 0)
    np.testing.assert_allclose(c[0, 1, 1], 0.09 / 0.05)           # clamped at 5 % of g_ref


def test_clamped_inverse_matches_the_eigendecomposition():
    """The closed-form eq. 18 inverse against V diag(1 / max(λ, floor)) V^T from np.linalg.eigh,
    on random SPD matrices and on the cases that branch: equal eigenvalues above, across and
    below the floor, rank one, zero, one eigenvalue below the floor."""
    from emse3_cli.features.covariance import clamped_inv2
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3000, 2, 2)) * rng.uniform(0.1, 30.0, (3000, 1, 1))
    special = np.array([[[5.0, 0.0], [0.0, 5.0]], [[2.0, 0.0], [0.0, 2.0]], [[0.5, 0.0], [0.0, 0.5]],
                        [[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]],
                        [[3.0, 0.0], [0.0, 0.1]], [[2.0, 1.9], [1.9, 2.0]]])
    G = np.concatenate([A @ np.swapaxes(A, 1, 2), special])
    for floor in (0.05, 2.0, 40.0):
        lam, vec = np.linalg.eigh(G)
        ref = (vec / np.maximum(lam, floor)[:, None, :]) @ np.swapaxes(vec, 1, 2)
        got = clamped_inv2(G, floor)
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 / floor)
        np.testing.assert_array_equal(got, np.swapaxes(got, 1, 2))


def test_covariance_is_long_along_an_edge():
    """A vertical step edge: x is well located, y (along the edge) is not."""
    img = np.zeros((60, 60), np.float32)
    img[:, 30:] = 200.0
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    G = grammian_at(img, np.array([[30.0, 30.0], [10.0, 30.0]]), 3)
    assert G[0, 0, 0] > 100 * max(G[0, 1, 1], 1e-9)
    c = grammian_covariance(G[:1], [4.0], 0.3, 0.05, size_ref=4.0, strength_ref=G[0, 0, 0] / 2)
    assert c[0, 1, 1] > 10 * c[0, 0, 0]
    assert np.allclose(G[1], 0)                     # flat region: zero Grammian, no exception


def test_grammian_at_matches_the_full_image_reference():
    rng = np.random.default_rng(2)
    img = cv2.GaussianBlur(rng.random((50, 70)).astype(np.float32) * 255, (0, 0), 1.0)
    pts = np.column_stack([rng.uniform(0, 69, 200), rng.uniform(0, 49, 200)])
    pts[:4] = [[0, 0], [69, 49], [0, 49], [69, 0]]
    for r in (1, 3):
        ref = sample_grammian(structure_tensor(img, r), pts)
        fast = grammian_at(img, pts, r)
        # the two treat the border differently (reflected image vs reflected gradient products)
        inner = np.all((pts >= r + 1) & (pts <= np.array([69, 49]) - r - 1), axis=1)
        assert inner.sum() > 100
        np.testing.assert_allclose(fast[inner], ref[inner], rtol=1e-4, atol=1e-2)
        assert np.all(np.isfinite(fast)) and np.all(fast[:, [0, 1], [0, 1]] >= 0)


def test_covariances_are_normalised_per_frame(rendered_frames):
    cfg, (f0, _) = rendered_frames
    sig = np.sqrt(f0.cov[:, :, [0, 1], [0, 1]])              # (K, 2, 2) σ_x, σ_y per image
    med = np.median(sig)
    assert 0.5 * cfg.feature_sigma_px < med < 2.0 * cfg.feature_sigma_px
    assert np.all(np.isfinite(f0.cov))


# ---------------------------------------------------------------------------------------------
# degenerate input and validation
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("detector", DETECTORS + ["klt"])
@pytest.mark.parametrize("shape", [(370, 1226), (40, 60), (8, 8), (1, 1)])
def test_blank_and_tiny_images_give_no_matches(detector, shape):
    cfg = MatcherConfig(detector=detector)
    calib = StereoCalib(500.0, shape[1] / 2, shape[0] / 2, 0.5, shape[1], shape[0])
    black = np.zeros(shape, np.uint8)
    f = extract_frame(black, black, calib, cfg)
    assert len(f) == 0 and f.obs.shape == (0, 4) and f.cov.shape == (0, 2, 2, 2)
    m = match_frames(f, f, cfg)
    assert len(m) == 0
    noise = np.random.default_rng(0).integers(0, 255, shape, dtype=np.uint8)
    f2 = extract_frame(noise, noise, calib, cfg)       # tiny textured images: no exception
    assert len(match_frames(f2, f, cfg)) == 0


def test_black_frame_against_a_textured_frame(rendered_frames, rendered):
    cfg, (f0, _) = rendered_frames
    black = np.zeros_like(rendered["imgs"][0][0])
    fb = extract_frame(black, black, rendered["calib"], cfg)
    assert len(fb) == 0
    assert len(match_frames(f0, fb, cfg)) == 0 and len(match_frames(fb, f0, cfg)) == 0


def test_klt_black_frame_against_a_textured_frame(rendered, rendered_klt_frames):
    cfg, (f0, _) = rendered_klt_frames
    black = np.zeros_like(rendered["imgs"][0][0])
    fb = extract_frame(black, black, rendered["calib"], cfg)
    assert len(fb) == 0 and fb.desc.shape == (0, 0)
    assert len(match_frames(f0, fb, cfg)) == 0 and len(match_frames(fb, f0, cfg)) == 0


def test_image_size_must_match_the_calibration(rendered):
    left, right = rendered["imgs"][0]
    with pytest.raises(UserError, match="calibration"):
        extract_frame(left[:100], right[:100], rendered["calib"])
    with pytest.raises(UserError, match="differ"):
        extract_frame(left, right[:, :100], rendered["calib"])


@pytest.mark.parametrize("bad", [{"detector": "akaze"}, {"ratio": 0.0},
                                 {"min_disparity_px": 0.0}, {"feature_sigma_px": -1.0},
                                 {"max_temporal_motion_px": 0.0}, {"sift_detect_scale": 0.0},
                                 {"sift_detect_scale": 1.5}])
def test_config_validation(bad):
    with pytest.raises(ValueError):
        MatcherConfig(**bad)


def test_config_loads_from_yaml_mapping():
    from emse3_cli.config import from_dict, to_dict
    cfg = from_dict(MatcherConfig, {"detector": "orb", "max_temporal_motion_px": None})
    assert cfg.detector == "orb" and cfg.max_temporal_motion_px is None
    assert from_dict(MatcherConfig, to_dict(cfg)) == cfg
    assert cfg.descriptor_threshold == 64.0


# ---------------------------------------------------------------------------------------------
# tracked corners (detector "klt"): corners + LK stereo, LK temporal tracks
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def klt_frames(kitti):
    cfg = MatcherConfig(detector="klt")
    return cfg, [extract_frame(left, right, kitti["calib"], cfg) for left, right in kitti["imgs"]]


def test_klt_stereo_matches_obey_the_constraints(kitti, klt_frames):
    cfg, (f0, _) = klt_frames
    assert len(f0) >= 300, f"only {len(f0)} stereo matches"
    assert f0.n_left >= len(f0) and f0.desc.shape == (len(f0), 0)
    o = f0.obs
    assert np.all(np.abs(o[:, 1] - o[:, 3]) <= cfg.epipolar_band_px)
    d = o[:, 0] - o[:, 2]
    assert np.all(d >= cfg.min_disparity_px) and np.all(d <= cfg.max_disparity_px)
    assert np.all(np.linalg.eigvalsh(f0.cov.reshape(-1, 2, 2)) > 0)
    sig = np.median(np.sqrt(f0.cov[:, :, [0, 1], [0, 1]]))
    assert 0.5 * cfg.feature_sigma_px < sig < 2.0 * cfg.feature_sigma_px
    # an independent dense matcher agrees with the LK + row-refined disparities
    left, right = kitti["imgs"][0]
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=128, blockSize=5, P1=200,
                                 P2=800, uniquenessRatio=10, mode=cv2.STEREO_SGBM_MODE_HH)
    dense = sgbm.compute(left, right).astype(float) / 16.0
    ref = dense[np.rint(o[:, 1]).astype(int), np.rint(o[:, 0]).astype(int)]
    valid = ref > 0
    assert valid.mean() > 0.8
    err = d[valid] - ref[valid]
    assert np.median(np.abs(err)) < 0.3 and np.mean(np.abs(err) < 1.0) > 0.9


def test_klt_quads_agree_with_ground_truth_motion(kitti, klt_frames):
    cfg, (f0, f1) = klt_frames
    m = match_frames(f0, f1, cfg)
    assert 200 <= len(m) <= len(f0), f"{len(m)} quad matches"
    rows0 = {tuple(r) for r in f0.obs}
    assert all(tuple(r) in rows0 for r in m.prev)               # prev half: frame t-1's rows
    assert len(np.unique(np.round(m.curr[:, :2], 3), axis=0)) == len(m)
    assert np.all(np.abs(m.curr[:, 1] - m.curr[:, 3]) <= cfg.epipolar_band_px)
    d = m.curr[:, 0] - m.curr[:, 2]
    assert np.all(d >= cfg.min_disparity_px) and np.all(d <= cfg.max_disparity_px)
    assert np.all(np.linalg.eigvalsh(m.cov_curr.reshape(-1, 2, 2)) > 0)
    m2 = _gt_mahalanobis(m, kitti["calib"], kitti["T_prev_curr"])
    assert np.mean(m2 < 11.345) > 0.8, np.percentile(m2, [50, 80, 90])
    perm = np.random.default_rng(0).permutation(len(m))         # the check has teeth
    shuffled = Matches(m.prev, m.curr[perm], m.cov_prev, m.cov_curr[perm])
    assert np.mean(_gt_mahalanobis(shuffled, kitti["calib"], kitti["T_prev_curr"]) < 11.345) < 0.2


def _tile_shuffled(img: np.ndarray, tile: int, seed: int) -> np.ndarray:
    h, w = (img.shape[0] // tile) * tile, (img.shape[1] // tile) * tile
    t = img[:h, :w].reshape(h // tile, tile, w // tile, tile).swapaxes(1, 2).reshape(-1, tile, tile)
    t = t[np.random.default_rng(seed).permutation(len(t))]
    out = img.copy()
    out[:h, :w] = t.reshape(h // tile, w // tile, tile, tile).swapaxes(1, 2).reshape(h, w)
    return out


def test_klt_forward_backward_check_rejects_a_shuffled_pair(rendered, rendered_klt_frames):
    """The second frame with its 32 px tiles shuffled (same shuffle left and right, so it still
    has stereo matches): tracks from the first mostly fail the round trip; without it they
    pass."""
    cfg, (f0, f1) = rendered_klt_frames
    left, right = rendered["imgs"][1]
    fs = extract_frame(_tile_shuffled(left, 32, 1), _tile_shuffled(right, 32, 1),
                       rendered["calib"], cfg)
    # the frame itself has stereo matches (86 with the default buckets of 64 px x 8 corners,
    # 107 without buckets): the check below is on tracks, not on an empty frame
    assert len(fs) > 50
    real = len(match_frames(f0, f1, cfg))
    fooled = len(match_frames(f0, fs, cfg))
    assert fooled < 0.1 * real, (fooled, real)
    no_check = MatcherConfig(detector="klt", klt_max_roundtrip_px=1e6, subpixel=False)
    f0n = extract_frame(*rendered["imgs"][0], rendered["calib"], no_check)
    fsn = extract_frame(_tile_shuffled(left, 32, 1), _tile_shuffled(right, 32, 1),
                        rendered["calib"], no_check)
    assert len(match_frames(f0n, fsn, no_check)) > 3 * max(fooled, 1)


def test_klt_and_descriptor_frames_do_not_mix(rendered_frames, rendered_klt_frames):
    cfg, (f0, f1) = rendered_frames
    kcfg, (k0, k1) = rendered_klt_frames
    with pytest.raises(ValueError, match="desc"):
        match_frames(f0, f1, kcfg)
    with pytest.raises(ValueError, match="desc"):
        match_frames(k0, k1, cfg)


@pytest.mark.parametrize("bad", [{"klt_window_px": 10}, {"klt_quality_level": 0.0},
                                 {"klt_max_roundtrip_px": 0.0}, {"klt_pyramid_levels": -1}])
def test_klt_config_validation(bad):
    with pytest.raises(ValueError):
        MatcherConfig(detector="klt", **bad)


# ---------------------------------------------------------------------------------------------
# left -> right LK into a right image of another exposure (stereo_gain_match)
# ---------------------------------------------------------------------------------------------

def test_match_gain_gives_the_left_moments():
    """Closed form: r' = a r + b with a = std_l / std_r, b = mean_l - a mean_r, so r' has the
    left image's mean and standard deviation (no saturation in this range)."""
    from emse3_cli.features.klt import match_gain
    rng = np.random.default_rng(3)
    left = rng.integers(60, 200, size=(120, 160)).astype(np.uint8)
    right = (0.5 * rng.integers(60, 200, size=(120, 160)) + 20).astype(np.uint8)
    out = match_gain(right, left)
    assert out.dtype == np.uint8 and out.shape == right.shape
    assert abs(out.mean() - left.mean()) < 0.6 and abs(out.std() - left.std()) < 0.6
    a = left.std() / right.std()
    assert np.abs(out.astype(float) - (a * right + left.mean() - a * right.mean())).max() <= 1.0


@pytest.mark.parametrize("kind", [{"detector": "klt"}, {"stereo_search": "lk"}])
def test_lk_stereo_survives_another_exposure(rendered, kind):
    """The right camera at 0.6x gain and -10 levels (EuRoC's cameras differ by ~16 levels):
    with the gain match LK keeps >= 90 % of the stereo matches, with the same (ZNCC-refined)
    disparities; without it LK loses most of them."""
    left, right = rendered["imgs"][0]
    dark = np.clip(0.6 * right.astype(float) - 10, 0, 255).astype(np.uint8)
    cfg = MatcherConfig(**kind, klt_row_refine=True)
    ref = extract_frame(left, right, rendered["calib"], cfg)
    got = extract_frame(left, dark, rendered["calib"], cfg)
    off = extract_frame(left, dark, rendered["calib"],
                        MatcherConfig(**kind, klt_row_refine=True, stereo_gain_match=False))
    assert len(got) >= 0.9 * len(ref) >= 250, (len(got), len(ref))
    assert len(off) < 0.5 * len(got), (len(off), len(got))
    a = {tuple(np.round(o[:2], 6)): o[0] - o[2] for o in ref.obs}
    diff = np.array([o[0] - o[2] - a[k] for o in got.obs if (k := tuple(np.round(o[:2], 6))) in a])
    assert len(diff) >= 0.85 * len(ref)
    assert np.median(np.abs(diff)) < 0.02 and np.mean(np.abs(diff) < 0.1) > 0.95
