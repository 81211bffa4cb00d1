#!/usr/bin/env python
"""Regenerate the golden run in tests/golden/ (the only way it is made; tests/test_golden.py
checks that the code still reproduces it exactly).

Renders the first 12 frames of the demo preset (seed 0), runs `emse3 run` on it with the
default config and with ``--fast`` (``python -m emse3_cli`` of this interpreter) and writes, per
run, tests/golden/<name>/: poses.txt (byte for byte), covariances.npz (motion and pose
covariances), report.json (the report's figures without timings, paths and version) and
frames.csv (without the timing columns). Regenerate only when a change is meant to alter the
output, and say why in the commit.

Usage::

    python scripts/make_golden.py [--out tests/golden]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import golden_run  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=golden_run.GOLDEN)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="emse3_golden_") as tmp:
        clip = golden_run.render_clip(Path(tmp) / "clip")
        results = golden_run.run_golden(clip, Path(tmp))
    golden_run.write_golden(results, args.out)
    for name in results:
        print(f"wrote {args.out / name}")


if __name__ == "__main__":
    main()
