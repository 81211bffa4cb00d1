#!/usr/bin/env python
"""Each imperfection of the hard preset alone on a short demo clip: what it does to the default
``emse3 run`` (end point, RPE, the disparity offset estimate).

Rows: the demo (none), the demo with one group of the hard preset's switches at its default
size (sensor: noise and exposure gains; street: parked cars, trees, shadows, weak texture,
repeated windows, more open squares and windows; blur: 2 ms exposure; rolling shutter: 30 ms
readout (off in the hard preset: KITTI and EuRoC are global shutter); trigger: 1 ms; calib: the
written baseline, focal length and principal point errors; rectification: the right camera's
turn; bias: the disparity bias), the whole hard preset, and the hard preset with the disparity
bias set to ``--bias`` (the offset estimator must recover it with every other imperfection on).

Each clip is rendered into ``--work`` (reused when its scene.yaml matches) and run with the
default configuration; prints a Markdown table.

Usage::

    python scripts/hard_effects.py [--frames 60] [--bias 0.3] [--work /tmp/hard_effects]
"""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from emse3_cli.jobs.render import execute_render
from emse3_cli.jobs.run import execute_run
from emse3_cli.render import preset
from emse3_cli.render.imperfections import (HARD_CAMERA, HARD_CITY, HARD_PHOTOMETRY,
                                            ExposureConfig, RigErrorConfig, StreetConfig)


def variants(frames: int, bias: float) -> dict:
    d, h = replace(preset("demo"), frames=frames), replace(preset("hard"), frames=frames)
    re = RigErrorConfig.hard()
    return {
        "none (demo)": d,
        "sensor (noise, gains)": replace(d, photometry=replace(d.photometry, **HARD_PHOTOMETRY)),
        "street": replace(d, street=StreetConfig.hard(), city=replace(d.city, **HARD_CITY)),
        "blur 2 ms": replace(d, exposure=ExposureConfig(exposure_s=0.002)),
        "rolling shutter 30 ms": replace(d, exposure=ExposureConfig(readout_s=0.03)),
        "trigger offset 1 ms": replace(d, exposure=ExposureConfig(trigger_offset_s=0.001)),
        "calib (b, f, c)": replace(d, rig_error=RigErrorConfig(
            baseline_rel=re.baseline_rel, focal_rel=re.focal_rel, cx_px=re.cx_px,
            cy_px=re.cy_px)),
        "rectification": replace(d, rig_error=RigErrorConfig(
            rect_pitch_px=re.rect_pitch_px, rect_roll_px=re.rect_roll_px)),
        f"disparity bias {HARD_CAMERA['disparity_bias_px']} px": replace(
            d, camera=replace(d.camera, **HARD_CAMERA)),
        "hard (all)": h,
        f"hard, bias {bias:+g} px": replace(h, camera=replace(h.camera, disparity_bias_px=bias)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--bias", type=float, default=0.3)
    ap.add_argument("--work", default="/tmp/hard_effects")
    ap.add_argument("--only", nargs="*", default=None, help="row numbers to run (0-based)")
    a = ap.parse_args()
    rows = []
    for i, (name, cfg) in enumerate(variants(a.frames, a.bias).items()):
        if a.only is not None and str(i) not in a.only:
            continue
        seq = Path(a.work) / f"seq{i:02d}"
        execute_render(cfg, seq, reuse=True, overwrite=True)
        rep = execute_run(str(seq), out=str(Path(a.work) / f"run{i:02d}"), overwrite=True).report
        g = rep["gt"]
        rows.append((name, cfg.camera.disparity_bias_px, g["end_point_error_m"],
                     g["end_point_error_pct"], g["rpe_trans_rmse_m"], g["rpe_rot_rmse_deg"],
                     rep["disparity_offset_px"], g.get("motion_nees_mean"),
                     g.get("motion_nees_below_95_share")))
        print(f"done {name}", flush=True)
    print(f"\n{a.frames} frames of the demo loop, default `emse3 run`\n")
    print("| imperfection | injected bias px | end point m | end point % | RPE m | RPE deg "
          "| offset estimate px | NEES mean | NEES < chi2(6) 95 % |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        nees = "-" if r[7] is None else f"{r[7]:.2f}"
        share = "-" if r[8] is None else f"{100 * r[8]:.0f} %"
        print(f"| {r[0]} | {r[1]:+.2f} | {r[2]:.3f} | {r[3]:.2f} | {r[4]:.4f} | {r[5]:.4f} "
              f"| {r[6]:+.3f} | {nees} | {share} |")


if __name__ == "__main__":
    main()
