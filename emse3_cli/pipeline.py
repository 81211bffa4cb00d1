"""The image pipeline of ``emse3 run``: a stereo sequence in, chained motions with covariances out.

Per frame k (METHOD.md sections 1-3, Algorithm 1):

1. ``load``: rectified gray images (:meth:`Sequence.load`).
2. ``extract``: features, stereo matches, sub-pixel disparity, eq. 18 covariances
   (:func:`matcher.extract_frame`); frame k-1's features are reused, so every image is processed
   once.
3. ``match``: quad matches k-1 -> k (:func:`matcher.match_frames`); the configured disparity
   offset is applied (``RunConfig.disparity_offset_px``).
4. ``landmarks``: triangulation with covariances (eq. 15-17, :func:`stereo.landmarks_from_matches`).
5. ``hypotheses``: ``RunConfig.hypotheses`` 6-point HEIV hypotheses (eq. 19 default 293).
6. ``select``: the configured selector with the constant-velocity prior
   ``M_t = M_{t-1}``, ``Σ_t = Σ_{t-1} + Σ_Δ`` (Algorithm 1 step 2); or ``pnp`` (OpenCV
   solvePnPRansac on the same quads: the 3D points at k-1 and the left image points at k).
7. chaining: ``T_world_cam[k] = T_world_cam[k-1] @ T_prev_curr[k]`` and the covariance
   propagation of :mod:`emse3_cli.trajectory`.

A frame that cannot be estimated (fewer than ``min_landmarks`` landmarks, e.g. a black image;
fewer than ``min_inliers`` inliers; a failed or non-finite estimate; an implausible motion beyond
``max_trans_m`` / ``max_rot_rad``) is *bridged*: its motion is the prediction (the previous
motion) and its covariance the prediction's, inflated by ``bridge_cov_inflation`` and floored;
the frame's ``status`` says ``"bridged"`` and ``reason`` why. Nothing non-finite reaches the
result.

No printing and no files here: progress goes through the ``on_frame`` callback.
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .geometry import SE3, convert_cov
from .hypotheses import draw_minimal_sets, fit_hypotheses
from .matcher import FrameFeatures, Prediction, carry_forward, extract_frame, match_frames
from .offset import OffsetEstimator, add_disparity_variance, apply_disparity_offset
from .peers import pnp_estimate
from .run_config import RunConfig
from .select import Prior, run_selector
from .stereo import band_loss, epipolar_gate, landmarks_from_matches, vertical_disparity
from .trajectory import compose_cov
from .types import Landmarks, Matches, MotionEstimate, StereoCalib

__all__ = ["FrameRecord", "RunResult", "Tracker", "PassState", "run_sequence", "run_trackers",
           "results_from_state", "STAGES", "apply_disparity_offset"]

#: Stages timed per frame, in order (milliseconds in ``FrameRecord.timings_ms``), plus ``total``.
STAGES = ("load", "extract", "match", "landmarks", "hypotheses", "select")


@dataclass(frozen=True, eq=False)
class FrameRecord:
    """What happened at one frame.

    Attributes
    ----------
    index : int   frame number (0-based, in the sequence)
    timestamp : float   s
    status : str   ``"first"`` (frame 0), ``"ok"`` (estimated) or ``"bridged"`` (prediction used)
    reason : str   why a frame was bridged ("" otherwise)
    n_left, n_right : int   features detected in the left / right image
    n_stereo : int   stereo matches of this frame
    n_matches : int   quad matches with frame k-1 (= landmarks before depth gating)
    n_landmarks : int   landmark pairs given to the estimator
    n_hypotheses : int   hypotheses drawn (0 for pnp)
    n_inliers : int   inlier landmarks of the estimate
    iterations : int   EM (or selector) iterations
    p_inlier : float   EM inlier mixing weight p_I (eq. 14); NaN-free: -1 when not reported
    method : str   the selector's method string
    motion : array, shape (4, 4)   T_prev_curr (identity at frame 0), metres
    motion_cov : array, shape (6, 6)   its covariance, ``"rotvec_left"`` (frame k-1)
    pose : array, shape (4, 4)   T_world_cam[k]
    pose_cov : array, shape (6, 6)   its covariance, ``"rotvec_left"`` (world = camera 0)
    timings_ms : dict   ms per stage of :data:`STAGES` and ``total``
    disparity_offset_px : float   the disparity offset applied to this frame's quads, px
    disparity_offset_sigma_px : float   its standard deviation (OffsetEstimator.sigma), px
    disparity_offset_converged : bool   the offset estimate had converged (OffsetEstimator)
    stereo_dy_px, stereo_dy_spread_px : float   median and robust spread of y_l - y_r over this
        frame's stereo matches, px (:func:`emse3_cli.stereo.vertical_disparity`; nan: too few)
    n_epipolar_rejected : int   quads with frame k-1 dropped off their row
        (:func:`emse3_cli.stereo.epipolar_gate`), before ``n_matches``
    """

    index: int
    timestamp: float
    status: str
    reason: str
    n_left: int
    n_right: int
    n_stereo: int
    n_matches: int
    n_landmarks: int
    n_hypotheses: int
    n_inliers: int
    iterations: int
    p_inlier: float
    method: str
    motion: np.ndarray
    motion_cov: np.ndarray
    pose: np.ndarray
    pose_cov: np.ndarray
    timings_ms: dict = field(default_factory=dict)
    disparity_offset_px: float = 0.0
    disparity_offset_sigma_px: float = 0.0
    disparity_offset_converged: bool = False
    stereo_dy_px: float = float("nan")
    stereo_dy_spread_px: float = float("nan")
    n_epipolar_rejected: int = 0


@dataclass(frozen=True, eq=False)
class RunResult:
    """A finished run.

    Attributes
    ----------
    frames : tuple of FrameRecord, length N   one per input frame
    poses : array, shape (N, 4, 4)   T_world_cam, frame 0 = I
    pose_covs, motion_covs : array, shape (N, 6, 6)   ``"rotvec_left"``
    timestamps : array, shape (N,)   s
    wall_s : float   wall time of the whole run, s
    fps : float   frames per wall second
    config : RunConfig
    """

    frames: tuple
    poses: np.ndarray
    pose_covs: np.ndarray
    motion_covs: np.ndarray
    timestamps: np.ndarray
    wall_s: float
    fps: float
    config: RunConfig

    @property
    def n_bridged(self) -> int:
        return sum(f.status == "bridged" for f in self.frames)


def _finite(*arrays) -> bool:
    return all(np.all(np.isfinite(a)) for a in arrays)


def _psd_or_none(c: np.ndarray) -> np.ndarray | None:
    c = np.asarray(c, float)
    if c.shape != (6, 6) or not _finite(c):
        return None
    c = 0.5 * (c + c.T)
    if np.linalg.eigvalsh(c).min() < -1e-12 * max(1.0, np.abs(c).max()):
        return None
    return c


def _depth_gate(m: Matches, calib, max_depth: float | None) -> Matches:
    """Drop quads whose depth f b / d at t-1 or t is beyond ``max_depth`` metres (None: keep)."""
    if max_depth is None or len(m) == 0:
        return m
    d_min = calib.f * calib.baseline / max_depth
    keep = ((m.prev[:, 0] - m.prev[:, 2]) > d_min) & ((m.curr[:, 0] - m.curr[:, 2]) > d_min)
    return m.subset(keep)


def _check(est: MotionEstimate, cfg: RunConfig) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """Validate an estimate.

    Returns (T_prev_curr (4, 4), cov (6, 6) rotvec_left, "") or (None, None, why).
    """
    if est.diagnostics.get("failed"):
        return None, None, f"{est.method}: {est.diagnostics.get('reason', 'failed')}"
    if est.diagnostics.get("refine_failed"):
        return None, None, f"{est.method}: refit found too few consistent landmarks"
    M = est.motion.matrix()
    if not _finite(M):
        return None, None, f"{est.method}: non-finite estimate or covariance"
    try:
        c = _psd_or_none(convert_cov(est.cov, est.motion.quat_wxyz, est.cov_convention,
                                     "rotvec_left"))
    except (np.linalg.LinAlgError, ValueError):
        c = None
    if c is None:
        return None, None, f"{est.method}: non-finite estimate or covariance"
    n_inl = int(np.sum(est.inliers))
    if n_inl < cfg.min_inliers:
        return None, None, f"{est.method}: {n_inl} inliers < min_inliers {cfg.min_inliers}"
    if np.linalg.norm(M[:3, 3]) > cfg.max_trans_m or est.motion.angle() > cfg.max_rot_rad:
        return None, None, (f"{est.method}: implausible motion {np.linalg.norm(M[:3, 3]):.2f} m, "
                            f"{np.degrees(est.motion.angle()):.1f} deg")
    return M, c, ""


def _pnp(lms: Landmarks, matches: Matches, calib, cfg: RunConfig,
         rng: np.random.Generator) -> MotionEstimate:
    p = cfg.pnp
    return pnp_estimate(lms.prev, matches.curr[:, :2], calib, method=p.method,
                        seed=int(rng.integers(2 ** 31)), sigma_px=p.sigma_px,
                        threshold_px=p.threshold_px, iterations=p.iterations,
                        confidence=p.confidence)


def _estimate(lms: Landmarks, matches: Matches, calib, cfg: RunConfig, prior: Prior | None,
              rng: np.random.Generator, t: dict, draw: Callable[[], object],
              keep: dict | None = None):
    """Hypotheses + selector, then the fallback selector if the first fails its checks.

    Returns (estimate or None, T (4, 4) or None, cov (6, 6) or None, n_hypotheses, reason);
    ``reason`` is "" for the configured selector, "fallback after: ..." when the fallback was
    used, or why both failed. ``keep`` (optional) receives ``"hypotheses"``: the Hypotheses
    drawn (None for pnp), for :class:`Tracker`'s ``on_estimate`` hook. ``draw()`` returns the
    frame's hypotheses (the tracker's own stream); the selector draws from ``rng``.
    """
    t["hypotheses"] = t["select"] = 0.0
    names = [cfg.selector] + ([cfg.fallback_selector] if cfg.fallback_selector
                              and cfg.fallback_selector != cfg.selector else [])
    hyps = None
    reasons = []
    n_h = 0
    for name in names:  # at most two selectors
        ts = time.perf_counter()
        if name == "pnp":
            est = _pnp(lms, matches, calib, cfg, rng)
        else:
            if hyps is None:
                hyps = draw()
                if keep is not None:
                    keep["hypotheses"] = hyps
                t["hypotheses"] = (time.perf_counter() - ts) * 1e3
                ts = time.perf_counter()
            if len(hyps) < 2:
                reasons.append(f"only {len(hyps)} non-degenerate hypotheses")
                continue
            est = run_selector(name, hyps, lms, config=cfg.select, prior=prior, rng=rng)
            n_h = int(est.diagnostics.get("adaptive_hypotheses", len(hyps)))
        t["select"] += (time.perf_counter() - ts) * 1e3
        M, c, why = _check(est, cfg)
        if M is not None:
            reason = f"fallback after: {reasons[0]}" if reasons else ""
            return est, M, c, n_h, reason
        reasons.append(why)
    return None, None, None, n_h, "; ".join(reasons)


class Tracker:
    """One selector's half of the pipeline: landmarks, estimate, prior, offset, chaining.

    The front end (load, extract, match; :func:`run_trackers`) is shared by every tracker of a
    pass; each tracker keeps its own random stream (``RunConfig.seed``), constant-velocity prior,
    disparity-offset estimate and chained trajectory, so a tracker in a shared pass produces
    exactly the records that ``run_sequence`` with its config alone produces.

    ``on_estimate`` (optional, a read-only hook for figures such as ``compare``'s so(3) plot):
    called as ``on_estimate(k, estimate, hypotheses, landmarks, prior)`` after every frame k
    whose estimate passed its checks (``hypotheses`` None for pnp); it must not modify them.
    """

    def __init__(self, config: RunConfig, calib, n: int, on_estimate: Callable | None = None):
        cfg = self.cfg = config
        self.on_estimate = on_estimate
        self.calib = calib
        limits = [m for m in (cfg.max_depth_m, None if cfg.max_depth_baselines is None
                              else cfg.max_depth_baselines * calib.baseline) if m is not None]
        self.max_depth = min(limits) if limits else None
        self.rng = np.random.default_rng(cfg.seed)   # the selector's own draws
        # the frame's hypotheses come from a stream of their own, so every hypothesis-based
        # selector on the same landmarks draws the same ones whatever its selector consumed
        # (the paper's comparison; run_trackers computes them once for all)
        self.rng_hyp = np.random.default_rng([cfg.seed, 1])
        self.sig_d = np.diag([cfg.process_noise_trans_m ** 2] * 3
                             + [cfg.process_noise_rot_rad ** 2] * 3)
        self.floor_prior = np.diag([cfg.prior_trans_floor_m ** 2] * 3
                                   + [cfg.prior_rot_floor_rad ** 2] * 3)
        self.floor_bridge = np.diag([cfg.bridge_min_sigma_trans_m ** 2] * 3
                                    + [cfg.bridge_min_sigma_rot_rad ** 2] * 3)
        self.records: list[FrameRecord] = []
        self.poses = np.zeros((n, 4, 4))
        self.pose_covs = np.zeros((n, 6, 6))
        self.motion_covs = np.zeros((n, 6, 6))
        d_min = cfg.disparity_offset_min_disparity_px
        if cfg.disparity_offset_max_depth_baselines is not None:   # depth z = f b / d < N b
            d_min = max(d_min, calib.f / cfg.disparity_offset_max_depth_baselines)
        self.offset = OffsetEstimator(cfg.disparity_offset_px, cfg.disparity_offset_step_px,
                                      cfg.disparity_offset_prior_sigma_px,
                                      cfg.disparity_offset_max_px, d_min,
                                      cfg.disparity_offset_max_chi2_dof)
        self.last_motion = np.eye(4)   # T_prev_curr of the previous frame (constant velocity)
        self.last_cov = None           # its covariance, rotvec_left; None before the first one
        self.own_ms = 0.0              # ms spent in this tracker's own stages

    def first(self, timestamp: float, counts: dict, t: dict) -> FrameRecord:
        """Frame 0: the identity."""
        for s in STAGES[2:]:
            t[s] = 0.0
        self.poses[0] = np.eye(4)
        rec = FrameRecord(0, timestamp, "first", "", n_matches=0, n_landmarks=0,
                          n_hypotheses=0, n_inliers=0, iterations=0, p_inlier=-1.0, method="",
                          motion=np.eye(4), motion_cov=np.zeros((6, 6)), pose=np.eye(4),
                          pose_cov=np.zeros((6, 6)), timings_ms=t,
                          disparity_offset_px=self.offset.value,
                          disparity_offset_sigma_px=self._offset_sigma(),
                          disparity_offset_converged=self.offset.converged, **counts)
        self.records.append(rec)
        return rec

    def step(self, k: int, timestamp: float, raw_matches: Matches, counts: dict,
             t: dict, shared: dict | None = None, offset: tuple | None = None) -> FrameRecord:
        """Frame k >= 1 from its raw quad matches with frame k-1; ``t`` holds the front end's
        timings (load, extract, match) and receives this tracker's (landmarks, hypotheses,
        select; ``total`` = front + own).

        ``shared``: the frame's cache of the pass (:func:`run_trackers`): trackers whose
        landmarks come out the same (same offset and landmark settings) reuse the landmarks, and
        those whose hypothesis stream and count agree too reuse the hypotheses, computed once.
        ``offset``: (value, sigma, converged) of a lead tracker's offset estimate to use instead
        of this tracker's own, which then is not updated (``run_trackers(shared_offset=True)``).
        """
        cfg, calib, mc = self.cfg, self.calib, self.cfg.matcher
        t0 = time.perf_counter()
        if offset is not None:
            d_used, sig_used, conv_used = offset
        else:
            d_used = self.offset.value
            sig_used, conv_used = self._offset_sigma(), self.offset.converged
        var_sys = cfg.disparity_sigma_px ** 2 + (sig_used ** 2
                                                 if cfg.disparity_sigma_from_offset else 0.0)
        lkey = ("landmarks", d_used, var_sys, self.max_depth, cfg.bias_correction)  # one matcher
        if shared is not None and lkey in shared:
            matches, m_est, lms = shared[lkey]
        else:
            matches = _depth_gate(apply_disparity_offset(raw_matches, d_used,
                                                         mc.min_disparity_px),
                                  calib, self.max_depth)
            m_est = add_disparity_variance(matches, var_sys)   # the offset update: raw noise
            lms = (landmarks_from_matches(m_est, calib, cfg.bias_correction) if len(m_est)
                   else None)
            if shared is not None:
                shared[lkey] = (matches, m_est, lms)
        t4 = time.perf_counter()          # offset, depth gate and triangulation: "landmarks"
        t["landmarks"] = (t4 - t0) * 1e3
        n_lms = 0 if lms is None else len(lms)

        n_draw = self.hypothesis_count()

        def draw():
            """The frame's hypotheses from this tracker's hypothesis stream (shared when an
            earlier tracker drew them from the same stream state on the same landmarks)."""
            st = self.rng_hyp.bit_generator.state
            hkey = ("hypotheses", lkey, cfg.hypotheses, cfg.hypothesis_k,
                    st["state"]["state"], st["state"]["inc"], st["has_uint32"], st["uinteger"])
            entry = shared.get(hkey) if shared is not None else None
            if entry is None:
                # the full count's sets always come from the stream (cheap), so it advances
                # alike whatever count this tracker fits; HEIV only on the first n_draw
                entry = {"idx": draw_minimal_sets(lms, cfg.hypotheses, self.rng_hyp,
                                                  cfg.hypothesis_k),
                         "after": self.rng_hyp.bit_generator.state, "fits": {}}
                if shared is not None:
                    shared[hkey] = entry
            else:
                self.rng_hyp.bit_generator.state = entry["after"]
            if n_draw not in entry["fits"]:
                entry["fits"][n_draw] = fit_hypotheses(lms, entry["idx"][:n_draw])
            return entry["fits"][n_draw]

        prior = None
        if self.last_cov is not None:
            pc = self.last_cov + self.sig_d + self.floor_prior
            prior = Prior(SE3.from_matrix(self.last_motion), pc, "rotvec_left")

        est, motion, cov, n_h, reason = None, None, None, 0, ""
        if n_lms < cfg.min_landmarks:
            reason = f"{n_lms} landmarks < min_landmarks {cfg.min_landmarks}"
            t["hypotheses"] = t["select"] = 0.0
        else:
            try:
                keep = {} if self.on_estimate is not None else None
                est, motion, cov, n_h, reason = _estimate(lms, m_est, calib, cfg, prior,
                                                          self.rng, t, draw, keep)
            except (np.linalg.LinAlgError, ValueError, FloatingPointError) as e:
                est, motion, cov, reason = None, None, None, f"estimator error: {e}"
                t.setdefault("hypotheses", 0.0)
                t.setdefault("select", 0.0)
        n_inl = iters = 0
        p_in = -1.0
        method = cfg.selector
        if est is not None:
            method = est.method
            n_inl = int(np.sum(est.inliers))
            iters = int(est.iterations)
            pi = est.diagnostics.get("p_inlier")
            p_in = float(pi) if pi is not None and np.isfinite(pi) else -1.0
        if motion is None:
            status = "bridged"
            motion = self.last_motion.copy()
            base = self.last_cov if self.last_cov is not None else np.zeros((6, 6))
            cov = cfg.bridge_cov_inflation * (base + self.sig_d) + self.floor_bridge
        else:
            status = "ok"
        pose = self.poses[k - 1] @ motion
        pcov = compose_cov(self.poses[k - 1], self.pose_covs[k - 1], motion, cov)
        self.poses[k], self.pose_covs[k], self.motion_covs[k] = pose, pcov, cov
        if status == "ok":   # a bridged frame keeps the last estimated motion as the prediction
            if self.on_estimate is not None:
                self.on_estimate(k, est, keep.get("hypotheses"), lms, prior)
            self.last_motion, self.last_cov = motion, cov
            if cfg.estimate_disparity_offset and offset is None:
                t5 = time.perf_counter()
                # the offset-0 disparities of the quads used (same rows as the inlier mask)
                shift = np.array([0.0, 0.0, d_used, 0.0])
                m0 = Matches(matches.prev + shift, matches.curr + shift, matches.cov_prev,
                             matches.cov_curr)
                self.offset.update(m0, est.inliers, est.motion, calib, cfg.bias_correction,
                                   mc.min_disparity_px)
                t["select"] += (time.perf_counter() - t5) * 1e3
        own = (time.perf_counter() - t0) * 1e3
        self.own_ms += own
        t["total"] = t.get("front", 0.0) + own
        t.pop("front", None)
        rec = FrameRecord(k, timestamp, status, reason,
                          n_matches=len(matches), n_landmarks=n_lms, n_hypotheses=n_h,
                          n_inliers=n_inl, iterations=iters, p_inlier=p_in, method=method,
                          motion=motion, motion_cov=cov, pose=pose, pose_cov=pcov,
                          timings_ms=t, disparity_offset_px=d_used,
                          disparity_offset_sigma_px=sig_used, disparity_offset_converged=conv_used,
                          **counts)
        self.records.append(rec)
        return rec

    #: selectors that top the count up when too few hypotheses are self-consistent
    #: (:func:`emse3_cli.select.selectors.consistent_hypotheses`), so a low start is safe
    ADAPTIVE_SELECTORS = ("em-refine", "ransac-refine")

    def hypothesis_count(self) -> int:
        """Hypotheses to fit for the next frame: enough that ``clean_hypotheses`` of them are
        expected to be outlier-free, ``N = clean / w^k`` with k = ``hypothesis_k`` and w the
        inlier share (inliers / landmarks) of the last estimated frame, clipped to
        [``min_hypotheses``, ``hypotheses``]. Eq. 19 asks for one clean set with probability
        p; EM-SE(3) needs a cluster of them (with 32 and w = 0.5 the cap, the paper's 293,
        holds). The paper's fixed ``hypotheses`` when nothing is known yet, for the paper's
        own selectors (em, ransac) and with ``adaptive_hypotheses: false``. Depends only on
        this tracker's records, so a resumed run fits the same counts."""
        cfg = self.cfg
        if not cfg.adaptive_hypotheses or cfg.selector not in self.ADAPTIVE_SELECTORS:
            return cfg.hypotheses
        last = next((r for r in reversed(self.records)
                     if r.status == "ok" and r.n_landmarks > 0), None)
        if last is None:
            return cfg.hypotheses
        good = min(last.n_inliers / last.n_landmarks, 1.0) ** cfg.hypothesis_k
        n = cfg.hypotheses if good <= 0.0 else int(np.ceil(cfg.clean_hypotheses / good))
        return int(min(max(n, cfg.min_hypotheses), cfg.hypotheses))

    def _offset_sigma(self) -> float:
        """σ of the offset in use, px (0 when it is fixed by the config)."""
        return self.offset.sigma if self.cfg.estimate_disparity_offset else 0.0

    def state(self) -> dict:
        """Everything the next frame depends on, for a checkpoint (``--resume``): the records so
        far (poses and covariances are rebuilt from them), the random stream, the
        constant-velocity prior (last motion and covariance) and the disparity-offset evidence.
        Restored with :meth:`restore`, the tracker continues exactly as if never stopped."""
        return {"records": list(self.records), "rng": self.rng.bit_generator.state,
                "rng_hyp": self.rng_hyp.bit_generator.state,
                "last_motion": self.last_motion.copy(),
                "last_cov": None if self.last_cov is None else self.last_cov.copy(),
                "offset": self.offset.state(), "own_ms": self.own_ms}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` (of a tracker with the same config and sequence)."""
        recs = list(state["records"])
        if len(recs) > len(self.poses):
            raise ValueError(f"checkpoint holds {len(recs)} frames, the sequence {len(self.poses)}")
        self.records = recs
        for k, r in enumerate(recs):
            self.poses[k], self.pose_covs[k], self.motion_covs[k] = r.pose, r.pose_cov, r.motion_cov
        self.rng.bit_generator.state = state["rng"]
        self.rng_hyp.bit_generator.state = state["rng_hyp"]
        self.last_motion = np.array(state["last_motion"], float)
        self.last_cov = None if state["last_cov"] is None else np.array(state["last_cov"], float)
        self.offset.restore(state["offset"])
        self.own_ms = float(state["own_ms"])

    def result(self, timestamps: np.ndarray, wall_s: float) -> RunResult:
        n = len(self.records)
        return RunResult(tuple(self.records), self.poses[:n], self.pose_covs[:n],
                         self.motion_covs[:n], np.asarray(timestamps, float)[:n].copy(), wall_s,
                         n / wall_s if wall_s > 0 else 0.0, self.cfg)


@dataclass(frozen=True, eq=False)
class PassState:
    """Where a pass over a sequence stands after a finished frame: what ``--resume`` restores.

    Attributes
    ----------
    next_frame : int   the first frame still to do (frames 0 .. next_frame-1 are done)
    prev_feat : FrameFeatures   frame next_frame-1's features (matched against the next frame)
    trackers : list of dict   :meth:`Tracker.state` of each tracker, in config order
    front_ms : float   shared front-end time so far, ms
    wall_s : float   wall time of the pass so far, s
    """

    next_frame: int
    prev_feat: FrameFeatures
    trackers: list
    front_ms: float
    wall_s: float


_OFFSET_KEYS = ("estimate_disparity_offset", "disparity_offset_px", "disparity_offset_step_px",
                "disparity_offset_prior_sigma_px", "disparity_offset_max_px",
                "disparity_offset_min_disparity_px", "disparity_offset_max_depth_baselines",
                "disparity_offset_max_chi2_dof")


def _same_offset_settings(a: RunConfig, b: RunConfig) -> bool:
    return all(getattr(a, k) == getattr(b, k) for k in _OFFSET_KEYS)


def run_trackers(seq, configs: list[RunConfig],
                 on_frame: Callable[[int, FrameRecord], None] | None = None,
                 resume: PassState | None = None,
                 on_boundary: Callable[[int, Callable[[], PassState]], None] | None = None,
                 on_estimate: Callable | None = None,
                 shared_offset: bool = False) -> list[RunResult]:
    """One pass over a sequence for several trackers (e.g. selectors) sharing the front end.

    Each frame is loaded, its features extracted and matched to frame k-1 once (with the
    matcher of ``configs[0]``; all configs must have the same ``matcher``), then every tracker
    (:class:`Tracker`) estimates its own motion from the same raw quad matches. A tracker's
    records equal those of ``run_sequence`` with its config alone, but for one thing: a matcher
    that starts its temporal tracks from a prediction (KLT, ``predict_tracks``) takes it from the
    first tracker's motion, so the others' records can differ slightly from their runs alone.

    Parameters
    ----------
    seq : Sequence   (or any object with ``calib``, ``timestamps`` (N,), ``__len__`` and
        ``load(i) -> (left, right)`` uint8 (H, W))
    configs : list of RunConfig
    on_frame : callable(tracker index, FrameRecord), optional   called as each record is done
    resume : PassState, optional   continue after ``resume.next_frame - 1`` (a checkpoint of the
        same configs over the same sequence): the results equal those of an uninterrupted pass
    on_boundary : callable(k, state), optional   called after every tracker finished frame k,
        with a function returning the :class:`PassState` to continue from (for checkpoints);
        an exception it raises (an interrupt) ends the pass there
    on_estimate : callable(tracker index, k, estimate, hypotheses, landmarks, prior), optional
        read-only hook on every accepted estimate (:class:`Tracker`); results do not change
    shared_offset : bool   the first tracker's disparity-offset estimate (from its inliers) is
        the offset of every tracker whose offset settings equal its own; with it all of them
        triangulate the same landmarks and the hypothesis-based ones draw the same hypotheses,
        computed once per frame (the paper's comparison). Without it each tracker estimates
        its own offset, and landmarks and hypotheses are still computed once wherever the
        offsets agree (always, when the offset is fixed).

    Returns
    -------
    list of RunResult, one per config. With one config ``wall_s`` is the pass's wall time; with
    several it is the shared front end's time plus the tracker's own (what a run of that tracker
    alone would have taken, without the other trackers).
    """
    if not configs:
        raise ValueError("run_trackers needs at least one config")
    mc = configs[0].matcher
    if any(c.matcher != mc for c in configs[1:]):
        raise ValueError("trackers sharing a front end need the same matcher config")
    calib = seq.calib
    n = len(seq)
    trackers = [Tracker(c, calib, n, None if on_estimate is None else
                        (lambda *a, i=i: on_estimate(i, *a))) for i, c in enumerate(configs)]
    follows = [shared_offset and i > 0 and _same_offset_settings(c, configs[0])
               for i, c in enumerate(configs)]
    prefetch = configs[0].prefetch
    prev_feat: FrameFeatures | None = None
    front_ms = 0.0
    start, wall0 = 0, 0.0
    if resume is not None:
        if len(resume.trackers) != len(trackers):
            raise ValueError(f"checkpoint of {len(resume.trackers)} trackers, {len(trackers)} given")
        for tr, st in zip(trackers, resume.trackers):
            tr.restore(st)
        start, prev_feat = resume.next_frame, resume.prev_feat
        front_ms, wall0 = resume.front_ms, resume.wall_s

    def front(i: int):
        """Load and extract frame i: (features, load ms, extract ms)."""
        a = time.perf_counter()
        left, right = seq.load(i)
        b = time.perf_counter()
        f = extract_frame(left, right, calib, mc)
        return f, (b - a) * 1e3, (time.perf_counter() - b) * 1e3

    # frame k+1 is loaded and extracted in a worker thread while frame k is estimated (OpenCV
    # releases the GIL); results are identical to the sequential order
    pool = ThreadPoolExecutor(max_workers=1) if prefetch and n - start > 1 else None
    nxt = pool.submit(front, start) if pool is not None and start < n else None
    run_t0 = time.perf_counter()
    tk = run_t0

    def boundary(k: int, feat: FrameFeatures) -> None:
        if on_boundary is not None:
            on_boundary(k, lambda: PassState(k + 1, feat, [tr.state() for tr in trackers],
                                             front_ms, wall0 + time.perf_counter() - run_t0))

    try:
        for k in range(start, n):  # a loop over frames
            t: dict[str, float] = {}
            if pool is not None:
                feat, t["load"], t["extract"] = nxt.result()
                if k + 1 < n:
                    nxt = pool.submit(front, k + 1)
            else:
                feat, t["load"], t["extract"] = front(k)
            dy, dy_spread = vertical_disparity(feat.obs)
            counts = dict(n_left=feat.n_left, n_right=feat.n_right, n_stereo=len(feat),
                          stereo_dy_px=dy, stereo_dy_spread_px=dy_spread)
            ts = float(seq.timestamps[k])
            if k == 0:
                now = time.perf_counter()
                t["total"] = (now - tk) * 1e3
                front_ms += t["total"]
                tk = now
                for i, tr in enumerate(trackers):
                    rec = tr.first(ts, counts, dict(t))
                    if on_frame is not None:
                        on_frame(i, rec)
                prev_feat = feat
                boundary(k, feat)
                continue
            t2 = time.perf_counter()
            raw_matches = match_frames(prev_feat, feat, mc, _prediction(configs[0], trackers[0],
                                                                        calib))
            if mc.epipolar_mad_k is not None:
                on_row, _ = epipolar_gate(raw_matches, mc.epipolar_mad_k, mc.epipolar_floor_px)
                counts["n_epipolar_rejected"] = int((~on_row).sum())
                raw_matches = raw_matches.subset(on_row)
            now = time.perf_counter()
            t["match"] = (now - t2) * 1e3
            t["front"] = (now - tk) * 1e3        # wall time since the previous frame's end
            front_ms += t["front"]
            cache: dict = {}                     # landmarks and hypotheses of this frame
            lead = trackers[0]                   # its offset as it stands before frame k
            lead_offset = ((lead.offset.value, lead._offset_sigma(), lead.offset.converged)
                           if any(follows) else None)
            for i, tr in enumerate(trackers):
                rec = tr.step(k, ts, raw_matches, counts, dict(t), shared=cache,
                              offset=lead_offset if follows[i] else None)
                if on_frame is not None:
                    on_frame(i, rec)
            tk = time.perf_counter()
            prev_feat = carry_forward(feat, raw_matches, mc)   # feat, or tracks going on
            boundary(k, prev_feat)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return _results(trackers, seq.timestamps, wall0 + time.perf_counter() - run_t0, front_ms)


def _prediction(config: RunConfig, tracker: "Tracker", calib: StereoCalib) -> Prediction | None:
    """The constant-velocity motion prediction handed to the matcher (``predict_tracks``):
    the first tracker's last estimated motion T_prev_curr, None before it has one (the track
    then searches its full pyramid). Each feature kind decides whether it uses it (the
    descriptor kinds ignore it, see :data:`emse3_cli.features.KINDS`)."""
    if not config.predict_tracks or tracker.last_cov is None:
        return None
    return Prediction(tracker.last_motion, calib)


def _results(trackers: list, timestamps, wall_s: float, front_ms: float) -> list[RunResult]:
    """Each tracker's RunResult; with one tracker ``wall_s`` is its wall time, with several the
    shared front end's time plus its own (what a run of that tracker alone would have taken)."""
    if len(trackers) == 1:
        return [trackers[0].result(timestamps, wall_s)]
    return [tr.result(timestamps, (front_ms + tr.own_ms) * 1e-3) for tr in trackers]


def run_sequence(seq, config: RunConfig = RunConfig(),
                 on_frame: Callable[[FrameRecord], None] | None = None) -> RunResult:
    """Estimate the trajectory of a stereo sequence (module docstring): :func:`run_trackers`
    with one tracker.

    Parameters
    ----------
    seq : emse3_cli.io.sequences.Sequence   (or any object with ``calib``, ``timestamps`` (N,),
        ``__len__`` and ``load(i) -> (left, right)`` uint8 (H, W))
    config : RunConfig
    on_frame : callable, optional   called with each :class:`FrameRecord` as soon as it is done
        (for writing results as they go and for progress)

    Returns
    -------
    RunResult   one record per frame; poses and covariances finite everywhere.

    Raises
    ------
    UserError   from loading (a missing or unreadable image) or the matcher (size mismatch).
    """
    cb = None if on_frame is None else (lambda i, rec: on_frame(rec))
    return run_trackers(seq, [config], cb)[0]


def results_from_state(seq, configs: list[RunConfig], state: PassState) -> list[RunResult]:
    """The (partial) results a checkpointed pass holds: frames 0 .. next_frame-1 of each tracker."""
    trackers = []
    for cfg, st in zip(configs, state.trackers):
        trackers.append(Tracker(cfg, seq.calib, len(seq)))
        trackers[-1].restore(st)
    return _results(trackers, seq.timestamps, state.wall_s, state.front_ms)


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


def build_report(result: RunResult, seq=None) -> dict:
    """The figures of ``report.json`` (JSON-serialisable; undefined figures are None).

    Parameters
    ----------
    result : RunResult
    seq : Sequence, optional   for the name, layout and ground truth (``gt_poses`` (N, 4, 4))

    Returns
    -------
    dict   ``frames``, ``bridged_frames``, ``distance_m`` (estimated path length, m),
        ``loop_closure_error_m`` / ``_pct`` (final vs first position; % of distance travelled),
        ``fps``, ``selector``, ``wall_s``, ``median_stage_ms``, and ``gt`` (from
        :func:`evaluation.evaluate`: end point, RPE, ATE without alignment, KITTI devkit metric)
        when ground truth exists, else None.
    """
    from .metrics.evaluate import evaluate
    from .metrics.motion import CHI2_6_95_REPORT, frame_motion_nees
    from .metrics.trajectory import loop_closure_error, path_length
    lc_m, lc_pct = loop_closure_error(result.poses)
    frames = result.frames
    stages = STAGES + ("total",)
    med = {s: float(np.median([f.timings_ms.get(s, 0.0) for f in frames[1:]])) if len(frames) > 1
           else 0.0 for s in stages}
    rep = {
        "frames": len(frames),
        "bridged_frames": result.n_bridged,
        "bridged": [{"frame": f.index, "reason": f.reason} for f in frames
                    if f.status == "bridged"],
        "fallback_frames": [f.index for f in frames if f.reason.startswith("fallback")],
        "distance_m": path_length(result.poses),
        "loop_closure_error_m": lc_m,
        "loop_closure_error_pct": lc_pct,
        "fps": result.fps,
        "wall_s": result.wall_s,
        "selector": result.config.selector,
        "detector": result.config.matcher.detector,
        "median_stage_ms": med,
        "disparity_offset_px": frames[-1].disparity_offset_px if frames else 0.0,
        "disparity_offset_sigma_px": frames[-1].disparity_offset_sigma_px if frames else 0.0,
        "disparity_offset_converged_frame": next((f.index for f in frames
                                                  if f.disparity_offset_converged), None),
        "disparity_offset_estimated": result.config.estimate_disparity_offset,
        "median_inliers": float(np.median([f.n_inliers for f in frames[1:]])) if len(frames) > 1
        else 0.0,
        "rectification": rectification_summary(frames, result.config.matcher),
        "gt": None,
    }
    if seq is not None:
        rep["sequence"] = {"name": seq.name, "layout": seq.layout, "root": str(seq.root)}
        if seq.gt_poses is not None:
            gt = seq.gt_poses[:len(result.poses)]     # all of it, or a partial run's frames
            ev = evaluate(gt, result.poses)
            ne = frame_motion_nees(gt, result.poses, result.motion_covs)
            ok = np.array([f.status == "ok" for f in result.frames[1:]], bool)
            ne = ne[ok & np.isfinite(ne)]
            ev["motion_nees_mean"] = float(ne.mean()) if len(ne) else None
            ev["motion_nees_median"] = float(np.median(ne)) if len(ne) else None
            ev["motion_nees_below_95_share"] = float(np.mean(ne < CHI2_6_95_REPORT)) if len(ne) else None
            rep["gt"] = {k: ev[k] for k in (
                "end_point_error_m", "end_point_error_pct", "rpe_trans_rmse_m",
                "rpe_rot_rmse_deg", "ate_rmse_m", "kitti_t_err_pct", "kitti_r_err_deg_per_100m",
                "ate_aligned_rmse_m", "kitti_segments", "gt_distance_m", "motion_nees_mean",
                "motion_nees_median", "motion_nees_below_95_share", "t_dir_offset_yaw_deg",
                "t_dir_offset_pitch_deg")}
            rep["gt"]["source"] = seq.gt_source
    return rep
