"""Rendered stereo sequences: frames in memory (:class:`Renderer`) or a folder ``emse3 run`` reads.

The folder (generic layout, see :func:`emse3_cli.io.open.open_sequence`)::

    left/000000.png ...      rectified left images, 8-bit gray
    right/000000.png ...     rectified right images
    calib.yaml               f, cx, cy, baseline, width, height, rate_hz (the *nominal*
                             calibration: an injected disparity bias is in the images only;
                             with ``rig_error`` it differs from the rendering rig by those
                             amounts, :func:`written_calibration`)
    groundtruth_kitti.txt    exact T_cam0_camk of the left camera, KITTI format (found by run)
    groundtruth_tum.txt      the same as TUM (t x y z qx qy qz qw), t = k / rate_hz
    scene.yaml               the resolved RenderConfig: ``emse3 render --config scene.yaml``
                             regenerates the same images bit for bit

Every file is written to a temporary name and renamed, so an interrupted render never leaves a
half-written image; ``scene.yaml`` is written last and marks a complete folder.
"""
from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import yaml

from ..allocator import configure_worker_process, retain_freed_memory
from ..config import from_dict, safe_load_yaml, to_dict
from ..io.output import atomic_write_bytes
from ..interrupts import children_ignore_sigint
from .config import RenderConfig
from .exposure import PoseTrack, exposure_warp
from .path import rot_x, rot_z
from .raster import Intrinsics, ViewBuffers, rasterize
from .scene import Quads, Scene, build_scene
from .street import street_look, street_quads
from .textures import NoiseBank, shade

__all__ = ["Renderer", "StereoFrame", "RenderedSequence", "render_sequence", "rendered_frames",
           "write_ground_truth", "written_calibration"]


@dataclass(frozen=True, eq=False)
class StereoFrame:
    """One rendered frame: images and, for checks, the buffers of both views."""

    left: np.ndarray      # (H, W) uint8
    right: np.ndarray     # (H, W) uint8
    left_buf: ViewBuffers   # supersampled
    right_buf: ViewBuffers
    moving_share_left: float  # share of left-image pixels showing a moving object


class Renderer:
    """The scene of a RenderConfig and its cameras; ``frame(k)`` renders frame k."""

    def __init__(self, cfg: RenderConfig):
        self.cfg = cfg
        scene = build_scene(cfg)
        self.tree_xz = np.zeros((0, 2))
        if cfg.street.active:          # parked cars and trees (their own seeded stream)
            extra, self.tree_xz = street_quads(cfg, scene.path)
            scene = replace(scene, static=Quads.concat([scene.static, extra]))
        self.scene: Scene = scene
        cam = cfg.camera
        cx = (cam.width - 1) / 2 if cam.cx is None else cam.cx
        cy = (cam.height - 1) / 2 if cam.cy is None else cam.cy
        self.K = Intrinsics(cam.f, cx, cy, cam.width, cam.height)
        # the right camera: same intrinsics, principal point shifted by the disparity bias
        # (x) and the vertical bias (y)
        self.K_right = Intrinsics(cam.f, cx + cam.disparity_bias_px, cy + cam.vertical_bias_px,
                                  cam.width, cam.height)
        n_all = len(self.scene.drive.t)
        self.n = n_all if cfg.frames is None else min(cfg.frames, n_all)
        self.noise = NoiseBank(cfg.seed)
        ph = cfg.photometry
        rng = np.random.default_rng([cfg.seed, 11])
        # auto-exposure: the log gain is a mean-reverting random walk (AR(1), 0.9 per frame),
        # stationary sigma gain_sigma / sqrt(1 - 0.81) (~7 % at the default), never drifting away
        lg = np.zeros(n_all)
        steps = rng.normal(0, ph.gain_sigma, n_all)
        for k in range(1, n_all):
            lg[k] = 0.9 * lg[k - 1] + steps[k]
        self.gain = np.exp(lg)
        self.stereo_gain = float(np.exp(rng.normal(0, ph.stereo_gain_sigma)))
        az, el = np.deg2rad(ph.sun_azimuth_deg), np.deg2rad(ph.sun_elevation_deg)
        self.sun = np.array([np.sin(az) * np.cos(el), -np.sin(el), np.cos(az) * np.cos(el)])
        yy, xx = np.mgrid[0:cam.height, 0:cam.width]
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (cx ** 2 + cy ** 2)
        self.vignette = 1.0 - ph.vignetting * r2
        self.look = street_look(cfg, self.sun, self.tree_xz)
        self.track = PoseTrack(self.scene.drive.T_world_cam, cfg.drive.rate_hz)
        # per-frame gain difference between the cameras (their own stream: demo's unchanged)
        self.stereo_jitter = np.exp(np.random.default_rng([cfg.seed, 19]).normal(
            0, ph.stereo_gain_jitter, n_all)) if ph.stereo_gain_jitter > 0 else None

    def __len__(self) -> int:
        return self.n

    @property
    def poses(self) -> np.ndarray:
        """(n, 4, 4) exact T_cam0_camk of the left camera (ground truth), m."""
        T = self.scene.drive.T_world_cam[: self.n]
        return np.linalg.inv(T[0]) @ T

    @property
    def T_left_right(self) -> np.ndarray:
        """The rendering rig's right camera in the left one's frame: ``baseline`` along x, turned
        by the rectification residual of ``rig_error`` (rect_pitch_px about x, rect_roll_px about
        z; identity without)."""
        T = np.eye(4)
        T[0, 3] = self.cfg.camera.baseline
        re, cam = self.cfg.rig_error, self.cfg.camera
        if re.rect_pitch_px or re.rect_roll_px:
            T[:3, :3] = rot_x(re.rect_pitch_px / cam.f) @ rot_z(re.rect_roll_px
                                                                 / (cam.width / 2))
        return T

    def _view(self, T_world_cam: np.ndarray, K: Intrinsics, quads, t: float | None = None,
              extra: np.ndarray | None = None) -> tuple[np.ndarray, ViewBuffers]:
        ss = self.cfg.camera.supersample
        Ks = K.supersampled(ss)
        buf = rasterize(quads, Ks, T_world_cam, self.cfg.camera.near_m)
        lp = self.cfg.loop
        img = shade(buf, quads, self.noise, self.scene.path, lp.lane_width_m,
                    self.cfg.drive.stops_m, self.sun, self.look)
        if ss > 1:
            img = cv2.resize(img, (K.width, K.height), interpolation=cv2.INTER_AREA)
        ex = self.cfg.exposure
        if t is not None and (ex.exposure_s > 0 or ex.readout_s > 0):
            img = exposure_warp(img, buf.depth[::ss, ::ss], K.f, K.cx, K.cy, T_world_cam,
                                self.track, t, ex.exposure_s, ex.blur_samples, ex.readout_s,
                                extra)
        return img, buf

    def _sensor(self, img: np.ndarray, k: int, cam: int) -> np.ndarray:
        ph = self.cfg.photometry
        rng = np.random.default_rng([self.cfg.seed, 13, k, cam])
        g = self.gain[k] * (self.stereo_gain if cam == 1 else 1.0)
        if cam == 1 and self.stereo_jitter is not None:
            g = g * self.stereo_jitter[k]
        dn = 255.0 * np.clip(img * self.vignette * g, 0, 1)
        sigma = np.sqrt(ph.noise_sigma ** 2 + ph.shot_noise ** 2 * dn)
        dn = dn + sigma * rng.standard_normal(dn.shape)
        return np.clip(np.round(dn), 0, 255).astype(np.uint8)

    def frame(self, k: int) -> StereoFrame:
        """Render frame k (0 <= k < len(self)); deterministic in (config, k)."""
        if not 0 <= k < self.n:
            raise IndexError(f"frame {k} out of range ({self.n} frames)")
        t = float(self.scene.drive.t[k])
        quads = self.scene.quads_at(t)
        T_wl = self.scene.drive.T_world_cam[k]
        T_lr = self.T_left_right
        ex = self.cfg.exposure
        if ex.active:           # the exposure's times: the left view at t, the right at t + dt
            t_r = t + ex.trigger_offset_s
            T_wr = (self.track.at(np.array([t_r]))[0] if ex.trigger_offset_s else T_wl) @ T_lr
            il, bl = self._view(T_wl, self.K, quads, t)
            ir, br = self._view(T_wr, self.K_right, quads, t_r, T_lr)
        else:
            T_wr = T_wl @ T_lr
            il, bl = self._view(T_wl, self.K, quads)
            ir, br = self._view(T_wr, self.K_right, quads)
        moving = (bl.qid >= 0) & (quads.obj[np.maximum(bl.qid, 0)] >= 0)
        return StereoFrame(self._sensor(il, k, 0), self._sensor(ir, k, 1), bl, br,
                           float(moving.mean()))


class RenderedSequence:
    """A rendered sequence in memory, with the interface of ``io.sequence.Sequence`` that
    :func:`emse3_cli.pipeline.run_sequence` needs (``calib``, ``timestamps``, ``gt_poses``,
    ``len``, ``load(i)``); frames are rendered on demand. ``moving_share(i)`` is the share of
    left-image pixels on moving objects."""

    def __init__(self, cfg: RenderConfig):
        from ..types import StereoCalib
        self.renderer = r = Renderer(cfg)
        c = written_calibration(cfg, r.K)
        self.calib = StereoCalib(c["f"], c["cx"], c["cy"], c["baseline"], c["width"],
                                 c["height"])
        self.timestamps = np.arange(len(r)) / cfg.drive.rate_hz
        self.gt_poses = r.poses
        self.name = f"rendered-{cfg.preset}"
        self._last: tuple[int, StereoFrame] | None = None

    def __len__(self) -> int:
        return len(self.renderer)

    def frame(self, i: int) -> StereoFrame:
        if self._last is None or self._last[0] != i:
            self._last = (i, self.renderer.frame(i))
        return self._last[1]

    def load(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        fr = self.frame(i)
        return fr.left, fr.right


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise OSError("PNG encoding failed")
    return buf.tobytes()


_WORKER: dict = {}


def _init_worker(cfg_dict: dict) -> None:
    configure_worker_process()
    _WORKER["r"] = Renderer(from_dict(RenderConfig, cfg_dict, "scene"))


def _render_to(args) -> tuple[int, float]:
    k, out = args
    r: Renderer = _WORKER["r"]
    fr = r.frame(k)
    name = f"{k:06d}.png"
    atomic_write_bytes(Path(out) / "left" / name, _png(fr.left))
    atomic_write_bytes(Path(out) / "right" / name, _png(fr.right))
    return k, fr.moving_share_left


def write_ground_truth(out: Path, poses: np.ndarray, rate_hz: float) -> None:
    """``groundtruth_kitti.txt`` and ``groundtruth_tum.txt`` (t = k / rate_hz) for poses (n, 4, 4),
    through the project's trajectory writers, atomically."""
    from ..io.output import atomic_open
    from ..io.trajectory import write_kitti, write_tum
    with atomic_open(out / "groundtruth_kitti.txt") as fh:
        write_kitti(fh, poses)
    with atomic_open(out / "groundtruth_tum.txt") as fh:
        write_tum(fh, np.arange(len(poses)) / rate_hz, poses,
                  header="t x y z qx qy qz qw: left camera, T_cam0_camk, m; t = k / rate_hz s")


def written_calibration(cfg: RenderConfig, K: Intrinsics) -> dict:
    """The calibration written beside the frames (calib.yaml): the rendering rig's (``K``, the
    left camera; ``camera.baseline``) with ``rig_error``'s stated errors on baseline, focal
    length and principal point (its rotation and the disparity bias are in the images only)."""
    cam, re = cfg.camera, cfg.rig_error
    if not re.active:
        return {"f": cam.f, "cx": float(K.cx), "cy": float(K.cy), "baseline": cam.baseline,
                "width": cam.width, "height": cam.height, "rate_hz": cfg.drive.rate_hz}
    return {"f": cam.f * (1 + re.focal_rel), "cx": float(K.cx) + re.cx_px,
            "cy": float(K.cy) + re.cy_px, "baseline": cam.baseline * (1 + re.baseline_rel),
            "width": cam.width, "height": cam.height, "rate_hz": cfg.drive.rate_hz}


def rendered_frames(out: Path, cfg: RenderConfig) -> int:
    """Frames of a complete render of exactly ``cfg`` in ``out`` (its scene.yaml, both image
    folders and the ground truth agree), 0 when there is none."""
    p = Path(out) / "scene.yaml"
    gt = Path(out) / "groundtruth_kitti.txt"
    if not (p.is_file() and gt.is_file()):
        return 0
    try:
        if safe_load_yaml(p.read_text()) != to_dict(cfg):
            return 0
        n_gt = sum(1 for line in gt.read_text().splitlines() if line.strip())
    except (OSError, yaml.YAMLError, UnicodeDecodeError):
        return 0
    n_left = len(list((Path(out) / "left").glob("*.png")))
    n_right = len(list((Path(out) / "right").glob("*.png")))
    return n_gt if n_left == n_right == n_gt and n_gt >= 2 else 0


def render_sequence(cfg: RenderConfig, out: str | Path, workers: int = 2,
                    on_frame: Callable[[int, int], None] | None = None) -> dict:
    """Render every frame of ``cfg`` into ``out`` (generic layout, module docstring).

    Parameters
    ----------
    workers : int   processes rendering frames in parallel (results do not depend on it)
    on_frame : callable(done, total), optional   progress

    Returns
    -------
    dict   ``frames``, ``loop_length_m``, ``path_length_m`` (of the rendered frames),
        ``moving_share_mean`` (share of left pixels on moving objects), ``rate_hz``
    """
    out = Path(out)
    (out / "left").mkdir(parents=True, exist_ok=True)
    (out / "right").mkdir(parents=True, exist_ok=True)
    stale = out / "scene.yaml"
    if stale.exists():
        stale.unlink()                         # incomplete until the end
    r = Renderer(cfg)
    n = len(r)
    shares = np.zeros(n)
    jobs = [(k, str(out)) for k in range(n)]
    done = 0
    if workers > 1 and n > 4:
        # spawned, not forked: a fork of a process that holds threads (OpenCV's pool, a
        # prefetch thread, a test runner) can deadlock its children on a copied lock
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker,
                                 initargs=(to_dict(cfg),), mp_context=ctx) as ex:
            with children_ignore_sigint():     # Ctrl-C stops the parent, not a worker mid-frame
                results = ex.map(_render_to, jobs, chunksize=4)
            try:
                for k, sh in results:
                    shares[k] = sh
                    done += 1
                    if on_frame:
                        on_frame(done, n)
            except BaseException:              # Ctrl-C: drop the frames not started
                ex.shutdown(wait=True, cancel_futures=True)
                raise
    else:
        retain_freed_memory()
        _WORKER["r"] = r
        for job in jobs:
            k, sh = _render_to(job)
            shares[k] = sh
            done += 1
            if on_frame:
                on_frame(done, n)
    # remove frames of an earlier, longer render into the same folder
    for cam in ("left", "right"):
        for p in (out / cam).glob("*.png"):
            if p.stem.isdigit() and int(p.stem) >= n:
                p.unlink()
    cam, re = cfg.camera, cfg.rig_error
    calib = written_calibration(cfg, r.K)
    head = ("# emse3 render: rectified stereo calibration (px, m, Hz). The nominal calibration:\n"
            f"# the images carry a disparity bias of {cam.disparity_bias_px} px "
            "(right image shifted right) that this file does not.\n"
            + (f"# The right image is also shifted down by {cam.vertical_bias_px} px "
               "(a rectification error).\n" if cam.vertical_bias_px else "")
            + ("# It differs from the rendering rig by scene.yaml's rig_error: baseline "
               f"{re.baseline_rel:+g} (relative), f {re.focal_rel:+g} (relative), cx "
               f"{re.cx_px:+g} px, cy {re.cy_px:+g} px; the right camera is turned by "
               f"rect_pitch_px {re.rect_pitch_px:+g} and rect_roll_px {re.rect_roll_px:+g}.\n"
               if re.active else ""))
    atomic_write_bytes(out / "calib.yaml", (head + yaml.safe_dump(calib, sort_keys=False)).encode())
    poses = r.poses
    write_ground_truth(out, poses, cfg.drive.rate_hz)
    atomic_write_bytes(out / "scene.yaml",
                  ("# emse3 render: the resolved scene; `emse3 render --config scene.yaml` "
                   "regenerates it\n" + yaml.safe_dump(to_dict(cfg), sort_keys=False)).encode())
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return {"frames": n, "loop_length_m": float(r.scene.drive.loop_length),
            "path_length_m": float(steps.sum()), "moving_share_mean": float(shares.mean()),
            "rate_hz": cfg.drive.rate_hz}
