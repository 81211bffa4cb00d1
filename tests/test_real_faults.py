"""Real faults, no mocks: a read-only output (a read-only bind mount), a full disk under a file
that already holds a complete result (a real tmpfs), a read-only folder under ``--resume``, and
a process killed with SIGKILL at several moments of a run, the final writes among them.

The mounts need root (CI runs the suite as root; :mod:`mounts`); without root those tests skip
and the mocked variants in test_hardening.py run. The SIGKILL cases need no root.

What must hold: a one-line ``emse3: error:`` naming the folder or file and the fix, the exit
code of the fault (2: read-only, the user must pick another folder; 1: disk full), no file
changed that was there before, and after a SIGKILL every final file present whole: poses.txt,
trajectory_tum.txt and covariances.npz equal to the uninterrupted run's, report.json and the
manifest valid JSON, resume.pkl loadable, the top view a whole PNG.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import SHARED_CLIP_FRAMES
from mounts import mounted, read_only_view, root_mounts  # noqa: F401  (the fixture)

N_FRAMES = 8


@pytest.fixture(scope="module")
def clip(clip8) -> Path:
    """The session's 8 rendered frames (conftest's clip8, rendered once for every test)."""
    assert N_FRAMES == SHARED_CLIP_FRAMES
    return clip8


def _popen(*args, env_extra=None):
    env = {k: v for k, v in os.environ.items() if k != "EMSE3_CHECKPOINT_INTERVAL_S"}
    env.update(env_extra or {})
    return subprocess.Popen([sys.executable, "-m", "emse3_cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _run(*args, timeout=300, env_extra=None) -> subprocess.CompletedProcess:
    proc = _popen(*args, env_extra=env_extra)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def _error_line(r: subprocess.CompletedProcess, code: int) -> str:
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("emse3: error:")]
    assert len(lines) == 1, r.stderr
    return lines[0]


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def reference(clip, tmp_path_factory) -> Path:
    """An uninterrupted run of the clip (the truth a killed run's final files must equal)."""
    out = tmp_path_factory.mktemp("real_faults_ref") / "run"
    r = _run("run", clip, "--out", out)
    assert r.returncode == 0, r.stderr
    return out


# ---------------------------------------------------------------------------------------------
# read-only output
# ---------------------------------------------------------------------------------------------

def test_a_read_only_output_is_one_line_exit_2_for_every_command(clip, tmp_path, root_mounts):
    src = tmp_path / "share"
    (src / "empty").mkdir(parents=True)
    with read_only_view(src, tmp_path / "ro") as ro:
        cases = [(("run", clip, "--out", ro / "new"), ro / "new", "pass a writable folder"),
                 (("run", clip, "--out", ro / "empty"), ro / "empty", "read-only"),
                 (("render", "--frames", "2", "--out", ro / "r"), ro / "r", "writable"),
                 (("synth", "--trials", "2", "--out", ro / "s"), ro / "s", "writable"),
                 (("batch", clip, "--out", ro / "b"), ro / "b", "writable")]
        for args, where, fix in cases:
            line = _error_line(_run(*args), 2)
            assert str(where) in line and fix in line, (args, line)
            assert "read-only file system" in line.lower(), line
        assert sorted(p.name for p in src.rglob("*")) == ["empty"]       # nothing written


def test_eval_json_onto_a_read_only_folder_keeps_the_earlier_file(tmp_path, root_mounts):
    from emse3_cli.io.trajectory import write_kitti
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, 2, 3] = np.arange(5.0)
    src = tmp_path / "share"
    src.mkdir()
    write_kitti(src / "gt.txt", T)
    write_kitti(src / "est.txt", T)
    assert _run("eval", src / "gt.txt", src / "est.txt", "--json", src / "m.json").returncode == 0
    before = _snapshot(src)
    with read_only_view(src, tmp_path / "ro") as ro:
        line = _error_line(_run("eval", ro / "gt.txt", ro / "est.txt", "--json", ro / "m.json"), 2)
    assert str(tmp_path / "ro" / "m.json") in line and "write to another folder" in line, line
    assert _snapshot(src) == before


def test_resume_into_a_folder_turned_read_only_changes_nothing(clip, tmp_path, root_mounts):
    """A run stopped by SIGINT, its folder then read-only (a share remounted read-only,
    a full quota turned off): ``--resume`` says so in one line and leaves the partial result
    as it was; from a writable path the same folder still resumes."""
    src = tmp_path / "share"
    src.mkdir()
    out = src / "run"
    proc = _popen("run", clip, "--out", out, env_extra={"EMSE3_CHECKPOINT_INTERVAL_S": "0"})
    try:
        _wait_until(lambda: _rows(out) >= 3, proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    before = _snapshot(out)
    assert json.loads(before[Path("report.json")])["status"] == "partial"
    with read_only_view(src, tmp_path / "ro") as ro:
        line = _error_line(_run("run", "--resume", ro / "run"), 2)
    assert str(tmp_path / "ro" / "run") in line and "read-only" in line, line
    assert _snapshot(out) == before
    assert _run("run", "--resume", out).returncode == 0
    assert json.loads((out / "report.json").read_text())["status"] == "complete"


# ---------------------------------------------------------------------------------------------
# a full disk under an earlier complete result
# ---------------------------------------------------------------------------------------------

def test_eval_json_on_a_full_disk_keeps_the_earlier_complete_file(tmp_path, root_mounts):
    """The real counterpart of test_hardening's mocked full disk: m.json holds an earlier
    complete result, then the disk fills up (a filler file takes the rest of the tmpfs)."""
    from emse3_cli.io.trajectory import write_kitti
    T = np.tile(np.eye(4), (200, 1, 1))
    T[:, 2, 3] = np.arange(200.0)
    write_kitti(tmp_path / "gt.txt", T)
    T[:, 0, 3] = 0.01 * np.arange(200.0)
    write_kitti(tmp_path / "est.txt", T)
    with mounted(tmp_path / "disk", "64k") as disk:
        js = disk / "m.json"
        r = _run("eval", tmp_path / "gt.txt", tmp_path / "est.txt", "--json", js)
        assert r.returncode == 0, r.stderr
        before = js.read_bytes()
        json.loads(before)
        with (disk / "filler").open("wb", buffering=0) as fh:    # the rest of the disk
            try:
                while fh.write(b"\0" * 4096):
                    pass
            except OSError:
                pass
        r = _run("eval", tmp_path / "gt.txt", tmp_path / "est.txt", "--json", js)
        line = _error_line(r, 1)
        assert str(js) in line and "no space left on device" in line, line
        assert "free some space" in line, line
        assert js.read_bytes() == before                       # the earlier result, whole
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "m.json"]   # no temp file


# ---------------------------------------------------------------------------------------------
# SIGKILL mid-write
# ---------------------------------------------------------------------------------------------

def _rows(out: Path) -> int:
    try:
        return max(0, len((out / "frames.csv").read_bytes().splitlines()) - 1)
    except OSError:
        return 0


def _wait_until(cond, proc, timeout: float = 180.0) -> None:
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            pytest.fail(f"emse3 ended (exit {proc.returncode}) before the moment to kill it")
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"the moment to kill emse3 did not come in {timeout} s")
        time.sleep(0.002)


def assert_whole_files(out: Path, reference: Path) -> set:
    """Every final file in ``out`` is whole: equal to the uninterrupted run's or, for the files
    of a folder still being written, parses completely. Returns the names present."""
    import cv2

    from emse3_cli.io.checkpoint import load_checkpoint
    from emse3_cli.io.trajectory import read_kitti
    names = {p.name for p in out.iterdir()}
    json.loads((out / ".emse3.json").read_text())
    rows = (out / "frames.csv").read_text().splitlines() if "frames.csv" in names else []
    assert all(r.count(",") == rows[0].count(",") for r in rows), "a torn frames.csv row"
    if "report.json" in names:
        rep = json.loads((out / "report.json").read_text())
        assert rep["status"] in ("partial", "complete"), rep["status"]
    for name in ("poses.txt", "trajectory_tum.txt", "covariances.npz", "README.md",
                 "config_resolved.yaml"):
        if name in names:     # written once, from the whole run: the uninterrupted run's bytes
            assert (out / name).read_bytes() == (reference / name).read_bytes(), name
    if "poses.txt" in names:
        assert len(read_kitti(out / "poses.txt")) == N_FRAMES == len(rows) - 1
    if "covariances.npz" in names:
        with np.load(out / "covariances.npz") as z:
            assert z["pose_covs"].shape == (N_FRAMES, 6, 6)
    if "trajectory_top.png" in names:
        assert cv2.imread(str(out / "trajectory_top.png")) is not None, "a torn PNG"
    if "resume.pkl" in names:
        load_checkpoint(out / "resume.pkl", "run")
    if "poses_partial.txt" in names:        # appended per frame: whole lines only
        text = (out / "poses_partial.txt").read_text()
        assert all(len(ln.split()) == 12 for ln in text.splitlines()), "a torn pose line"
    return names


#: the moments a run is killed at: (name, the condition polled every 2 ms, checkpoint per frame)
MOMENTS = [
    ("manifest", lambda o: (o / ".emse3.json").exists(), False),
    ("first rows", lambda o: _rows(o) >= 2, False),
    ("checkpoint", lambda o: (o / "resume.pkl").exists() and _rows(o) >= 4, True),
    ("final poses", lambda o: (o / "poses.txt").exists(), False),
    ("final covariances", lambda o: (o / "covariances.npz").exists(), False),
]


def test_sigkill_at_any_moment_leaves_whole_files_or_none(clip, reference, tmp_path):
    seen = {}
    for name, cond, every_frame in MOMENTS:
        out = tmp_path / name.replace(" ", "_")
        env = {"EMSE3_CHECKPOINT_INTERVAL_S": "0"} if every_frame else None
        proc = _popen("run", clip, "--out", out, env_extra=env)
        try:
            _wait_until(lambda: cond(out), proc)
            proc.send_signal(signal.SIGKILL)
            proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == -signal.SIGKILL, name
        seen[name] = assert_whole_files(out, reference)
    print("\n" + "\n".join(f"killed at {k}: {sorted(v)}" for k, v in seen.items()))
    assert "poses.txt" in seen["final poses"]
    # a killed folder is emse3's to replace: --overwrite clears it, temporary files included
    out = tmp_path / "final_covariances"
    r = _run("run", clip, "--out", out, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert not [p for p in out.iterdir() if ".emse3-tmp-" in p.name]
    assert (out / "poses.txt").read_bytes() == (reference / "poses.txt").read_bytes()
