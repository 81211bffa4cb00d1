#!/usr/bin/env python
"""Benchmark the whole ``emse3 run`` command (start to exit) on the KITTI 06 clip, both modes.

What a user's command achieves, not a per-frame median: each run is a subprocess
(``python -m emse3_cli run CLIP --out DIR [--fast]``) timed from start to exit, with the CPU
seconds of the child (user + system, ``resource.getrusage(RUSAGE_CHILDREN)``). The clip is a
generic-layout folder of symlinks to the first ``--frames`` frames of
``../shared/data/kitti_odometry/sequences/06`` with ``configs/calib_kitti_04-12.yaml`` and the
first lines of ``poses/06.txt`` as ground truth. Each version's package is byte-compiled first and
the children may cache bytecode, as an installed emse3 does (``--no-bytecode-cache`` keeps a
``PYTHONDONTWRITEBYTECODE`` of the environment, which this workplace sets). Rounds alternate the
modes and versions (and flip the version order every round), so a load that changes during the
script hits all alike.

Printed per version and mode (medians over the rounds): whole-command frames per wall second,
CPU seconds per frame, the frame loop's own rate (report.json ``fps``), the fixed cost outside
the frame loop (command wall - report.json ``wall_s``: start-up, imports, files, the plot),
per-stage medians of frames.csv (ms per frame, frame 0 left out), the end-point error against the
ground truth, and the load average seen. Also the wall time of ``emse3 --help``.

``--baseline REV`` adds a second checkout (the tree of REV, ``git archive`` into a temporary
folder, removed at the end) run by the same interpreter in the same loop, so the previous version
is measured in the same run, and prints the per-round ratios this / REV (median, min-max): the
two run back to back in every round, so the ratio cancels a machine whose speed drifts over
minutes, which the medians do not. ``--accuracy`` runs each version and mode once on the other
shared clips (KITTI raw drive 0001: no ground truth, the end point is compared with this
version's SIFT run; EuRoC V1_01 first 95 frames; a rendered sequence given by ``--render DIR``)
and prints the end-point errors.

Usage::

    python scripts/bench_cli.py [--rounds 5] [--frames 51]
        [--modes sift,fast[,sift-lk,sift-half,sift-lk-half]]
        [--baseline main] [--accuracy] [--render DIR] [--json F] [--no-bytecode-cache]
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STAGES = ("load", "extract", "match", "landmarks", "hypotheses", "select", "total")
#: mode -> the config of `emse3 run` ("--fast" or a YAML written into the run's folder):
#: "sift-lk" is the left-only SIFT of issue 11 (``matcher.stereo_search: lk``, from a1f62f5 on),
#: "sift-half" SIFT with no octave finer than the image (``matcher.sift_detect_scale``),
#: "sift-lk-half" both
_LK = "  stereo_search: lk\n"
_HALF = "  sift_detect_scale: 0.5\n  sift_contrast_threshold: 0.02\n"
MODE_YAML = {"sift-lk": "matcher:\n" + _LK, "sift-half": "matcher:\n" + _HALF,
             "sift-lk-half": "matcher:\n" + _LK + _HALF}
MODES = {"sift": [], "fast": ["--fast"],
         **{m: ["--config", f"{{tmp}}/{m}.yaml"] for m in MODE_YAML}}


def make_clip(data: Path, frames: int, where: Path) -> tuple[Path, Path]:
    """A generic-layout KITTI 06 clip of ``frames`` frames (symlinks) and its ground truth."""
    src = data / "kitti_odometry" / "sequences" / "06"
    root = where / "kitti06"
    for side, cam in (("left", "image_0"), ("right", "image_1")):
        (root / side).mkdir(parents=True)
        names = sorted((src / cam).glob("*.png"))[:frames]
        for p in names:
            (root / side / p.name).symlink_to(p)
    shutil.copy(REPO / "configs" / "calib_kitti_04-12.yaml", root / "calib.yaml")
    gt_lines = (data / "kitti_odometry" / "poses" / "06.txt").read_text().splitlines()[:frames]
    gt = where / "gt06.txt"
    gt.write_text("\n".join(gt_lines) + "\n")
    return root, gt


def child_env(version: Path) -> dict:
    """This process's environment with ``version`` first on the import path."""
    return dict(os.environ, PYTHONPATH=str(version))


def run_once(version: Path, args: list[str]) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall s, child CPU s, process) of ``python -m emse3_cli ARGS`` in checkout ``version``."""
    env = child_env(version)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "emse3_cli", *args], cwd=version, env=env,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, cpu, p


def stage_medians(frames_csv: Path) -> dict[str, float]:
    with frames_csv.open() as fh:
        rows = list(csv.DictReader(fh))[1:]          # frame 0 has no motion
    return {s: statistics.median(float(r[f"t_{s}_ms"]) for r in rows) for s in STAGES}


def run_clip(version: Path, clip: Path, gt: Path | None, mode: str, out: Path) -> dict:
    args = ["run", str(clip), "--out", str(out),
            *(m.format(tmp=out.parent) for m in MODES[mode])]
    if mode in MODE_YAML:
        (out.parent / f"{mode}.yaml").write_text(MODE_YAML[mode])
    if gt is not None:
        args += ["--gt", str(gt)]
    load = os.getloadavg()[0]
    wall, cpu, p = run_once(version, args)
    if p.returncode != 0:
        raise SystemExit(f"{version}: emse3 {' '.join(args)} exited {p.returncode}:\n{p.stderr}")
    rep = json.loads((out / "report.json").read_text())
    n = int(rep["frames"])
    row = {"frames": n, "wall_s": wall, "cpu_s": cpu, "fps_cmd": n / wall, "cpu_s_per_frame": cpu / n,
           "fps_loop": float(rep["fps"]), "fixed_s": wall - float(rep["wall_s"]), "load": load,
           "stage_ms": stage_medians(out / "frames.csv"),
           "epe_pct": (rep.get("gt") or {}).get("end_point_error_pct"),
           "epe_m": (rep.get("gt") or {}).get("end_point_error_m"),
           "offset_px": rep.get("disparity_offset_px"), "bridged": rep["bridged_frames"],
           "distance_m": rep.get("distance_m"),
           "rpe_trans_m": (rep.get("gt") or {}).get("rpe_trans_rmse_m"),
           "rpe_rot_deg": (rep.get("gt") or {}).get("rpe_rot_rmse_deg"),
           "ate_m": (rep.get("gt") or {}).get("ate_rmse_m"),
           "poses": (out / "poses.txt").read_text()}
    shutil.rmtree(out)
    return row


def help_wall(version: Path, n: int = 3) -> float:
    return statistics.median(run_once(version, ["--help"])[0] for _ in range(n))


def med(rows: list[dict], key: str):
    vals = [r[key] for r in rows if r[key] is not None]
    return statistics.median(vals) if vals else None


def end_point(poses_text: str):
    last = [float(v) for v in poses_text.strip().splitlines()[-1].split()]
    return (last[3], last[7], last[11])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--frames", type=int, default=51)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--modes", default="sift,fast")
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="also measure this git revision (a temporary worktree) in the same loop")
    ap.add_argument("--accuracy", action="store_true",
                    help="also run every version and mode once on the other shared clips")
    ap.add_argument("--render", default=None, metavar="DIR",
                    help="a folder `emse3 render` wrote, added to --accuracy")
    ap.add_argument("--json", default=None, help="write every measurement to this JSON file")
    ap.add_argument("--no-bytecode-cache", action="store_true",
                    help="keep PYTHONDONTWRITEBYTECODE if set: every start compiles the sources")
    a = ap.parse_args()
    # an installed emse3 runs from cached bytecode (pip compiles it at install, an editable
    # install on its first import): compiling the sources on every start (~0.1 s here, where
    # PYTHONDONTWRITEBYTECODE is set) is not a cost a user's command pays
    bytecode_cache = not a.no_bytecode_cache
    if bytecode_cache:
        os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    data = Path(a.data)
    modes = [m.strip() for m in a.modes.split(",") if m.strip()]
    tmp = Path(tempfile.mkdtemp(prefix="emse3_bench_cli_"))
    versions = {"this": REPO}
    worktree = None
    try:
        if a.baseline:
            worktree = tmp / "baseline"      # the tree of REV, exported (no git state changes)
            worktree.mkdir()
            rev = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", a.baseline],
                                 capture_output=True, text=True, check=True).stdout.strip()
            tar = subprocess.run(["git", "-C", str(REPO), "archive", rev], capture_output=True,
                                 check=True).stdout
            subprocess.run(["tar", "-x", "-C", str(worktree)], input=tar, check=True)
            versions[f"base {rev}"] = worktree
        for name, v in versions.items():      # each version imports its own package
            got = subprocess.run([sys.executable, "-c", "import emse3_cli; print(emse3_cli.__file__)"],
                                 cwd=v, env=child_env(v),
                                 capture_output=True, text=True, check=True).stdout.strip()
            if not got.startswith(str(v)):
                raise SystemExit(f"{name}: imports emse3_cli from {got}, not from {v}")
            if bytecode_cache:          # as pip does at install, before the first timed start
                subprocess.run([sys.executable, "-m", "compileall", "-q", str(v / "emse3_cli")],
                               env=child_env(v), check=True, capture_output=True)
        clip, gt = make_clip(data, a.frames, tmp)
        res: dict = {name: {m: [] for m in modes} for name in versions}
        helps: dict = {name: [] for name in versions}
        print(f"KITTI 06, {a.frames} frames, {a.rounds} rounds, {os.cpu_count()} cores; "
              f"load average at start {os.getloadavg()[0]:.2f}; bytecode "
              f"{'cached (as installed)' if bytecode_cache else 'compiled on every start'}",
              flush=True)
        names = list(versions)
        for k in range(a.rounds):
            order = names if k % 2 == 0 else names[::-1]
            for m in modes:
                for name in order:
                    r = run_clip(versions[name], clip, gt, m, tmp / "out")
                    res[name][m].append(r)
                    print(f"  round {k + 1} {name:>16s} {m:>5s}: {r['fps_cmd']:6.2f} fps, "
                          f"{r['cpu_s_per_frame']:.3f} CPU s/frame, fixed {r['fixed_s']:.2f} s, "
                          f"EPE {r['epe_pct']:.3f} %, load {r['load']:.2f}", flush=True)
            for name in order:
                helps[name].append(help_wall(versions[name]))
        print()
        hdr = ["version", "mode", "fps(cmd)", "CPU s/fr", "fps(loop)", "fixed s",
               *[f"{s} ms" for s in STAGES], "EPE %", "offset", "load"]
        print("  ".join(f"{h:>10s}" for h in hdr))
        for name in names:
            for m in modes:
                rows = res[name][m]
                st = {s: statistics.median(r["stage_ms"][s] for r in rows) for s in STAGES}
                vals = [name, m, f"{med(rows, 'fps_cmd'):.2f}", f"{med(rows, 'cpu_s_per_frame'):.3f}",
                        f"{med(rows, 'fps_loop'):.2f}", f"{med(rows, 'fixed_s'):.2f}",
                        *[f"{st[s]:.1f}" for s in STAGES], f"{med(rows, 'epe_pct'):.3f}",
                        f"{rows[-1]['offset_px']:+.3f}", f"{med(rows, 'load'):.2f}"]
                print("  ".join(f"{v:>10s}" for v in vals))
        if len(names) > 1:
            # the two versions run back to back in every round, so their per-round ratio cancels
            # a machine whose speed drifts over minutes (this one's moves by 1.5x), which the
            # medians above do not
            print(f"\npaired ratios {names[0]} / {names[1]} (median over rounds, min-max):")
            for m in modes:
                for key, what in (("fps_cmd", "fps(cmd)"), ("cpu_s_per_frame", "CPU s/fr"),
                                  ("fixed_s", "fixed s")):
                    q = [x[key] / y[key] for x, y in zip(res[names[0]][m], res[names[1]][m])]
                    print(f"  {m:>9s} {what:>9s}: {statistics.median(q):.3f} "
                          f"({min(q):.3f}-{max(q):.3f})")
        for name in names:
            print(f"emse3 --help ({name}): {statistics.median(helps[name]):.3f} s wall (median "
                  f"of {3 * a.rounds})")
        acc: dict = {}
        if a.accuracy:
            raw = data / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0001_sync"
            clips = {"kitti_raw_0001": (raw, None),
                     "euroc_V1_01_first95": (data / "euroc" / "V1_01_easy_first95", None)}
            if a.render:
                r = Path(a.render)
                clips["rendered"] = (r, r / "groundtruth_kitti.txt")
            print("\naccuracy on the other clips: end-point error (m, % of the distance); "
                  "kitti_raw has no ground truth: distance of the end point to this version's "
                  "SIFT end point (m)")
            for cname, (cpath, cgt) in clips.items():
                for name in names:
                    ends = {}
                    for m in modes:
                        r = run_clip(versions[name], cpath, cgt, m, tmp / "out")
                        ends[m] = end_point(r["poses"])
                        acc.setdefault(cname, {}).setdefault(name, {})[m] = r
                        extra = ""
                        if cname.startswith("kitti_raw") and "sift" in ends:
                            d = sum((x - y) ** 2 for x, y in zip(ends[m], ends["sift"])) ** 0.5
                            r["vs_sift_m"] = d
                            extra = f", end point vs SIFT {d:.3f} m"
                        epe = ("n/a" if r["epe_m"] is None
                               else f"{r['epe_m']:.3f} m ({r['epe_pct']:.3f} %)")
                        more = ("" if r["rpe_trans_m"] is None else
                                f", RPE {r['rpe_trans_m']:.4f} m / {r['rpe_rot_deg']:.4f} deg, "
                                f"ATE {r['ate_m']:.4f} m")
                        print(f"  {cname:>20s} {name:>16s} {m:>5s}: EPE {epe}{extra}{more}, "
                              f"path {r['distance_m']:.3f} m, {r['fps_cmd']:.2f} fps, "
                              f"{r['cpu_s_per_frame']:.3f} CPU s/frame, bridged {r['bridged']}",
                              flush=True)
        if a.json:
            def strip(x):                     # the pose texts stay out of the JSON
                if isinstance(x, dict):
                    return {k: strip(v) for k, v in x.items() if k != "poses"}
                return [strip(v) for v in x] if isinstance(x, list) else x
            res, acc = strip(res), strip(acc)
            Path(a.json).write_text(json.dumps({"runs": res, "help_s": helps, "accuracy": acc},
                                               indent=2))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
