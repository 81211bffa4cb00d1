"""``emse3 eval``: figures on the reference pair, JSON output, TUM association, and one-line errors
with a non-zero exit code for bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from emse3_cli.cli import main
from emse3_cli.io.trajectory import read_kitti, write_tum


@pytest.fixture(scope="module")
def ref(shared_data):
    d = shared_data / "reference_trajectories"
    return d / "KITTI_00_gt.txt", d / "KITTI_00_ORB.txt", d / "KITTI_00_gt_times.txt"


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_eval_reference_pair_prints_figures_and_writes_json(ref, tmp_path):
    gt, est, _ = ref
    out = tmp_path / "m.json"
    res = _run("eval", gt, est, "--json", out)
    assert res.exit_code == 0, res.output
    for figure in ("0.699729", "0.253330", "3283", "7.790289", "1.303450", "0.028120",
                   "0.114974", "4541"):
        assert figure in res.stdout
    doc = json.loads(out.read_text())
    m = doc["metrics"]
    assert doc["format"] == "kitti" and m["frames"] == 4541 and m["kitti_segments"] == 3283
    assert m["kitti_t_err_pct"] == pytest.approx(0.699729, abs=1e-5)
    assert m["ate_rmse_m"] == pytest.approx(7.790289, abs=1e-6)


def test_eval_tum_associates_by_timestamp(ref, tmp_path):
    gt_k, est_k, times = ref
    t = np.loadtxt(times)[:600]
    G, E = read_kitti(gt_k)[:600], read_kitti(est_k)[:600]
    write_tum(tmp_path / "gt.tum", t, G)
    # estimate: every second frame, stamps jittered by 2 ms
    write_tum(tmp_path / "est.tum", t[::2] + 0.002, E[::2])
    out = tmp_path / "m.json"
    res = _run("eval", tmp_path / "gt.tum", tmp_path / "est.tum", "--format", "tum",
               "--json", out)
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["associated_pairs"] == 300 and doc["metrics"]["frames"] == 300
    pe, pg = E[::2, :3, 3], G[::2, :3, 3]
    ate = np.sqrt(np.mean(np.sum((pe - pg) ** 2, axis=1)))
    assert doc["metrics"]["ate_rmse_m"] == pytest.approx(ate, rel=1e-6)
    assert "associated pairs" in res.stdout


def _assert_one_line_error(res, name):
    assert res.exit_code != 0
    assert res.exception is None or isinstance(res.exception, SystemExit)
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("emse3: error:") and name in lines[0]
    assert "Traceback" not in res.output


def test_missing_file(ref, tmp_path):
    gt, _, _ = ref
    _assert_one_line_error(_run("eval", gt, tmp_path / "missing_est.txt"), "missing_est.txt")


def test_malformed_file(ref, tmp_path):
    gt, _, _ = ref
    bad = tmp_path / "broken.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 zero 0 0 0 1 0\n")
    res = _run("eval", gt, bad)
    _assert_one_line_error(res, "broken.txt")
    assert "line 2" in res.output


def test_eval_and_run_gt_share_one_quaternion_rule(tmp_path):
    """One TUM reader: a quaternion of norm 2 (eval normalised it, ``run --gt`` refused it) is
    refused by both with the file, the line and the fix; one within 1e-2 of unit reads in both."""
    from emse3_cli.io.open import open_sequence
    from layouts import generic
    clip = generic(tmp_path, 3).path                    # frames at 0, 0.1, 0.2 s
    good = "".join(f"{0.1 * k:.1f} {k} 0 0 0 0 0 1.004\n" for k in range(3))
    bad = good.replace("2 0 0 0 0 0 1.004", "2 0 0 0 0 0 2")
    for name, text in (("good.tum", good), ("bad.tum", bad)):
        (tmp_path / name).write_text(text)
    res = _run("eval", tmp_path / "good.tum", tmp_path / "good.tum", "--format", "tum")
    assert res.exit_code == 0, res.output
    assert open_sequence(clip, gt_path=tmp_path / "good.tum").gt_poses[2, 0, 3] == 2.0
    for args in (("eval", tmp_path / "bad.tum", tmp_path / "good.tum", "--format", "tum"),
                 ("eval", tmp_path / "good.tum", tmp_path / "bad.tum", "--format", "tum"),
                 ("run", clip, "--gt", tmp_path / "bad.tum", "--out", tmp_path / "o")):
        res = _run(*args)
        _assert_one_line_error(res, "bad.tum, line 3")
        assert "norm 2, not 1" in res.output and "unit quaternions" in res.output
    assert not (tmp_path / "o").exists()


def test_wrong_format_and_length_mismatch(ref, tmp_path):
    gt, est, _ = ref
    _assert_one_line_error(_run("eval", gt, est, "--format", "tum"), "KITTI_00_gt.txt")
    short = tmp_path / "short.txt"
    short.write_text("".join(gt.read_text().splitlines(keepends=True)[:10]))
    res = _run("eval", gt, short)
    _assert_one_line_error(res, "short.txt")
    assert "4541" in res.output and "10" in res.output
    res = _run("eval", gt, est, "--format", "csv")
    assert res.exit_code != 0 and "Traceback" not in res.output


def test_help_texts():
    res = _run("eval", "--help")
    assert res.exit_code == 0
    assert "Compare the estimated trajectory" in res.output
    from emse3_cli.commands.eval import eval_cmd
    assert eval_cmd.help
    for p in eval_cmd.params:
        if p.param_type_name == "option":
            assert p.help, f"option {p.name} has no help text"
    assert "eval" in _run("--help").output


def test_eval_plots_draws_the_devkit_figures(shared_data, tmp_path):
    ref = shared_data / "reference_trajectories"
    out = tmp_path / "plots"
    args = ["eval", str(ref / "KITTI_00_gt.txt"), str(ref / "KITTI_00_ORB.txt"), "--plots",
            str(out)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    for name in ("errors_vs_length.png", "errors_vs_speed.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = CliRunner().invoke(main, args)            # an earlier result: refused, one line
    assert r.exit_code == 2 and "--overwrite" in r.output
    assert CliRunner().invoke(main, args + ["--overwrite"]).exit_code == 0
