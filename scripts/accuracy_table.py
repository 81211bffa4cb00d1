#!/usr/bin/env python
"""Accuracy of run configurations on every shared clip and on rendered loops, in one table.

Every variant is a set of RunConfig overrides applied to the default (``configs/run.yaml``); all
variants of a clip share one pass of the front end (:func:`emse3_cli.pipeline.run_trackers`), so
they see the same features and matches (in the KLT mode the temporal tracks start from the first
variant's prediction, so only the first variant's row is exactly that config's own run). Prints,
per clip and variant: end-point error (% of the ground-truth distance), RPE rotation RMSE (deg
per frame), KITTI t_err (%) and r_err (deg/100 m, when the clip is long enough for the devkit's
segments), the loop-closure error (%), rotation drift (end-point rotation error, deg per 100 m of
ground truth) and the final disparity offset with its reported sigma (px); with ground truth
also the end point split along and across the start-to-end chord, the path length error, the
translation direction offset against the ground truth (median yaw / pitch of the per-frame
translation directions, est - gt, :func:`emse3_cli.metrics.trajectory.translation_direction_offset`) and,
as a diagnostic, the end point with that offset turned out. Nothing is tuned here: the same
variants run on every clip.

Clips: the KITTI 06 clip, KITTI 00 frames 0-99, KITTI raw 0001 and EuRoC V1_01 (``--data``, skipped when absent), the
rendered demo loop (``--demo``, 311 frames), the rendered long loop (``--long``, 1321 frames) and
rendered 60-frame clips with injected disparity offsets (``--offsets -1,0,0.5,1.5``). Renders
are cached in ``--cache``.

Usage::

    python scripts/accuracy_table.py --variants 'default={}' 'nocut={"max_depth_baselines": null}'
        [--demo] [--long] [--offsets -1,0,0.5,1.5] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from emse3_cli.config import from_dict, merge_mapping, read_yaml_mapping, to_dict
from emse3_cli.metrics.evaluate import evaluate
from emse3_cli.metrics.trajectory import loop_closure_error, path_length, relative_poses
from emse3_cli.geometry import SE3
from emse3_cli.io.open import open_sequence
from emse3_cli.pipeline import run_trackers
from emse3_cli.pipeline.config import RunConfig
from emse3_cli.trajectory import chain

REPO = Path(__file__).resolve().parents[1]


def variant_config(over: dict, base_yaml: str = "run.yaml") -> RunConfig:
    base = to_dict(from_dict(RunConfig, read_yaml_mapping(REPO / "configs" / base_yaml)))
    return from_dict(RunConfig, merge_mapping(base, over), where="variant")


def clips(args) -> list[tuple[str, Path]]:
    out = []
    d = Path(args.data)
    for name, rel in (("kitti06", "kitti_odometry/sequences/06"),
                      ("kitti00", "kitti_odometry/sequences/00"),
                      ("kitti_raw_0001", "kitti_raw/2011_09_26/2011_09_26_drive_0001_sync"),
                      ("euroc_v101", "euroc/V1_01_easy_first95")):
        if (d / rel).exists() and (not args.only or name in args.only):
            out.append((name, d / rel))
    from emse3_cli.render import preset, render_sequence
    cache = Path(args.cache)
    renders = []
    if args.demo:
        renders.append(("demo_loop", preset("demo")))
    if args.long:
        renders.append(("long_loop", preset("long")))
    for off in [float(x) for x in args.offsets.split(",") if x.strip()] if args.offsets else []:
        cfg = replace(preset("demo"), frames=60)
        renders.append((f"offset_{off:+g}px", replace(cfg, camera=replace(cfg.camera,
                                                                           disparity_bias_px=off))))
    for name, cfg in renders:
        if args.only and name not in args.only:
            continue
        p = cache / name
        if not (p / "groundtruth_kitti.txt").exists():
            render_sequence(cfg, p, workers=2)
        out.append((name, p))
    return out


def rot_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


class _Sliced:
    """A run's poses and ground truth from frame ``k0`` on, both re-based at frame k0."""

    def __init__(self, seq, res, k0: int):
        self.gt_poses = None if seq.gt_poses is None else np.linalg.inv(seq.gt_poses[k0]) @ \
            seq.gt_poses[k0:]
        self.poses = np.linalg.inv(res.poses[k0]) @ res.poses[k0:]
        self.frames = res.frames[k0:]
        self.n_bridged = sum(f.status == "bridged" for f in self.frames[1:])


def figures(seq, res, k0: int = 0) -> dict:
    if k0:
        res = seq = _Sliced(seq, res, k0)
    gt = seq.gt_poses
    lc_m, lc_pct = loop_closure_error(res.poses)
    if gt is None:             # no ground truth (KITTI raw 0001): the estimated path only
        return {"end_pct": None, "rpe_rot_deg": None, "rpe_trans_m": None, "t_err": None,
                "r_err": None, "loop_pct": lc_pct, "rot_drift_deg_100m": None,
                "offset_px": res.frames[-1].disparity_offset_px,
                "offset_sigma_px": res.frames[-1].disparity_offset_sigma_px,
                "bridged": res.n_bridged, "dist_m": path_length(res.poses)}
    ev = evaluate(gt, res.poses)
    dist = path_length(gt)
    E = np.linalg.inv(gt[-1]) @ res.poses[-1]
    rdrift = rot_angle_deg(E[:3, :3]) / max(dist, 1e-9) * 100
    # the end-point error split: along the ground truth's start-to-end chord (mostly scale) and
    # across it (mostly heading), in % of the distance travelled
    chord = gt[-1][:3, 3] - gt[0][:3, 3]
    err = res.poses[-1][:3, 3] - gt[-1][:3, 3]
    u = chord / max(np.linalg.norm(chord), 1e-9)
    along = float(err @ u) / max(dist, 1e-9) * 100
    across = float(np.linalg.norm(err - (err @ u) * u)) / max(dist, 1e-9) * 100
    scale = (path_length(res.poses) / max(dist, 1e-9) - 1) * 100
    return {"end_pct": ev["end_point_error_pct"], "rpe_rot_deg": ev["rpe_rot_rmse_deg"],
            "rpe_trans_m": ev["rpe_trans_rmse_m"],
            "t_err": ev["kitti_t_err_pct"], "r_err": ev["kitti_r_err_deg_per_100m"],
            "loop_pct": lc_pct, "rot_drift_deg_100m": rdrift,
            "offset_px": res.frames[-1].disparity_offset_px,
            "offset_sigma_px": res.frames[-1].disparity_offset_sigma_px, "bridged": res.n_bridged,
            "offset_frames_1_20_px": [f.disparity_offset_px for f in res.frames[1:21]],
            "dist_m": dist, "along_pct": along, "across_pct": across, "scale_pct": scale,
            "tdir_yaw_deg": ev["t_dir_offset_yaw_deg"],
            "tdir_pitch_deg": ev["t_dir_offset_pitch_deg"],
            "end_pct_tdir_removed": _end_without_direction_offset(
                gt, res.poses, ev["t_dir_offset_yaw_deg"], ev["t_dir_offset_pitch_deg"], dist)}


def _end_without_direction_offset(gt, poses, yaw_deg: float | None, pitch_deg: float | None,
                                  dist: float) -> float | None:
    """A diagnostic, not an estimate: the end-point error (% of the distance) once every
    estimated translation is turned back by the median direction offset against the ground
    truth (evaluation.translation_direction_offset, as evaluate() reports it), i.e. what is left
    when the estimate's camera frame is turned into the one the ground truth gives the camera."""
    if yaw_deg is None:
        return None
    turn = SE3.from_rotvec(np.radians([-pitch_deg, 0.0, 0.0]), np.zeros(3)).rotation @ \
        SE3.from_rotvec(np.radians([0.0, yaw_deg, 0.0]), np.zeros(3)).rotation
    M = np.concatenate([np.eye(4)[None], relative_poses(poses)])
    M[1:, :3, 3] = M[1:, :3, 3] @ turn       # turn^T t for each motion
    end = poses[0] @ chain(M)[-1]
    return float(np.linalg.norm(end[:3, 3] - gt[-1][:3, 3])) / max(dist, 1e-9) * 100


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--variants", nargs="+", default=["default={}"],
                    help="name=JSON overrides of configs/run.yaml")
    ap.add_argument("--demo", action="store_true")
    ap.add_argument("--long", action="store_true")
    ap.add_argument("--offsets", default="")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--cache", default="/tmp/emse3_accuracy_cache")
    ap.add_argument("--json", default=None)
    ap.add_argument("--eval-from", type=int, default=0,
                    help="also evaluate every clip from this frame on (its own row, '@K')")
    ap.add_argument("--fast", action="store_true",
                    help="variants of configs/run_fast.yaml (the --fast mode) instead of run.yaml")
    ap.add_argument("--eval-from-clip", nargs="*", default=[],
                    help="CLIP=K: evaluate that clip from frame K on too (e.g. kitti06=12 "
                         "kitti00=14, where their ground truth stops being an interpolation)")
    args = ap.parse_args()
    variants = []
    for v in args.variants:
        name, _, js = v.partition("=")
        variants.append((name, variant_config(json.loads(js or "{}"),
                                              "run_fast.yaml" if args.fast else "run.yaml")))
    results = {}
    for clip, path in clips(args):
        seq = open_sequence(path)
        t0 = time.perf_counter()
        res = run_trackers(seq, [c for _, c in variants])
        wall = time.perf_counter() - t0
        for (name, _), r in zip(variants, res):
            results[(clip, name)] = figures(seq, r)
            k0 = dict(x.split("=") for x in args.eval_from_clip).get(clip, args.eval_from)
            if int(k0) and seq.gt_poses is not None:
                results[(clip, f"{name}@{k0}")] = figures(seq, r, int(k0))
        print(f"# {clip}: {len(seq)} frames, {results[(clip, variants[0][0])]['dist_m']:.1f} m, "
              f"{wall:.0f} s", flush=True)
        names = [n for n, _ in variants]
        names += [k for c, k in results if c == clip and "@" in k]
        for name in names:
            f = results[(clip, name)]

            def g(k, fmt):
                return "n/a" if f[k] is None else format(f[k], fmt)
            print(f"  {name:24s} end {g('end_pct', '.3f'):>7} %  RPE rot {g('rpe_rot_deg', '.4f')} "
                  f"deg  RPE t {g('rpe_trans_m', '.4f')} m  t_err {g('t_err', '.3f'):>6} %  "
                  f"r_err {g('r_err', '.3f'):>6}  loop {g('loop_pct', '.3f'):>6} %  "
                  f"rdrift {g('rot_drift_deg_100m', '.3f')} deg/100m  offset "
                  f"{g('offset_px', '+.3f')} ± {g('offset_sigma_px', '.3f')} px  "
                  f"bridged {f['bridged']}  dist {f['dist_m']:.2f} m"
                  + (f"  offset frames 1-20 {min(f['offset_frames_1_20_px']):+.3f} .. "
                     f"{max(f['offset_frames_1_20_px']):+.3f} px" if f.get('offset_frames_1_20_px')
                     else "")
                  + (f"  along {f['along_pct']:+.3f} % across {f['across_pct']:.3f} % "
                     f"length {f['scale_pct']:+.3f} %" if f.get("along_pct") is not None else "")
                  + (f"  t-dir yaw {f['tdir_yaw_deg']:+.3f} pitch {f['tdir_pitch_deg']:+.3f} deg"
                     f" (end without it {f['end_pct_tdir_removed']:.3f} %)"
                     if f.get("tdir_yaw_deg") is not None else ""),
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({f"{c}|{n}": v for (c, n), v in results.items()},
                                              indent=1))


if __name__ == "__main__":
    main()
