"""Issue 10, "nothing lost, nothing overwritten, every mistake a clear line": one CLI test per case.

Each refusal asserts the exit code, exactly one ``error:`` line naming the file or key, no
traceback, and that the user's files already there are byte-identical afterwards. Inputs are
generated in tmp_path; where real images are needed, a few frames of KITTI 06 are copied there.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from emse3_cli.cli import main
from emse3_cli.io.output import (MANIFEST_NAME, atomic_open, atomic_write_text, check_no_overlap,
                                 prepare_output_dir)
from emse3_cli.errors import UserError
from conftest import KITTI_04_12_CALIB_YAML
from mounts import CAN_MOUNT

#: exit code of a refused input (usage or input error)
INPUT_ERROR = 2

CALIB = KITTI_04_12_CALIB_YAML
TINY_CALIB = "f: 50.0\ncx: 32.0\ncy: 24.0\nbaseline: 0.5\nwidth: 64\nheight: 48\n"
SYNTH_TINY = ["--trials", "1", "--ratios", "0", "--hypotheses", "20", "--landmarks", "30",
              "--workers", "1", "--selectors", "em"]


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------

def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def snapshot(folder: Path) -> dict[str, str]:
    """{relative path: sha256} of every file under ``folder``."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_refused(res, code: int, *needles: str) -> str:
    """Exit ``code``, one error line holding every needle, no traceback; returns the line."""
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    lines = [ln for ln in res.output.splitlines() if "error:" in ln.lower()]
    assert len(lines) == 1, res.output
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


#: files a README says never hold a NaN (text files scanned for nan/inf tokens, npz arrays checked)
NAN_FREE_TEXT = ("frames.csv", "config_resolved.yaml", "trajectory_tum.txt", "poses.txt",
                 "trials.csv", "summary.csv")


def assert_no_nan(folder: Path) -> None:
    """No NaN or infinity in any result file under ``folder`` (report.json: null instead)."""
    import re
    token = re.compile(r"(?<![A-Za-z_])(nan|inf|-inf|infinity)(?![A-Za-z_])", re.IGNORECASE)
    checked = 0
    for p in folder.rglob("*"):
        if p.name in NAN_FREE_TEXT:
            text = p.read_text()
            if p.name == "config_resolved.yaml":        # YAML's own spelling of them
                assert ".nan" not in text.lower() and ".inf" not in text.lower(), p
            else:
                assert not token.search(text), (p, token.search(text).group(0))
            checked += 1
        elif p.suffix == ".npz":
            with np.load(p) as z:
                for k in z.files:
                    if z[k].dtype.kind == "f":
                        assert np.all(np.isfinite(z[k])), (p, k)
            checked += 1
        elif p.name == "report.json":
            json.loads(p.read_text(), parse_constant=lambda c: pytest.fail(f"{p}: {c}"))
            checked += 1
    assert checked, f"no result file under {folder}"


def user_files(folder: Path) -> dict[str, str]:
    """A folder holding a user's own files (not an emse3 result); returns its snapshot."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "notes.txt").write_text("my notes, not emse3's\n")
    (folder / "poses.txt").write_bytes(b"my own poses\x00\x01")
    return snapshot(folder)


@pytest.fixture()
def tiny_seq(tmp_path) -> Path:
    """A generic-layout sequence of three 64x48 noise frames (opens fine; nothing to track)."""
    root = tmp_path / "tiny"
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        (root / side).mkdir(parents=True)
        for i in range(3):
            cv2.imwrite(str(root / side / f"{i:04d}.png"),
                        rng.integers(0, 255, (48, 64), dtype=np.uint8))
    (root / "calib.yaml").write_text(TINY_CALIB)
    return root


@pytest.fixture(scope="module")
def kitti3(shared_data, tmp_path_factory) -> Path:
    """Three real frames of KITTI 06 copied into a generic-layout folder."""
    src = shared_data / "kitti_odometry" / "sequences" / "06"
    root = tmp_path_factory.mktemp("hard") / "kitti06"
    for side, cam in (("left", "image_0"), ("right", "image_1")):
        (root / side).mkdir(parents=True)
        for i in range(3):
            shutil.copy(src / cam / f"{i:06d}.png", root / side / f"{i:06d}.png")
    (root / "calib.yaml").write_text(CALIB)
    return root


@pytest.fixture(scope="module")
def kitti3_result(kitti3, tmp_path_factory) -> Path:
    """A complete `emse3 run` result of kitti3 (copy it before changing it)."""
    out = tmp_path_factory.mktemp("hardres") / "run"
    res = invoke("run", kitti3, "--out", out)
    assert res.exit_code == 0, res.output
    return out


# ---------------------------------------------------------------------------------------------
# 1. output safety
# ---------------------------------------------------------------------------------------------

def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path):
    p = tmp_path / "result.txt"
    p.write_text("old complete result\n")
    with pytest.raises(RuntimeError):
        with atomic_open(p) as fh:
            fh.write("half a new res")
            raise RuntimeError("disk gone")
    assert p.read_text() == "old complete result\n"
    assert [q.name for q in tmp_path.iterdir()] == ["result.txt"]      # no temp file left
    atomic_write_text(p, "new\n")
    assert p.read_text() == "new\n"


def test_overlap_rules_on_resolved_paths(tmp_path):
    (tmp_path / "seq").mkdir()
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "seq")
    for out in (tmp_path / "seq", link, tmp_path / "seq" / "out", link / "x" / ".." / "out",
                tmp_path):
        with pytest.raises(UserError, match="the output"):
            check_no_overlap([out], [tmp_path / "seq"])
    check_no_overlap([tmp_path / "out"], [tmp_path / "seq", None])


def test_run_refuses_a_non_empty_folder_that_is_not_a_result(tiny_seq, tmp_path):
    out = tmp_path / "mine"
    before = user_files(out)
    res = invoke("run", tiny_seq, "--out", out)
    assert_refused(res, INPUT_ERROR, str(out), "not empty", "--overwrite")
    assert snapshot(out) == before and not (out / MANIFEST_NAME).exists()


def test_run_overwrite_never_replaces_a_users_file(tiny_seq, tmp_path):
    out = tmp_path / "mine"
    before = user_files(out)
    res = invoke("run", tiny_seq, "--out", out, "--overwrite")
    assert_refused(res, INPUT_ERROR, str(out / "poses.txt"), "not written by emse3")
    assert snapshot(out) == before


def test_run_refuses_an_earlier_result_without_overwrite(kitti3, kitti3_result, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(kitti3_result, out)
    before = snapshot(out)
    res = invoke("run", kitti3, "--out", out)
    assert_refused(res, INPUT_ERROR, str(out), "earlier emse3 run result", "--overwrite")
    assert snapshot(out) == before


def test_run_overwrite_replaces_only_emse3s_files(kitti3, kitti3_result, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(kitti3_result, out)
    (out / "my_notes.txt").write_text("keep me\n")
    (out / "plots").mkdir()
    (out / "plots" / "mine.png").write_bytes(b"\x89PNG mine")
    mine = {k: v for k, v in snapshot(out).items() if k in ("my_notes.txt", "plots/mine.png")}
    (out / "report.json").write_text('{"status": "complete", "stale": true}')
    res = invoke("run", kitti3, "--out", out, "--overwrite")
    assert res.exit_code == 0, res.output
    after = snapshot(out)
    assert {k: after[k] for k in mine} == mine
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "complete" and "stale" not in rep
    assert rep["emse3_version"] and len(rep["config_sha256"]) == 64
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    assert manifest["command"] == "run"
    assert "my_notes.txt" not in manifest["files"] and "report.json" in manifest["files"]
    assert len(np.loadtxt(out / "poses.txt")) == len((out / "frames.csv").read_text().splitlines()) - 1


def test_interrupted_overwrite_leaves_no_older_complete_report(kitti3, kitti3_result, tmp_path,
                                                               monkeypatch):
    from emse3_cli import pipeline
    out = tmp_path / "run"
    shutil.copytree(kitti3_result, out)
    real = pipeline.run_trackers

    def interrupted(seq, cfgs, on_frame=None, **kw):
        def cb(i, rec):
            on_frame(i, rec)
            if rec.index == 1:
                raise KeyboardInterrupt
        return real(seq, cfgs, on_frame=cb, **kw)

    monkeypatch.setattr(pipeline, "run_trackers", interrupted)
    res = invoke("run", kitti3, "--out", out, "--overwrite")
    assert res.exit_code != 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "partial" and "gt" not in rep
    assert not (out / "poses.txt").exists() and not (out / "covariances.npz").exists()
    assert len((out / "poses_partial.txt").read_text().splitlines()) == 2


def test_failed_run_says_failed_in_its_report(kitti3, tmp_path, monkeypatch):
    """An input error mid-run that is not one frame's (here the frames' source failing as a bag
    that changed since it was opened does): the run stops, report.json says failed."""
    from emse3_cli.errors import UserError
    from emse3_cli.io.frames import ImageFiles
    real = ImageFiles.read

    def read(self, i):
        if i == 2:
            raise UserError(f"{self.left[i]}: the source changed since it was opened")
        return real(self, i)

    monkeypatch.setattr(ImageFiles, "read", read)
    out = tmp_path / "out"
    res = invoke("run", kitti3, "--out", out)
    assert_refused(res, INPUT_ERROR, "000002.png", "changed since")
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "failed" and "000002.png" in rep["error"]
    assert rep["frames_written"] == 2


def test_an_unreadable_image_mid_run_is_bridged_not_failed(kitti3, tmp_path):
    """The same frame's image damaged instead: bridged (issue 32), the run complete."""
    seq = tmp_path / "seq"
    shutil.copytree(kitti3, seq)
    (seq / "left" / "000002.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    res = invoke("run", seq, "--out", out)
    assert res.exit_code == 0, res.output
    assert "warning: frame 2: " in res.output and "000002.png: unreadable image" in res.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "complete" and rep["unreadable_frames"] == [2]


@pytest.mark.parametrize("where", ["inside", "equal", "contains"])
def test_run_output_overlapping_the_input_is_refused(tiny_seq, tmp_path, where):
    before = snapshot(tiny_seq)
    if where == "inside":
        out = tiny_seq / "results"
    elif where == "equal":
        out = tiny_seq
    else:
        out = tmp_path
    res = invoke("run", tiny_seq, "--out", out)
    assert_refused(res, INPUT_ERROR, str(out), str(tiny_seq))
    assert snapshot(tiny_seq) == before and not (tiny_seq / "results").exists()


def test_run_config_inside_the_output_is_refused(tiny_seq, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "cfg.yaml").write_text("hypotheses: 50\n")
    before = snapshot(out)
    res = invoke("run", tiny_seq, "--config", out / "cfg.yaml", "--out", out, "--overwrite")
    assert_refused(res, INPUT_ERROR, str(out), "contains the input")
    assert snapshot(out) == before


def test_synth_refuses_a_users_folder_and_an_earlier_result(tmp_path):
    out = tmp_path / "mine"
    before = user_files(out)
    assert_refused(invoke("synth", "--out", out, *SYNTH_TINY), INPUT_ERROR, str(out), "not empty")
    assert snapshot(out) == before
    out2 = tmp_path / "synth"
    assert invoke("synth", "--out", out2, *SYNTH_TINY).exit_code == 0
    first = snapshot(out2)
    assert_refused(invoke("synth", "--out", out2, *SYNTH_TINY), INPUT_ERROR, "earlier emse3 synth")
    assert snapshot(out2) == first
    (out2 / "keep.txt").write_text("mine\n")
    res = invoke("synth", "--out", out2, *SYNTH_TINY, "--overwrite")
    assert res.exit_code == 0, res.output
    assert (out2 / "keep.txt").read_text() == "mine\n" and (out2 / "summary.csv").is_file()
    assert_no_nan(out2)


def test_synth_refuses_a_run_result_folder(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / MANIFEST_NAME).write_text(json.dumps({"program": "emse3", "command": "run",
                                                 "files": ["poses.txt"]}))
    (out / "poses.txt").write_text("x\n")
    before = snapshot(out)
    res = invoke("synth", "--out", out, *SYNTH_TINY, "--overwrite")
    assert_refused(res, INPUT_ERROR, str(out), "emse3 run result, not a synth result")
    assert snapshot(out) == before


def test_compare_refuses_a_users_folder_before_any_run(tiny_seq, tmp_path):
    out = tmp_path / "mine"
    before = user_files(out)
    res = invoke("compare", tiny_seq, "--selectors", "em", "--out", out)
    assert_refused(res, INPUT_ERROR, str(out), "not an emse3 compare result")
    assert snapshot(out) == before


def test_eval_json_refuses_a_file_it_did_not_write(shared_data, tmp_path):
    d = shared_data / "reference_trajectories"
    gt, est = d / "KITTI_00_gt.txt", d / "KITTI_00_ORB.txt"
    js = tmp_path / "m.json"
    js.write_text('{"mine": 1}\n')
    before = js.read_bytes()
    assert_refused(invoke("eval", gt, est, "--json", js), INPUT_ERROR, str(js),
                   "not written by emse3 eval", "--overwrite")
    assert js.read_bytes() == before
    assert invoke("eval", gt, est, "--json", js, "--overwrite").exit_code == 0
    assert json.loads(js.read_text())["command"] == "emse3 eval"
    assert invoke("eval", gt, est, "--json", js).exit_code == 0   # its own file: replaced


def test_eval_json_onto_an_input_is_refused(tmp_path):
    from emse3_cli.io.trajectory import write_kitti
    gt = tmp_path / "gt.txt"
    write_kitti(gt, np.tile(np.eye(4), (3, 1, 1)))
    before = gt.read_bytes()
    res = invoke("eval", gt, gt, "--json", gt, "--overwrite")
    assert_refused(res, INPUT_ERROR, str(gt), "is the input")
    assert gt.read_bytes() == before


def test_prepare_output_dir_clears_only_listed_files(tmp_path):
    out = tmp_path / "o"
    od = prepare_output_dir(out, "run")
    od.file("a.txt").write_text("a")
    (out / "user.txt").write_text("u")
    (out / ".a.txt.emse3-tmp-xyz").write_text("leftover")
    od2 = prepare_output_dir(out, "run", overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST_NAME, "user.txt"]
    assert od2.files == ()


def test_overwrite_clears_sub_results_so_a_smaller_compare_leaves_no_stale_folder(tmp_path):
    out = tmp_path / "cmp"
    od = prepare_output_dir(out, "compare")
    for sel in ("em", "ransac", "pnp"):
        sub = prepare_output_dir(od.subdir(sel), "run")
        sub.file("poses.txt").write_text("old")
    (out / "pnp" / "my_notes.txt").write_text("mine")          # a user's file in one of them
    od2 = prepare_output_dir(out, "compare", overwrite=True, writes=("em",))
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST_NAME, "pnp"]
    assert sorted(p.name for p in (out / "pnp").iterdir()) == ["my_notes.txt"]
    assert od2.files == ()
    sub = prepare_output_dir(od2.subdir("em"), "run")                # the new, smaller compare
    assert sub.path == out / "em"


# ---------------------------------------------------------------------------------------------
# 2. no traceback for a user's mistake
# ---------------------------------------------------------------------------------------------

def _eval_pair(tmp_path) -> tuple[Path, Path]:
    from emse3_cli.io.trajectory import write_kitti
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 2, 3] = np.arange(4.0)
    write_kitti(tmp_path / "gt.txt", T)
    write_kitti(tmp_path / "est.txt", T)
    return tmp_path / "gt.txt", tmp_path / "est.txt"


def test_permission_denied_is_one_line_exit_2(tmp_path, monkeypatch):
    # mocked for everyone: root (CI) ignores permission bits, so no real EACCES there; the
    # real read-only folder (EROFS) is test_real_faults.py's
    import errno
    from emse3_cli.io import output
    gt, est = _eval_pair(tmp_path)

    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path))
    monkeypatch.setattr(output.tempfile, "mkstemp", denied)
    res = invoke("eval", gt, est, "--json", tmp_path / "m.json")
    line = assert_refused(res, 2, str(tmp_path / "m.json"), "permission denied", "permissions")
    assert line.startswith("emse3: error: ")
    assert not (tmp_path / "m.json").exists()


@pytest.mark.skipif(CAN_MOUNT, reason="as root the real full disk runs instead: "
                    "test_real_faults.py::test_eval_json_on_a_full_disk_keeps_the_earlier_"
                    "complete_file")
def test_disk_full_is_a_run_failure_exit_1_and_keeps_the_old_file(tmp_path, monkeypatch):
    import errno
    from emse3_cli.io import output
    gt, est = _eval_pair(tmp_path)
    js = tmp_path / "m.json"
    assert invoke("eval", gt, est, "--json", js).exit_code == 0
    before = js.read_bytes()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(output.os, "fsync", full)
    res = invoke("eval", gt, est, "--json", js)
    assert_refused(res, 1, str(js), "no space left on device", "free some space")
    assert js.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["est.txt", "gt.txt", "m.json"]


def test_unexpected_exception_is_a_bug_line_and_debug_shows_the_traceback(tmp_path, monkeypatch):
    from emse3_cli.jobs import eval as eval_mod
    gt, est = _eval_pair(tmp_path)

    def broken(*a, **k):
        raise ZeroDivisionError("float division by zero")
    monkeypatch.setattr(eval_mod, "evaluate", broken)
    res = invoke("eval", gt, est)
    assert_refused(res, 1, "ZeroDivisionError", "this is a bug", "--debug")
    res = CliRunner().invoke(main, ["--debug", "eval", str(gt), str(est)])
    assert res.exit_code == 1 and "Traceback" in res.output and "this is a bug" in res.output


def test_click_usage_errors_keep_exit_2_and_usage_line(tmp_path):
    res = invoke("run", tmp_path, "--selector")
    assert res.exit_code == 2 and "requires an argument" in res.output
    assert "Traceback" not in res.output
    res = invoke("run")
    assert res.exit_code == 2 and "Usage:" in res.output and "SEQUENCE" in res.output
    res = invoke("synth", "--out", tmp_path / "o", "--trials", "0")
    assert res.exit_code == 2 and "--trials" in res.output
    assert not (tmp_path / "o").exists()


def test_demo_missing_clip_uses_the_same_one_line_format(tmp_path, monkeypatch):
    from emse3_cli.commands import demo
    monkeypatch.setattr(demo, "REPO_ROOT", tmp_path / "repo")
    res = invoke("demo", "--kitti", "--out", tmp_path / "o")
    assert_refused(res, 2, "demo clip (KITTI odometry 06) is not there")


# ---------------------------------------------------------------------------------------------
# 3. validation at the door
# ---------------------------------------------------------------------------------------------

BINARY = b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe binary"


def test_binary_config_names_the_file(tiny_seq, tmp_path):
    cfg = tmp_path / "run.yaml"
    cfg.write_bytes(BINARY)
    res = invoke("run", tiny_seq, "--config", cfg, "--out", tmp_path / "o")
    assert_refused(res, 2, str(cfg), "not UTF-8 text", "YAML file")
    assert not (tmp_path / "o").exists()
    res = invoke("synth", "--config", cfg, "--out", tmp_path / "o")
    assert_refused(res, 2, str(cfg), "not UTF-8 text")


def test_binary_calibration_names_the_file(tiny_seq, tmp_path):
    cal = tmp_path / "calib.yaml"
    cal.write_bytes(BINARY)
    res = invoke("run", tiny_seq, "--calib", cal, "--out", tmp_path / "o")
    assert_refused(res, 2, str(cal), "not UTF-8 text")
    (tiny_seq / "calib.yaml").write_bytes(b"f: 50\xff\n")       # the sequence's own
    res = invoke("run", tiny_seq, "--out", tmp_path / "o")
    assert_refused(res, 2, str(tiny_seq / "calib.yaml"), "not UTF-8 text")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("yaml_text, needles", [
    ("max_depth_baselines: 0\n", ("max_depth_baselines is 0.0", "> 0, or null")),
    ("max_depth_baselines: -40\n", ("max_depth_baselines is -40.0",)),
    ("max_depth_m: 0\n", ("max_depth_m is 0.0",)),
    ("seed: -1\n", ("seed is -1", "integer >= 0")),
    ("pnp:\n  method: ransac\n", ("pnp.method is 'ransac'", "'magsac' or 'default'")),
    ("select:\n  ransac:\n    chunk: 0\n", ("select.ransac.chunk is 0", "integer >= 1")),
    ("select:\n  em:\n    max_iter: 0\n", ("select.em.max_iter is 0",)),
    ("select:\n  refine:\n    consistency_p: 1.5\n", ("select.refine.consistency_p is 1.5",)),
    ("process_noise_trans_m: .nan\n", ("process_noise_trans_m is nan", "finite number")),
    ("bridge_min_sigma_rot_rad: -1\n", ("bridge_min_sigma_rot_rad is -1.0",)),
    ("matcher:\n  orb_fast_threshold: 0\n", ("matcher.orb_fast_threshold is 0",)),
    ("hypotheses: .inf\n", ("hypotheses", "expected an integer")),
])
def test_nonsensical_run_config_names_key_and_value(tiny_seq, tmp_path, yaml_text, needles):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml_text)
    res = invoke("run", tiny_seq, "--config", cfg, "--out", tmp_path / "o")
    assert_refused(res, 2, f"{cfg}: ", *needles)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, needles", [
    (["--seed", "-3"], ("seed is -3", "integer >= 0")),
    (["--config", "{cfg}"], ("select.ransac.chunk is 0",)),
    (["--config", "{cfg_timing}"], ("timing.trials is 0",)),
])
def test_nonsensical_synth_config_names_key_and_value(tmp_path, args, needles):
    (tmp_path / "c.yaml").write_text("select:\n  ransac:\n    chunk: 0\n")
    (tmp_path / "t.yaml").write_text("timing:\n  trials: 0\n")
    args = [a.format(cfg=tmp_path / "c.yaml", cfg_timing=tmp_path / "t.yaml") for a in args]
    res = invoke("synth", "--out", tmp_path / "o", *args)
    assert_refused(res, 2, *needles)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("calib_text, needles", [
    (TINY_CALIB.replace("f: 50.0", "f: .nan"), ("f is nan", "finite number")),
    (TINY_CALIB.replace("baseline: 0.5", "baseline: .inf"), ("baseline is inf",)),
    (TINY_CALIB.replace("baseline: 0.5", "baseline: 0"), ("baseline is 0", "metres (> 0)")),
    (TINY_CALIB.replace("baseline: 0.5", "baseline: -0.5"), ("baseline is -0.5",)),
    (TINY_CALIB.replace("cx: 32.0", "cx: 640.0"), ("principal point (640, 24)", "64x48")),
    (TINY_CALIB.replace("cy: 24.0", "cy: -3"), ("principal point (32, -3)",)),
])
def test_bad_calibration_values_are_refused(tiny_seq, tmp_path, calib_text, needles):
    cal = tmp_path / "cal.yaml"
    cal.write_text(calib_text)
    res = invoke("run", tiny_seq, "--calib", cal, "--out", tmp_path / "o")
    assert_refused(res, 2, str(cal), *needles)
    assert not (tmp_path / "o").exists()


def test_kitti_calibration_with_nan_is_refused(tmp_path, shared_data):
    seq = tmp_path / "sequences" / "06"
    src = shared_data / "kitti_odometry" / "sequences" / "06"
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        shutil.copy(src / cam / "000000.png", seq / cam / "000000.png")
    lines = (src / "calib.txt").read_text().splitlines()
    lines[1] = "P1: nan" + lines[1][lines[1].index(" ", 4):]
    (seq / "calib.txt").write_text("\n".join(lines) + "\n")
    res = invoke("run", seq, "--out", tmp_path / "o")
    assert_refused(res, 2, str(seq / "calib.txt"), "P1", "finite")


def test_implausible_baseline_warns_and_runs(tiny_seq, tmp_path):
    cal = tmp_path / "cal.yaml"
    cal.write_text(TINY_CALIB.replace("baseline: 0.5", "baseline: 0.005"))
    res = invoke("run", tiny_seq, "--calib", cal, "--out", tmp_path / "o", "--allow-bridged")
    assert res.exit_code == 0, res.output
    warn = [ln for ln in res.output.splitlines() if "emse3: warning:" in ln and "baseline" in ln]
    assert len(warn) == 1 and str(cal) in warn[0] and "baseline 0.005 m" in warn[0], res.output
    assert "Traceback" not in res.output
    assert json.loads((tmp_path / "o" / "report.json").read_text())["status"] == "complete"
    assert_no_nan(tmp_path / "o")


def _gt_file(tmp_path, mutate) -> Path:
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 2, 3] = [0.0, 0.8, 1.6]
    mutate(T)
    gt = tmp_path / "gt.txt"
    np.savetxt(gt, T[:, :3, :].reshape(3, 12))
    return gt


@pytest.mark.parametrize("mutate, needles", [
    (lambda T: T.__setitem__((1, 0, 0), 2.0), ("pose 1", "not orthonormal")),
    (lambda T: T.__setitem__((2, 1, 1), -1.0), ("pose 2", "not orthonormal", "det -1")),
    (lambda T: T.__setitem__((2, 0, 3), np.nan), ("line 3", "NaN or inf")),
])
def test_bad_ground_truth_is_refused_before_the_first_frame(tiny_seq, tmp_path, mutate, needles):
    gt = _gt_file(tmp_path, mutate)
    res = invoke("run", tiny_seq, "--gt", gt, "--out", tmp_path / "o")
    assert_refused(res, 2, str(gt), *needles)
    assert not (tmp_path / "o").exists()


def test_eval_refuses_a_kitti_file_whose_rotations_are_not_rotations(tmp_path):
    good = _gt_file(tmp_path, lambda T: None)
    bad = tmp_path / "est.txt"
    T = np.tile(np.eye(4), (3, 1, 1))
    T[1, :3, :3] *= 1.5                     # a scaled "rotation"
    np.savetxt(bad, T[:, :3, :].reshape(3, 12))
    for args in ((good, bad), (bad, good)):
        res = invoke("eval", *args)
        assert_refused(res, 2, str(bad), "line 2", "not orthonormal")


def test_tum_ground_truth_with_a_zero_quaternion_is_refused(tiny_seq, tmp_path):
    gt = tmp_path / "gt.tum"
    gt.write_text("0 0 0 0 0 0 0 1\n1 0 0 1 0 0 0 0\n2 0 0 2 0 0 0 1\n")
    res = invoke("run", tiny_seq, "--gt", gt, "--out", tmp_path / "o")
    assert_refused(res, 2, str(gt), "line 2", "norm 0, not 1", "unit quaternion")


def test_sequence_path_with_non_utf8_bytes_runs(kitti3, tmp_path):
    import os
    import subprocess
    import sys
    base = os.fsencode(tmp_path) + b"/seq\xff\xfe"
    shutil.copytree(kitti3, os.fsdecode(base))
    out = os.fsencode(tmp_path) + b"/out\xff"
    r = subprocess.run([sys.executable, "-c", "from emse3_cli.cli import main; main()", b"run",
                        base, b"--out", out], capture_output=True, timeout=120)
    text = (r.stdout + r.stderr).decode("utf-8", "replace")
    assert r.returncode == 0, text             # was a segfault (-11) in cv2.imread
    assert "seq\\xff\\xfe" in text and "Traceback" not in text
    rep = json.loads(open(out + b"/report.json", encoding="utf-8").read())
    assert rep["status"] == "complete" and rep["sequence"]["name"] == "seq\\xff\\xfe"
    Path(os.fsdecode(base) + "/left/000000.png").write_bytes(b"broken")   # checked up front
    res = invoke("run", os.fsdecode(base), "--out", os.fsdecode(out + b"2"))
    assert_refused(res, 2, "seq\\xff\\xfe/left/000000.png: unreadable image")


# ---------------------------------------------------------------------------------------------
# 4. exit codes: a mostly bridged run fails
# ---------------------------------------------------------------------------------------------

def test_mostly_bridged_run_warns_and_exits_1(tiny_seq, tmp_path):
    out = tmp_path / "o"
    res = invoke("run", tiny_seq, "--out", out)
    assert_refused(res, 1, str(out), "2 of 2 frames (100 %) were bridged",
                   "max_bridged_share 0.5", "--allow-bridged")
    assert "WARNING" in res.output and "mostly a guess" in res.output
    rep = json.loads((out / "report.json").read_text())       # the result is still written
    assert rep["status"] == "complete" and rep["bridged_share_exceeded"] is True
    assert rep["bridged_share"] == 1.0 and rep["max_bridged_share"] == 0.5
    assert (out / "poses.txt").is_file()
    assert_no_nan(out)


def test_allow_bridged_and_the_config_key(tiny_seq, tmp_path):
    res = invoke("run", tiny_seq, "--out", tmp_path / "a", "--allow-bridged")
    assert res.exit_code == 0, res.output
    assert "mostly a guess" in res.output                     # still warned
    cfg = tmp_path / "c.yaml"
    cfg.write_text("max_bridged_share: 1.0\n")
    res = invoke("run", tiny_seq, "--out", tmp_path / "b", "--config", cfg)
    assert res.exit_code == 0, res.output
    assert "mostly a guess" not in res.output
    cfg.write_text("max_bridged_share: 1.5\n")
    res = invoke("run", tiny_seq, "--out", tmp_path / "c", "--config", cfg)
    assert_refused(res, 2, str(cfg), "max_bridged_share is 1.5", "between 0 and 1")


def test_compare_writes_everything_then_exits_1_on_a_bridged_run(tiny_seq, tmp_path):
    out = tmp_path / "cmp"
    res = invoke("compare", tiny_seq, "--selectors", "em,ransac", "--out", out)
    assert_refused(res, 1, str(out / "em"), "were bridged", "--allow-bridged")
    assert (out / "compare.csv").is_file() and (out / "ransac" / "report.json").is_file()
    res = invoke("compare", tiny_seq, "--selectors", "em", "--out", out, "--overwrite",
                 "--allow-bridged")
    assert res.exit_code == 0, res.output
    assert_no_nan(out)


def test_chunked_run_warns_of_a_mostly_bridged_run_as_a_single_pass_does(tiny_seq, tmp_path):
    """``--chunks`` (a real Dask LocalCluster) prints the same loud warning and exit code."""
    out = tmp_path / "o"
    res = invoke("run", tiny_seq, "--out", out, "--chunks", "2", "--workers", "1")
    assert_refused(res, 1, str(out), "were bridged", "--allow-bridged")
    assert "WARNING" in res.output and "mostly a guess" in res.output
    assert json.loads((out / "report.json").read_text())["bridged_share_exceeded"] is True
