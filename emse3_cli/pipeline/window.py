"""The sliding-window stereo bundle adjustment after the tracker (GTSAM, issue 30) [ours].

EM-SE(3) estimates each motion from two frames; nothing revisits a motion once chained. The
window refines the last K frames jointly with their landmark tracks, a fixed-lag smoother
(:class:`gtsam.BatchFixedLagSmoother`, Levenberg-Marquardt over the window, the frames that
leave marginalised into a prior) so the cost per frame stays flat:

- **tracks**: an inlier quad of the motion k-1 -> k whose observation at k-1 is the
  observation at k-1 of an inlier quad of k-2 -> k-1 continues that quad's landmark
  (:class:`TrackBook`; KLT points carry over with ``klt_continue_tracks``, SIFT matches chain
  because frame k's stereo matches are both the ``curr`` of k-1 -> k and the ``prev`` of
  k -> k+1); any other inlier quad starts a landmark seen at k-1 and k.
- **stereo factors**: ``GenericStereoFactor3D`` per observation (x_l, x_r, y_l) with
  ``Cal3_S2Stereo(f, f, 0, cx, cy, b)`` of the rectified calibration; x_r carries the disparity
  offset the tracker used for that frame (:func:`.frontend.landmarks_at_offset`), σ from the
  eq. 18 covariances with the systematic disparity term (the same the estimate used), inside a
  Huber kernel (``huber_k`` in σ). Only EM-SE(3)'s (the selector's) inliers.
- **between factors**: EM-SE(3)'s motion ``T_prev_curr[k]`` is frame k's initial value and a
  ``BetweenFactorPose3`` with its covariance, σ times ``motion_sigma_scale``: its own σ (1-2 mm,
  0.004 deg per frame on KITTI) is far below the real error (10 mm, 0.06 deg) and it sums the
  same image evidence the stereo factors hold, so unscaled it holds the window at the chained
  poses. A bridged frame gets its (inflated) bridge covariance and no landmark.
- **gauge**: frame 0 has a tight prior at the identity; every landmark a weak prior at its first
  triangulation, σ = ``landmark_prior_depths`` times its depth, so a far, short track that
  leaves the window is still determinate when it is marginalised (the
  ``IndeterminateSystemException`` of issue 30). Should the smoother throw all the same, the
  window restarts at the last estimate (``restarts`` in the summary).

Covariances in and out are the files' ``rotvec_left`` (translation first, ``R = Exp(φ) R̄``);
gtsam's Pose3 tangent is (rotation, translation) with a right perturbation ``T Exp(ξ)``:
``ξ = [[0, Rᵀ], [Rᵀ, 0]] [δt; φ]`` (:func:`to_gtsam_cov`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..types import StereoCalib
from .config import WindowConfig

__all__ = ["FrameObservations", "TrackBook", "WindowSmoother", "to_gtsam_cov", "from_gtsam_cov",
           "relative_motion_cov"]


@dataclass(frozen=True)
class FrameObservations:
    """The inlier quads of one motion k-1 -> k, as the window takes them.

    obs_prev, obs_curr : array, shape (M, 4)   (x_l, y_l, x_r, y_r) px at k-1 and k, the
        tracker's disparity offset applied to x_r
    sig_prev, sig_curr : array, shape (M, 3)   σ of (x_l, x_r, y_l), px
    """

    obs_prev: np.ndarray
    obs_curr: np.ndarray
    sig_prev: np.ndarray
    sig_curr: np.ndarray

    @staticmethod
    def from_landmarks(lms, inliers) -> "FrameObservations | None":
        """From a frame's :class:`~emse3_cli.types.Landmarks` (their ``noise`` holds the
        observations and eq. 18 covariances) and the estimate's inlier mask (N,)."""
        nz = lms.noise
        if nz is None or nz.obs_prev is None or nz.obs_curr is None:
            return None
        m = np.asarray(inliers, bool)

        def sig(c):   # (M, 2, 2, 2) -> σ of x_l, x_r, y_l
            return np.sqrt(np.stack([c[:, 0, 0, 0], c[:, 1, 0, 0], c[:, 0, 1, 1]], axis=1))
        return FrameObservations(np.asarray(nz.obs_prev)[m], np.asarray(nz.obs_curr)[m],
                                 sig(np.asarray(nz.cov_prev)[m]), sig(np.asarray(nz.cov_curr)[m]))


class TrackBook:
    """Landmark ids of the quads: an observation at k-1 that is the ``curr`` observation of an
    inlier quad of k-2 -> k-1 continues its landmark. Matched on the left-image point (x_l,
    y_l), which the disparity offset does not touch, mutual nearest within ``tol_px`` (SIFT
    points repeat exactly; a KLT point carried on can move by a few hundredths of a pixel)."""

    def __init__(self, tol_px: float = 0.75) -> None:
        self.tol2 = tol_px * tol_px
        self.open_xy = np.zeros((0, 2))        # (T, 2) px, the open ends at the last frame
        self.open_id = np.zeros(0, np.int64)   # (T,) their landmark ids
        self.next_id = 0

    def assign(self, obs_prev: np.ndarray, obs_curr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Landmark ids (M,) of the quads and whether each is new (M,) bool; the quads'
        observations at k become the open ends."""
        m = len(obs_prev)
        ids = np.full(m, -1, np.int64)
        if m and len(self.open_xy):
            d2 = ((obs_prev[:, None, :2] - self.open_xy[None]) ** 2).sum(-1)    # (M, T)
            j = d2.argmin(1)
            mutual = d2.argmin(0)[j] == np.arange(m)
            ok = mutual & (d2[np.arange(m), j] <= self.tol2)
            ids[ok] = self.open_id[j[ok]]
        new = ids < 0
        ids[new] = self.next_id + np.arange(int(new.sum()))
        self.next_id += int(new.sum())
        self.open_xy = np.array(obs_curr[:, :2], float)
        self.open_id = ids.copy()
        return ids, new

    def reset(self) -> None:
        self.open_xy = np.zeros((0, 2))
        self.open_id = np.zeros(0, np.int64)


_SWAP = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])


def to_gtsam_cov(cov: np.ndarray, R: np.ndarray) -> np.ndarray:
    """A motion covariance ``rotvec_left`` (translation first) of a pose with rotation R ->
    gtsam's Pose3 tangent (rotation first, right perturbation). cov (6, 6), R (3, 3)."""
    J = _SWAP @ np.kron(np.eye(2), R.T)       # [ω; v] = [[0, Rᵀ], [Rᵀ, 0]] [δt; φ]
    return J @ cov @ J.T


def from_gtsam_cov(cov_g: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_gtsam_cov`."""
    J = _SWAP @ np.kron(np.eye(2), R.T)
    return J.T @ cov_g @ J


def relative_motion_cov(joint_g: np.ndarray, T_ab) -> np.ndarray:
    """Covariance of ``T_ab = T_a⁻¹ T_b`` in gtsam's tangent from the joint (12, 12) of
    (ξ_a, ξ_b): ``ξ_ab ≈ ξ_b - Ad(T_ab⁻¹) ξ_a``."""
    J = np.hstack([-T_ab.inverse().AdjointMap(), np.eye(6)])
    return J @ joint_g @ J.T


class WindowSmoother:
    """The fixed-lag smoother of one tracker (module docstring).

    Call :meth:`observe` with a frame's inlier observations (before :meth:`add_frame` of that
    frame; a frame without them has none), :meth:`add_frame` for every frame k >= 1 in order,
    then :meth:`finish`: the smoothed poses (N, 4, 4), each frame's as it stood when it left
    the window (the last solve in which it was the oldest frame), and the smoother's marginal
    motion covariances (N, 6, 6) ``rotvec_left``.
    """

    def __init__(self, cfg: WindowConfig, calib: StereoCalib, n: int) -> None:
        import gtsam
        self.g = gtsam
        self.cfg = cfg
        self.K = gtsam.Cal3_S2Stereo(calib.f, calib.f, 0.0, calib.cx, calib.cy, calib.baseline)
        self.calib = calib
        self.poses = np.zeros((n, 4, 4))
        self.poses[0] = np.eye(4)
        self.motion_covs = np.zeros((n, 6, 6))
        self.done = np.zeros(n, bool)           # pose k taken (it left the window)
        self.done[0] = True
        self.tracks = TrackBook(cfg.track_tol_px)
        self.seen: dict[int, dict] = {}         # frame -> landmark id -> (obs (4,), σ (3,))
        self.last_seen: dict[int, int] = {}     # landmark id -> last frame that saw it
        self._slots: list = []                  # (position, pose key, landmark key) of the
        self.where: dict = {}                   # new stereo factors; (keys) -> smoother index
        self.pending: FrameObservations | None = None
        self.times_ms: list[float] = []
        self.restarts = 0
        self.n_factors = 0
        self._start(0, gtsam.Pose3(), 1e-6)

    # -- the graph ---------------------------------------------------------------------------
    def _start(self, k: int, pose, sigma: float) -> None:
        """A new smoother whose first frame k has a prior at ``pose`` (σ ``sigma``, m and rad)."""
        g = self.g
        self._slots, self.where = [], {}
        if self.cfg.solver == "batch":
            params = g.LevenbergMarquardtParams()
            params.setMaxIterations(self.cfg.max_iterations)
            params.setRelativeErrorTol(1e-6)
            self.smoother = g.BatchFixedLagSmoother(self.cfg.frames - 0.5, params)
        else:
            params = g.ISAM2Params()
            params.relinearizeSkip = 1
            params.setRelinearizeThreshold(0.01)
            self.smoother = g.IncrementalFixedLagSmoother(self.cfg.frames - 0.5, params)
        self.first = k
        self.est = {k: pose}
        graph = g.NonlinearFactorGraph()
        graph.add(g.PriorFactorPose3(g.symbol("x", k), pose,
                                     g.noiseModel.Isotropic.Sigma(6, sigma)))
        vals = g.Values()
        vals.insert(g.symbol("x", k), pose)
        ts = g.FixedLagSmootherKeyTimestampMap()
        ts.insert((g.symbol("x", k), float(k)))
        self.smoother.update(graph, vals, ts)
        self.tracks.reset()

    def observe(self, obs: FrameObservations | None) -> None:
        """The inlier observations of the next :meth:`add_frame`."""
        self.pending = obs

    def _stereo(self, graph, xk: int, lk: int, o: np.ndarray, s: np.ndarray) -> None:
        g = self.g
        self._slots.append((graph.size(), xk, lk))     # where it sits among the new factors
        noise = g.noiseModel.Diagonal.Sigmas(s)
        if self.cfg.huber_k is not None:
            noise = g.noiseModel.Robust.Create(
                g.noiseModel.mEstimator.Huber.Create(self.cfg.huber_k), noise)
        graph.add(g.GenericStereoFactor3D(g.StereoPoint2(o[0], o[2], o[1]), noise, xk, lk,
                                          self.K))

    def _landmark(self, pose, o: np.ndarray):
        """World point of a stereo observation o (4,) seen from ``pose`` (gtsam.Pose3)."""
        c = self.calib
        z = c.f * c.baseline / max(o[0] - o[2], 1e-3)
        p = np.array([(o[0] - c.cx) * z / c.f, (o[1] - c.cy) * z / c.f, z])
        return pose.transformFrom(p), z

    def add_frame(self, k: int, motion: np.ndarray, cov: np.ndarray) -> None:
        """Frame k: EM-SE(3)'s (or the bridge's) motion T_prev_curr (4, 4) and covariance (6, 6)
        ``rotvec_left``, with the observations given to :meth:`observe` (None: none)."""
        g = self.g
        t0 = time.perf_counter()
        obs, self.pending = self.pending, None
        if k - 1 not in self.est:                      # only after a restart gone wrong
            raise RuntimeError(f"window: frame {k - 1} is not in the window")
        prev = self.est[k - 1]
        M = g.Pose3(motion)
        graph = g.NonlinearFactorGraph()
        vals = g.Values()
        ts = g.FixedLagSmootherKeyTimestampMap()
        xk, xp = g.symbol("x", k), g.symbol("x", k - 1)
        s = self.cfg.motion_sigma_scale
        cg = to_gtsam_cov(cov, motion[:3, :3]) * s * s
        cg = 0.5 * (cg + cg.T) + 1e-12 * np.eye(6)
        graph.add(g.BetweenFactorPose3(xp, xk, M, g.noiseModel.Gaussian.Covariance(cg)))
        pose_k = prev.compose(M)
        vals.insert(xk, pose_k)
        ts.insert((xk, float(k)))
        if obs is not None and len(obs.obs_prev):
            ids, new = self.tracks.assign(obs.obs_prev, obs.obs_curr)
            w = self.cfg.landmark_prior_depths
            seen = self.seen.setdefault(k, {})
            for i in range(len(ids)):  # a loop over the frame's inlier quads
                lk = g.symbol("l", int(ids[i]))
                self.last_seen[int(ids[i])] = k
                seen[int(ids[i])] = (obs.obs_curr[i], obs.sig_curr[i])
                if new[i]:
                    self.seen.setdefault(k - 1, {})[int(ids[i])] = (obs.obs_prev[i],
                                                                     obs.sig_prev[i])
                    p, z = self._landmark(prev, obs.obs_prev[i])
                    vals.insert(lk, p)
                    graph.add(g.PriorFactorPoint3(lk, p, g.noiseModel.Isotropic.Sigma(
                        3, w * max(z, 1.0))))
                    self._stereo(graph, xp, lk, obs.obs_prev[i], obs.sig_prev[i])
                self._stereo(graph, xk, lk, obs.obs_curr[i], obs.sig_curr[i])
                ts.insert((lk, float(k)))
        else:
            self.tracks.reset()
        self.n_factors += graph.size()
        self._leaving(k)
        remove, remove_keys = self._condition(k - self.cfg.frames, graph)
        slots, self._slots = self._slots, []
        try:
            self.smoother.update(graph, vals, ts, remove)
            if self.cfg.solver != "batch":      # where iSAM2 put the stereo factors
                idx = list(self.smoother.getISAM2Result().getNewFactorsIndices())
                if len(idx) == graph.size():
                    for pos, xk_, lk_ in slots:
                        self.where[(xk_, lk_)] = idx[pos]
            for key in remove_keys:
                self.where.pop(key, None)
            if self.cfg.solver != "batch":      # iSAM2: one Gauss-Newton step per update
                for _ in range(self.cfg.max_iterations - 1):
                    self.smoother.update()
            est = self.smoother.calculateEstimate()
        except RuntimeError:        # e.g. IndeterminateSystemException despite the gauges
            self.restarts += 1
            self._flush()
            self._start(k - 1, prev, 1e-6)
            self.tracks.reset()
            self.observe(None)
            self.add_frame(k, motion, cov)
            return
        self.est = {j: est.atPose3(g.symbol("x", j))
                    for j in range(max(self.first, k - self.cfg.frames + 1), k + 1)}
        self._motion_cov(k)
        self.times_ms.append((time.perf_counter() - t0) * 1e3)

    def _leaving(self, k: int) -> None:
        """Before frame k's update: the frame that leaves in it keeps its pose as it stands."""
        j = k - self.cfg.frames
        if j >= self.first and j in self.est and not self.done[j]:
            self.poses[j] = self.est[j].matrix()
            self.done[j] = True

    def _condition(self, j: int, graph) -> list[int]:
        """Frame j leaves in the next update: each landmark it saw that later frames see too
        trades its stereo factor at j for a prior, the point triangulated from that observation
        at pose j as it stands (its eq. 16 covariance rotated into the world, the same Huber
        kernel). So frame j's marginal reaches only frame j+1 (and the landmarks that end at
        j), not every track it saw: no dense fill-in, the cost per frame stays flat; the past
        still anchors the tracks. Returns the smoother's indices of the factors to remove."""
        g = self.g
        obs = self.seen.pop(j, None)
        if not obs or j < self.first or j not in self.est:
            return [], []
        going = {lid for lid in obs if self.last_seen.get(lid, -1) > j}
        if not going:
            return [], []
        xj = g.symbol("x", j)
        lkeys = {g.symbol("l", lid): lid for lid in going}
        remove_keys = [(xj, lk) for lk in lkeys]
        remove = self._indices(xj, lkeys, remove_keys)
        pose = self.est[j]
        R = pose.rotation().matrix()
        c = self.calib
        for lid in going:  # a loop over the tracks that go on
            o, sg = obs[lid]
            d = max(o[0] - o[2], 1e-3)
            u, v = o[0] - c.cx, o[1] - c.cy
            b = c.baseline
            p = np.array([u * b / d, v * b / d, c.f * b / d])
            J = np.array([[b / d - u * b / d ** 2, u * b / d ** 2, 0.0],
                          [-v * b / d ** 2, v * b / d ** 2, b / d],
                          [-c.f * b / d ** 2, c.f * b / d ** 2, 0.0]])
            cw = R @ (J * sg ** 2) @ J.T @ R.T
            noise = g.noiseModel.Gaussian.Covariance(0.5 * (cw + cw.T) + 1e-12 * np.eye(3))
            if self.cfg.huber_k is not None:
                noise = g.noiseModel.Robust.Create(
                    g.noiseModel.mEstimator.Huber.Create(self.cfg.huber_k), noise)
            graph.add(g.PriorFactorPoint3(g.symbol("l", lid), pose.transformFrom(p), noise))
        return remove, remove_keys

    def _indices(self, xj: int, lkeys: dict, remove_keys: list) -> list[int]:
        """The smoother's indices of the stereo factors (xj, l) for the landmark keys
        ``lkeys``: from where iSAM2 said it put them, each checked; else by a scan."""
        factors = self.smoother.getFactors()
        known = [self.where.get(key) for key in remove_keys]
        if all(i is not None for i in known):
            ok = True
            for i, (_, lk) in zip(known, remove_keys):  # a loop over the factors to remove
                f = factors.at(i)
                keys = None if f is None else f.keys()
                if keys is None or len(keys) != 2 or keys[0] != xj or keys[1] != lk:
                    ok = False
                    break
            if ok:
                return known
        remove = []
        for i in range(factors.size()):  # a loop over the window's factors
            f = factors.at(i)
            if f is None:
                continue
            keys = f.keys()
            if len(keys) == 2 and keys[0] == xj and keys[1] in lkeys:
                remove.append(i)
        return remove

    def _motion_cov(self, k: int) -> None:
        """The smoother's marginal covariance of the motion into the window's oldest frame but
        one, T_prev_curr[j] with j = k - K + 2 (both ends still in the window)."""
        j = k - self.cfg.frames + 2
        if j - 1 >= self.first and j <= k:
            self._cov_of(j)

    def _cov_of(self, j: int) -> None:
        g = self.g
        keys = g.KeyVector([g.symbol("x", j - 1), g.symbol("x", j)])
        try:
            if self.cfg.solver == "batch":
                marg = g.Marginals(self.smoother.getFactors(), self.smoother.calculateEstimate())
                joint = marg.jointMarginalCovariance(keys).fullMatrix()
            else:              # from iSAM2's Bayes tree, no new elimination
                joint = self.smoother.getISAM2().jointMarginalCovariance(keys).fullMatrix()
        except RuntimeError:
            return
        T_ab = self.est[j - 1].between(self.est[j])
        self.motion_covs[j] = from_gtsam_cov(relative_motion_cov(joint, T_ab),
                                             T_ab.rotation().matrix())

    def _flush(self) -> None:
        """Every frame still in the window keeps its pose as it stands."""
        for j, p in self.est.items():
            if not self.done[j]:
                self.poses[j] = p.matrix()
                self.done[j] = True

    def finish(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(poses (n, 4, 4), motion covariances (n, 6, 6)) after frame n-1."""
        last = max(self.est)
        for j in range(self.first + 1, last + 1):
            if j - 1 in self.est and not self.motion_covs[j].any():
                self._cov_of(j)
        self._flush()
        return self.poses[:n].copy(), self.motion_covs[:n].copy()

    def summary(self) -> dict:
        """report.json's ``window``: the settings and the smoother's cost."""
        c = self.cfg
        t = np.array(self.times_ms) if self.times_ms else np.zeros(1)
        return {"frames": c.frames, "motion_sigma_scale": c.motion_sigma_scale,
                "huber_k": c.huber_k, "landmarks": int(self.tracks.next_id),
                "factors": int(self.n_factors), "restarts": int(self.restarts),
                "median_ms": float(np.median(t)), "max_ms": float(t.max())}
