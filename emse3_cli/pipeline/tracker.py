"""The tracker: evidence -> motions (METHOD.md sections 2-3, Algorithm 1; LIBVISO2's split).

One :class:`Tracker` per selector config. Per frame k >= 1, from the front end's raw quads
(:mod:`.frontend`), :meth:`Tracker.step` runs these steps, each a method:

1. ``_offset_in_use``: the disparity offset of this frame (its own estimate, or a lead
   tracker's in a shared-offset pass).
2. ``_landmarks``: the offset applied, the depth gate and the triangulation
   (:func:`.frontend.landmarks_at_offset`), cached across the trackers of a pass that agree.
3. ``_hypothesis_source``: the frame's ``RunConfig.hypotheses`` 6-point HEIV hypotheses (eq. 19
   default 293), drawn from the tracker's own stream; cached across trackers whose stream
   state (the PCG64 internals) and count agree.
4. ``_prior`` and :func:`.estimate.estimate`: the configured selector of :data:`emse3_cli.select.REGISTRY`
   with the constant-velocity prior ``M_t = M_{t-1}``, ``Σ_t = Σ_{t-1} + Σ_Δ`` (Algorithm 1
   step 2), on the evidence its entry needs; the fallback selector when it fails its checks.
5. ``_bridge``: a frame that cannot be estimated (fewer than ``min_landmarks`` landmarks, e.g. a
   black image; fewer than ``min_inliers`` inliers; a failed or non-finite estimate; an
   implausible motion beyond ``max_trans_m`` / ``max_rot_rad``) is *bridged*: its motion is the
   prediction (the previous motion) and its covariance the prediction's, inflated by
   ``bridge_cov_inflation`` and floored; the frame's ``status`` says ``"bridged"`` and
   ``reason`` why. Nothing non-finite reaches the result.
6. ``_chain``: ``T_world_cam[k] = T_world_cam[k-1] @ T_prev_curr[k]`` and the covariance
   propagation of :mod:`emse3_cli.trajectory`.
7. ``_accept``: an estimated frame becomes the next prediction and informs the disparity-offset
   estimate (:class:`emse3_cli.offset.OffsetEstimator`), unless a look-ahead over the first
   frames (``disparity_offset_lookahead_frames``, :meth:`Tracker.hold_offset`) holds it.

The tracker's output is its :class:`~.report.FrameRecord` list and chained poses
(:meth:`Tracker.result`); whatever runs after the tracker (a window smoother) takes those.
No printing and no files here.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..features import Prediction
from ..geometry import SE3
from ..hypotheses import draw_minimal_sets, fit_hypotheses
from ..offset import OffsetEstimator
from ..select import Prior, get_selector
from ..trajectory import compose_cov
from ..types import Landmarks, Matches, MotionEstimate
from .config import RunConfig
from .estimate import estimate
from .frontend import landmarks_at_offset
from .report import STAGES, FrameRecord, RunResult

__all__ = ["Tracker"]


class Tracker:
    """One selector's half of the pipeline: landmarks, estimate, prior, offset, chaining.

    The front end (load, extract, match; :func:`.passes.run_trackers`) is shared by every
    tracker of a pass; each tracker keeps its own random stream (``RunConfig.seed``),
    constant-velocity prior, disparity-offset estimate and chained trajectory, so a tracker in a
    shared pass produces exactly the records that ``run_sequence`` with its config alone produces.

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
                                      cfg.disparity_offset_max_chi2_dof,
                                      segment_frames=cfg.disparity_offset_segment_frames)
        self.hold_until = 0            # frames before this use the look-ahead's offset, fixed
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

    def unreadable(self, k: int, timestamp: float, reason: str, counts: dict,
                   t: dict) -> FrameRecord:
        """Frame k without matches to frame k-1, one of the two being unreadable
        (:class:`~emse3_cli.errors.FrameUnreadable`, :mod:`.passes`): bridged with ``reason``
        (frame 0: the identity). ``counts``: its feature counts ({} when none); ``t``: timings."""
        t.update({s: t.get(s, 0.0) for s in STAGES})
        counts = {"n_left": 0, "n_right": 0, "n_stereo": 0, **counts}
        if k == 0:
            motion, cov, pose, pcov = np.eye(4), np.zeros((6, 6)), np.eye(4), np.zeros((6, 6))
            self.poses[0] = pose
        else:
            motion, cov = self._bridge()
            pose, pcov = self._chain(k, motion, cov)
        rec = FrameRecord(k, timestamp, "bridged", reason, n_matches=0, n_landmarks=0,
                          n_hypotheses=0, timings_ms=t, motion=motion, motion_cov=cov,
                          pose=pose, pose_cov=pcov, disparity_offset_px=self.offset.value,
                          disparity_offset_sigma_px=self._offset_sigma(),
                          disparity_offset_converged=self.offset.converged,
                          **self._estimate_fields(None), **counts)
        self.records.append(rec)
        return rec

    def step(self, k: int, timestamp: float, raw_matches: Matches, counts: dict,
             t: dict, shared: dict | None = None, offset: tuple | None = None) -> FrameRecord:
        """Frame k >= 1 from its raw quad matches with frame k-1; ``t`` holds the front end's
        timings (load, extract, match) and receives this tracker's (landmarks, hypotheses,
        select; ``total`` = front + own).

        ``shared``: the frame's cache of the pass (:func:`.passes.run_trackers`): trackers whose
        landmarks come out the same (same offset and landmark settings) reuse the landmarks, and
        those whose hypothesis stream and count agree too reuse the hypotheses, computed once.
        ``offset``: (value, sigma, converged) of a lead tracker's offset estimate to use instead
        of this tracker's own, which then is not updated (``run_trackers(shared_offset=True)``).
        """
        cfg = self.cfg
        t0 = time.perf_counter()
        d_used, sig_used, conv_used = self._offset_in_use(offset)
        lkey, matches, m_est, lms = self._landmarks(raw_matches, d_used, sig_used, shared)
        t["landmarks"] = (time.perf_counter() - t0) * 1e3   # offset, depth gate, triangulation
        n_lms = 0 if lms is None else len(lms)
        draw = self._hypothesis_source(lms, lkey, shared)
        prior = self._prior()

        est, motion, cov, n_h, reason = None, None, None, 0, ""
        keep = {} if self.on_estimate is not None else None
        if n_lms < cfg.min_landmarks:
            reason = f"{n_lms} landmarks < min_landmarks {cfg.min_landmarks}"
            t["hypotheses"] = t["select"] = 0.0
        else:
            try:
                est, motion, cov, n_h, reason = estimate(lms, m_est, self.calib, cfg, prior,
                                                         self.rng, t, draw, keep)
            except (np.linalg.LinAlgError, ValueError, FloatingPointError) as e:
                est, motion, cov, reason = None, None, None, f"estimator error: {e}"
                t.setdefault("hypotheses", 0.0)
                t.setdefault("select", 0.0)
        status = "ok" if motion is not None else "bridged"
        if motion is None:
            motion, cov = self._bridge()
        pose, pcov = self._chain(k, motion, cov)
        if status == "ok":   # a bridged frame keeps the last estimated motion as the prediction
            if self.on_estimate is not None:
                self.on_estimate(k, est, keep.get("hypotheses"), lms, prior)
            self._accept(k, est, motion, cov, matches, d_used, offset, t)
        own = (time.perf_counter() - t0) * 1e3
        self.own_ms += own
        t["total"] = t.get("front", 0.0) + own
        t.pop("front", None)
        rec = FrameRecord(k, timestamp, status, reason,
                          n_matches=len(matches), n_landmarks=n_lms, n_hypotheses=n_h,
                          timings_ms=t, motion=motion, motion_cov=cov, pose=pose, pose_cov=pcov,
                          disparity_offset_px=d_used, disparity_offset_sigma_px=sig_used,
                          disparity_offset_converged=conv_used,
                          **self._estimate_fields(est), **counts)
        self.records.append(rec)
        return rec

    # -- the steps of :meth:`step` -----------------------------------------------------------
    def _offset_in_use(self, offset: tuple | None) -> tuple[float, float, bool]:
        """(value, sigma, converged) of the disparity offset this frame uses: a lead tracker's
        (``offset``) or this tracker's own estimate."""
        return offset if offset is not None else self.offset_in_use()

    def _landmarks(self, raw_matches: Matches, d_used: float, sig_used: float,
                   shared: dict | None):
        """The frame's landmarks at offset ``d_used`` (:func:`.frontend.landmarks_at_offset`),
        from the pass's cache when a tracker with the same landmark settings made them.
        Returns (cache key, matches, matches with the added variance, landmarks or None)."""
        cfg = self.cfg
        var_sys = cfg.disparity_sigma_px ** 2 + (sig_used ** 2
                                                 if cfg.disparity_sigma_from_offset else 0.0)
        lkey = ("landmarks", d_used, var_sys, self.max_depth, cfg.bias_correction)  # one matcher
        if shared is not None and lkey in shared:
            matches, m_est, lms = shared[lkey]
        else:
            matches, m_est, lms = landmarks_at_offset(raw_matches, d_used, var_sys, self.calib,
                                                      self.max_depth,
                                                      cfg.matcher.min_disparity_px,
                                                      cfg.bias_correction)
            if shared is not None:
                shared[lkey] = (matches, m_est, lms)
        return lkey, matches, m_est, lms

    def _hypothesis_source(self, lms: Landmarks | None, lkey: tuple,
                           shared: dict | None) -> Callable[[], object]:
        """``draw()``: the frame's hypotheses from this tracker's hypothesis stream, shared when
        an earlier tracker of the pass drew them from the same stream state (the PCG64 internals
        of ``rng_hyp``) on the same landmarks. The full count's minimal sets always come from
        the stream (cheap), so it advances alike whatever count this tracker fits; HEIV fits
        only the first :meth:`hypothesis_count`."""
        cfg = self.cfg
        n_draw = self.hypothesis_count()

        def draw():
            st = self.rng_hyp.bit_generator.state
            hkey = ("hypotheses", lkey, cfg.hypotheses, cfg.hypothesis_k,
                    st["state"]["state"], st["state"]["inc"], st["has_uint32"], st["uinteger"])
            entry = shared.get(hkey) if shared is not None else None
            if entry is None:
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
        return draw

    def _prior(self) -> Prior | None:
        """The constant-velocity prior (Algorithm 1 step 2), None before the first estimate."""
        if self.last_cov is None:
            return None
        pc = self.last_cov + self.sig_d + self.floor_prior
        return Prior(SE3.from_matrix(self.last_motion), pc, "rotvec_left")

    def _bridge(self) -> tuple[np.ndarray, np.ndarray]:
        """A bridged frame's motion (the prediction) and covariance (inflated and floored)."""
        base = self.last_cov if self.last_cov is not None else np.zeros((6, 6))
        cov = self.cfg.bridge_cov_inflation * (base + self.sig_d) + self.floor_bridge
        return self.last_motion.copy(), cov

    def _chain(self, k: int, motion: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose k and its covariance from pose k-1 and the motion; stored in the trajectory."""
        pose = self.poses[k - 1] @ motion
        pcov = compose_cov(self.poses[k - 1], self.pose_covs[k - 1], motion, cov)
        self.poses[k], self.pose_covs[k], self.motion_covs[k] = pose, pcov, cov
        return pose, pcov

    def _accept(self, k: int, est: MotionEstimate, motion: np.ndarray, cov: np.ndarray,
                matches: Matches, d_used: float, offset: tuple | None, t: dict) -> None:
        """An estimated frame: the next prediction, and (with its own offset estimate) the
        offset update from the offset-0 disparities of the quads used (timed into select).
        Frames k < :attr:`hold_until` informed the look-ahead already (:meth:`hold_offset`):
        they use its offset and add nothing."""
        cfg = self.cfg
        self.last_motion, self.last_cov = motion, cov
        if cfg.estimate_disparity_offset and offset is None and k >= self.hold_until:
            t5 = time.perf_counter()
            # the offset-0 disparities of the quads used (same rows as the inlier mask)
            shift = np.array([0.0, 0.0, d_used, 0.0])
            m0 = Matches(matches.prev + shift, matches.curr + shift, matches.cov_prev,
                         matches.cov_curr)
            self.offset.update(m0, est.inliers, est.motion, self.calib, cfg.bias_correction,
                               cfg.matcher.min_disparity_px)
            t["select"] += (time.perf_counter() - t5) * 1e3

    def _estimate_fields(self, est: MotionEstimate | None) -> dict:
        """The FrameRecord fields of the estimate (method, inliers, iterations, p_inlier)."""
        if est is None:
            return dict(method=self.cfg.selector, n_inliers=0, iterations=0, p_inlier=-1.0)
        pi = est.diagnostics.get("p_inlier")
        return dict(method=est.method, n_inliers=int(np.sum(est.inliers)),
                    iterations=int(est.iterations),
                    p_inlier=float(pi) if pi is not None and np.isfinite(pi) else -1.0)

    # -- what the pass and the checkpoints use -----------------------------------------------
    def hypothesis_count(self) -> int:
        """Hypotheses to fit for the next frame: enough that ``clean_hypotheses`` of them are
        expected to be outlier-free, ``N = clean / w^k`` with k = ``hypothesis_k`` and w the
        inlier share (inliers / landmarks) of the last estimated frame, clipped to
        [``min_hypotheses``, ``hypotheses``]. Eq. 19 asks for one clean set with probability
        p; EM-SE(3) needs a cluster of them (with 32 and w = 0.5 the cap, the paper's 293,
        holds). The paper's fixed ``hypotheses`` when nothing is known yet, for the selectors
        that do not top the count up themselves (the registry entry's ``adaptive``: em, ransac,
        pnp) and with ``adaptive_hypotheses: false``. Depends only on this tracker's records,
        so a resumed run fits the same counts."""
        cfg = self.cfg
        if not cfg.adaptive_hypotheses or not get_selector(cfg.selector).adaptive:
            return cfg.hypotheses
        last = next((r for r in reversed(self.records)
                     if r.status == "ok" and r.n_landmarks > 0), None)
        if last is None:
            return cfg.hypotheses
        good = min(last.n_inliers / last.n_landmarks, 1.0) ** cfg.hypothesis_k
        n = cfg.hypotheses if good <= 0.0 else int(np.ceil(cfg.clean_hypotheses / good))
        return int(min(max(n, cfg.min_hypotheses), cfg.hypotheses))

    def matcher_prediction(self) -> Prediction | None:
        """The constant-velocity motion prediction handed to the matcher (``predict_tracks``):
        the last estimated motion T_prev_curr, None before there is one (the track then
        searches its full pyramid). Each feature kind decides whether it uses it (the
        descriptor kinds ignore it, see :data:`emse3_cli.features.KINDS`)."""
        if not self.cfg.predict_tracks or self.last_cov is None:
            return None
        return Prediction(self.last_motion, self.calib)

    def _offset_sigma(self) -> float:
        """σ of the offset in use, px (0 when it is fixed by the config)."""
        return self.offset.sigma if self.cfg.estimate_disparity_offset else 0.0

    def hold_offset(self, offset_state: dict, until: int) -> None:
        """Start from a look-ahead's offset evidence (:meth:`OffsetEstimator.state` after frames
        0 .. ``until``-1 of a first pass, :func:`.passes.run_trackers`): frames before ``until``
        are chained with that settled offset and do not add their evidence again; from frame
        ``until`` on the estimate goes on learning as usual."""
        self.offset.restore(offset_state)
        self.hold_until = int(until)

    def offset_in_use(self) -> tuple[float, float, bool]:
        """(value, sigma, converged) of this tracker's own offset estimate as it stands."""
        return self.offset.value, self._offset_sigma(), self.offset.converged

    def state(self) -> dict:
        """Everything the next frame depends on, for a checkpoint (``--resume``): the records so
        far (poses and covariances are rebuilt from them), the random stream, the
        constant-velocity prior (last motion and covariance) and the disparity-offset evidence.
        Restored with :meth:`restore`, the tracker continues exactly as if never stopped."""
        return {"records": list(self.records), "rng": self.rng.bit_generator.state,
                "rng_hyp": self.rng_hyp.bit_generator.state,
                "last_motion": self.last_motion.copy(),
                "last_cov": None if self.last_cov is None else self.last_cov.copy(),
                "offset": self.offset.state(), "own_ms": self.own_ms,
                "hold_until": self.hold_until}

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
        self.hold_until = int(state.get("hold_until", 0))
        self.own_ms = float(state["own_ms"])

    def result(self, timestamps: np.ndarray, wall_s: float) -> RunResult:
        n = len(self.records)
        return RunResult(tuple(self.records), self.poses[:n], self.pose_covs[:n],
                         self.motion_covs[:n], np.asarray(timestamps, float)[:n].copy(), wall_s,
                         n / wall_s if wall_s > 0 else 0.0, self.cfg)
