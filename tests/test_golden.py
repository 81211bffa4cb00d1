"""The golden run: `emse3 run` (default and ``--fast``) on the first 12 frames of the rendered
demo loop reproduces tests/golden/ exactly: poses.txt byte for byte, the covariances
(np.array_equal), the report's figures and frames.csv without their timings. Every refactor
must pass it unchanged; a change meant to alter the output regenerates the files with
``scripts/make_golden.py`` (never by hand) and says why."""
from __future__ import annotations

import numpy as np
import pytest

import golden_run


@pytest.fixture(scope="module")
def results(demo_clip12, tmp_path_factory):
    """Both runs on conftest's 12-frame demo clip (rendered as golden_run.render_clip does)."""
    assert golden_run.FRAMES == 12 and golden_run.SEED == 0
    return golden_run.run_golden(demo_clip12, tmp_path_factory.mktemp("golden"))


@pytest.mark.parametrize("name", sorted(golden_run.RUNS))
def test_run_reproduces_the_golden_files(results, name):
    got, want = results[name], golden_run.read_golden(name)
    assert got["poses.txt"] == want["poses.txt"], f"{name}: poses.txt differs"
    assert sorted(got["covariances.npz"]) == sorted(want["covariances.npz"])
    for key, arr in want["covariances.npz"].items():
        assert np.array_equal(got["covariances.npz"][key], arr), f"{name}: {key} differs"
    assert got["report.json"] == want["report.json"]
    assert got["frames.csv"] == want["frames.csv"]


def test_the_golden_files_are_the_scripts():
    """Present for every run, small, and about the clip the script renders."""
    for name in golden_run.RUNS:
        d = golden_run.GOLDEN / name
        files = sorted(p.name for p in d.iterdir())
        assert files == ["covariances.npz", "frames.csv", "poses.txt", "report.json"], files
        assert sum(p.stat().st_size for p in d.iterdir()) < 64_000
        g = golden_run.read_golden(name)
        assert g["report.json"]["frames"] == golden_run.FRAMES
        assert len(g["poses.txt"].splitlines()) == golden_run.FRAMES
