"""Fault injection: a full disk (a real tmpfs) and a folder turning read-only, at every stage.

The output folder is a small tmpfs (mounted here, as root: CI runs the suite as root, where a
mount that fails is a failure; skipped without root), so the disk fills up at every stage of a
run as its size grows: the manifest, the report, the per-frame files (with the default
checkpoint interval, a checkpoint per frame otherwise), the checkpoint, the final files, the
figure; the one-line error names the file, so the folder, that could not be written. A second case makes
the folder read-only from each write stage on (a patched writer raising EROFS: as root, a folder
mode or a remount does not stop writes to files already open). Every case must end with a
one-line error and a non-zero exit, no traceback, no temporary file left, and only valid files:
report.json parses and is not ``complete``, frames.csv has whole rows, and final files agree
with frames.csv.
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mounts
from emse3_cli.io.trajectory import read_kitti
from conftest import render_demo_clip
from mounts import root_mounts  # noqa: F401  (the fixture)

N_FRAMES = 8


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    return render_demo_clip(tmp_path_factory, N_FRAMES)


class Tmpfs:
    def __init__(self, path: Path):
        self.path = path
        self.is_mounted = False

    def mount(self, size: str) -> None:
        mounts._mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(self.path))
        self.is_mounted = True

    def umount(self) -> None:
        if self.is_mounted:
            mounts.umount(self.path)


@pytest.fixture()
def tmpfs(tmp_path, root_mounts):
    d = tmp_path / "disk"
    d.mkdir()
    fs = Tmpfs(d)
    try:
        yield fs
    finally:
        fs.umount()


def _emse3(*args, env_extra=None, checkpoint_every_frame=True, **kw):
    env = {**os.environ, **(env_extra or {})}
    if checkpoint_every_frame:
        env["EMSE3_CHECKPOINT_INTERVAL_S"] = "0"
    else:
        env.pop("EMSE3_CHECKPOINT_INTERVAL_S", None)
    return subprocess.Popen([sys.executable, "-m", "emse3_cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            **kw)


def _stderr_of(proc, timeout: float = 300) -> str:
    """The process's stderr once it ends; killed (and the test failed) after ``timeout`` s."""
    try:
        return proc.communicate(timeout=timeout)[1]
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail(f"emse3 did not end in {timeout} s")


def assert_only_valid_files(out: Path) -> None:
    if not out.exists():
        return
    names = {p.name for p in out.iterdir()}
    assert not [n for n in names if ".emse3-tmp-" in n], names
    if ".emse3.json" in names:
        json.loads((out / ".emse3.json").read_text())
    if "report.json" not in names:
        return
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] in ("partial", "failed"), rep["status"]
    rows = []
    if "frames.csv" in names:
        with (out / "frames.csv").open() as fh:
            rows = list(csv.reader(fh))
        if rows:
            assert all(len(r) == len(rows[0]) for r in rows), "a torn frames.csv row"
    if "poses_partial.txt" in names and (out / "poses_partial.txt").stat().st_size:
        text = (out / "poses_partial.txt").read_text()
        whole = text if text.endswith("\n") else text[:text.rfind("\n") + 1]
        if whole:
            read_kitti(__import__("io").StringIO(whole))
    if "poses.txt" in names:          # written only with everything before it
        assert len(read_kitti(out / "poses.txt")) == len(rows) - 1
    if "covariances.npz" in names:
        cov = np.load(out / "covariances.npz")
        assert np.all(np.isfinite(cov["pose_covs"]))


@pytest.mark.parametrize("size, every_frame", [
    *[(s, True) for s in ("12k", "40k", "120k", "700k", "1400k", "2200k")],
    # no checkpoint in a short run: frames.csv, poses_partial.txt, the final files fill it
    *[(s, False) for s in ("16k", "20k", "28k", "40k")]])
def test_a_full_disk_at_every_stage_leaves_only_valid_files(clip, tmpfs, size, every_frame):
    tmpfs.mount(size)
    out = tmpfs.path / "run"
    proc = _emse3("run", clip, "--out", out, checkpoint_every_frame=every_frame)
    err = _stderr_of(proc)
    if proc.returncode == 0:              # the disk was big enough: a complete result
        assert json.loads((out / "report.json").read_text())["status"] == "complete"
        return
    assert proc.returncode == 1, err
    assert "Traceback" not in err
    line = [ln for ln in err.splitlines() if ln.startswith("emse3: error:")]
    assert len(line) == 1 and "no space left on device" in line[0], err
    assert f"{out}/" in line[0] and "free some space" in line[0], line   # which file, the fix
    assert_only_valid_files(out)


def _atomic_writes(clip, tmp_path, monkeypatch) -> list[str]:
    """The file names of a run's atomic writes, in order (one run, counted)."""
    from click.testing import CliRunner

    from emse3_cli.cli import main
    from emse3_cli.io import output
    names: list[str] = []
    real = output.tempfile.mkstemp

    def counting(*a, **kw):
        names.append(kw["prefix"].split(".emse3-tmp-")[0].lstrip("."))
        return real(*a, **kw)

    monkeypatch.setattr(output.tempfile, "mkstemp", counting)
    res = CliRunner().invoke(main, ["run", str(clip), "--out", str(tmp_path / "count")])
    assert res.exit_code == 0, res.output
    monkeypatch.undo()
    return names


def test_a_folder_turning_read_only_at_every_write_stage_leaves_only_valid_files(
        clip, tmp_path, monkeypatch):
    """A patched file system: from the k-th atomic write on (the first write of each file, in
    turn) or from the k-th per-frame row on, every write fails with EROFS. Patched even as
    root: a file system cannot turn read-only under a run for real (a remount, also of a bind
    mount, is EBUSY while frames.csv is open for writing); test_real_faults.py has the real
    read-only mounts (from the start, and under a --resume)."""
    import errno

    from click.testing import CliRunner

    from emse3_cli.cli import main
    from emse3_cli.io import output, results
    monkeypatch.setenv("EMSE3_CHECKPOINT_INTERVAL_S", "0")
    names = _atomic_writes(clip, tmp_path, monkeypatch)
    monkeypatch.setenv("EMSE3_CHECKPOINT_INTERVAL_S", "0")
    firsts = sorted({n: i for i, n in reversed(list(enumerate(names)))}.values())
    assert {"report.json", "poses.txt", "covariances.npz", "resume.pkl",
            "trajectory_top.png"} <= set(names)
    cases = [("atomic", k) for k in firsts] + [("row", k) for k in (0, 3, N_FRAMES - 1)]
    for kind, k in cases:
        state = {"n": 0, "ro": False}
        real_mkstemp, real_frame = output.tempfile.mkstemp, results.ResultWriter.frame

        def rofs(path):
            state["ro"] = True
            raise OSError(errno.EROFS, "Read-only file system", str(path))

        def mkstemp(*a, **kw):
            state["n"] += 1
            if state["ro"] or (kind == "atomic" and state["n"] > k):
                rofs(Path(kw["dir"]) / kw["prefix"].split(".emse3-tmp-")[0].lstrip("."))
            return real_mkstemp(*a, **kw)

        def frame(self, rec):
            if state["ro"] or (kind == "row" and rec.index >= k):
                rofs(self.out / "frames.csv")
            return real_frame(self, rec)

        monkeypatch.setattr(output.tempfile, "mkstemp", mkstemp)
        monkeypatch.setattr(results.ResultWriter, "frame", frame)
        out = tmp_path / f"{kind}{k}"
        res = CliRunner().invoke(main, ["run", str(clip), "--out", str(out)])
        monkeypatch.undo()
        monkeypatch.setenv("EMSE3_CHECKPOINT_INTERVAL_S", "0")
        assert res.exit_code == 2, (kind, k, res.output)
        assert "Traceback" not in res.output
        line = [ln for ln in res.output.splitlines() if ln.startswith("emse3: error:")]
        assert len(line) == 1 and "read-only" in line[0], (kind, k, res.output)
        assert_only_valid_files(out)


def test_a_full_disk_during_synth_leaves_only_valid_files(tmpfs):
    tmpfs.mount("24k")
    out = tmpfs.path / "sweep"
    proc = _emse3("synth", "--out", out, "--trials", "20", "--ratios", "0,0.3,0.5",
                  "--workers", "1", "--selectors", "em,ransac", "--hypotheses", "60",
                  "--landmarks", "40")
    err = _stderr_of(proc)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "no space left on device" in err
    assert f"{out}/" in err.splitlines()[-1], err
    names = {p.name for p in out.iterdir()}
    assert not [n for n in names if ".emse3-tmp-" in n], names
    if "status.json" in names:
        assert json.loads((out / "status.json").read_text())["status"] in ("partial", "failed")
