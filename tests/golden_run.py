"""The golden run: a short rendered clip through `emse3 run` (default and ``--fast``), reduced to
what must not change in a refactor. ``scripts/make_golden.py`` writes it to tests/golden/ (the
only way it is regenerated); ``tests/test_golden.py`` reruns it and compares, exactly.

The command runs in a subprocess of the current interpreter (``python -m emse3_cli``), so the
check depends on nothing inside the package and survives any move of its modules.
"""
from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parent / "golden"
#: the clip: the first 12 frames of the demo preset with its fixed seed (0), as conftest's
#: ``demo_clip12`` renders it
FRAMES = 12
SEED = 0
#: golden name -> extra `emse3 run` arguments
RUNS = {"demo12": [], "demo12_fast": ["--fast"]}
#: report.json keys that depend on the machine, the clock, the paths or the version
VOLATILE = {"command", "emse3_version", "config_sha256", "sequence", "fps", "wall_s",
            "median_stage_ms", "source"}


def render_clip(out: Path) -> Path:
    """The golden clip, rendered to ``out`` (the folder `emse3 run` reads)."""
    from emse3_cli.render import preset, render_sequence
    cfg = replace(preset("demo"), frames=FRAMES, seed=SEED)
    assert cfg == replace(preset("demo"), frames=FRAMES)    # conftest's demo_clip12 is the same
    render_sequence(cfg, out, workers=2)
    return out


def _figures(o):
    """report.json without its volatile keys (timings, paths, version)."""
    if isinstance(o, dict):
        return {k: _figures(v) for k, v in o.items()
                if k not in VOLATILE and not k.endswith(("_ms", "_s"))}
    if isinstance(o, list):
        return [_figures(v) for v in o]
    return o


def _frames_csv(path: Path) -> str:
    """frames.csv without its timing columns (t_*_ms)."""
    rows = list(csv.reader(path.open()))
    keep = [i for i, name in enumerate(rows[0]) if not name.endswith("_ms")]
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([[r[i] for i in keep] for r in rows])
    return buf.getvalue()


def run_golden(clip: Path, work: Path) -> dict[str, dict]:
    """Each of :data:`RUNS` on ``clip``: name -> {"poses.txt": bytes, "covariances.npz": {key:
    array}, "report.json": dict, "frames.csv": str}."""
    out = {}
    for name, args in RUNS.items():
        run = work / name
        proc = subprocess.run([sys.executable, "-m", "emse3_cli", "run", str(clip), "--out",
                               str(run), *args], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        with np.load(run / "covariances.npz") as z:
            covs = {k: z[k] for k in z.files}
        out[name] = {"poses.txt": (run / "poses.txt").read_bytes(), "covariances.npz": covs,
                     "report.json": _figures(json.loads((run / "report.json").read_text())),
                     "frames.csv": _frames_csv(run / "frames.csv")}
    return out


def write_golden(results: dict[str, dict], root: Path = GOLDEN) -> None:
    for name, r in results.items():
        d = root / name
        d.mkdir(parents=True, exist_ok=True)
        (d / "poses.txt").write_bytes(r["poses.txt"])
        np.savez_compressed(d / "covariances.npz", **r["covariances.npz"])
        (d / "report.json").write_text(json.dumps(r["report.json"], indent=1, sort_keys=True)
                                       + "\n")
        (d / "frames.csv").write_text(r["frames.csv"])


def read_golden(name: str, root: Path = GOLDEN) -> dict:
    d = root / name
    with np.load(d / "covariances.npz") as z:
        covs = {k: z[k] for k in z.files}
    return {"poses.txt": (d / "poses.txt").read_bytes(), "covariances.npz": covs,
            "report.json": json.loads((d / "report.json").read_text()),
            "frames.csv": (d / "frames.csv").read_text()}
