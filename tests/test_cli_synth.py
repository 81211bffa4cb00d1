"""``emse3 synth``: the result folder and its columns on a tiny run, --timing, and bad input."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from emse3_cli import synth as S
from emse3_cli.cli import main
from emse3_cli.select import DEFAULT_SELECTOR, SYNTH_SELECTORS

TINY = ["--trials", "2", "--ratios", "0,0.3", "--hypotheses", "50", "--landmarks", "60",
        "--workers", "1"]

TRIAL_REQUIRED = {"selector", "outlier_ratio", "trial", "trans_err_pct", "rot_err_pct", "nees",
                  "time_ms", "n_landmarks", "n_hypotheses"}
SUMMARY_REQUIRED = {"selector", "outlier_ratio", "trans_err_mean_pct", "rot_err_mean_pct",
                    "trans_err_median_pct", "rot_err_median_pct", "failure_rate", "nees_mean",
                    "nees_frac_below_95", "time_ms_median"}


def _csv(path: Path) -> list[dict]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _invoke(*args):
    return CliRunner().invoke(main, ["synth", *args])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "out"
    res = _invoke("--out", str(out), *TINY)
    assert res.exit_code == 0, res.output
    return out, res


def test_tiny_run_writes_a_self_describing_folder(tiny_run):
    out, res = tiny_run
    for f in ("trials.csv", "summary.csv", "config_resolved.yaml", "README.md",
              "fig2_errors.png", "failure_rate.png", "nees.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert not (out / "timing.csv").exists()
    names = list(SYNTH_SELECTORS)
    trials = _csv(out / "trials.csv")
    assert TRIAL_REQUIRED <= set(trials[0])
    assert len(trials) == len(names) * 2 * 2
    assert {r["selector"] for r in trials} == set(names)
    assert {float(r["outlier_ratio"]) for r in trials} == {0.0, 0.3}
    assert all(int(r["n_landmarks"]) == 60 for r in trials)
    summary = _csv(out / "summary.csv")
    assert SUMMARY_REQUIRED <= set(summary[0])
    assert len(summary) == len(names) * 2
    for r in summary:
        assert 0.0 <= float(r["failure_rate"]) <= 1.0
        assert 0.0 <= float(r["nees_frac_below_95"]) <= 1.0
    cfg = yaml.safe_load((out / "config_resolved.yaml").read_text())
    assert cfg["default_selector"] == DEFAULT_SELECTOR
    assert cfg["trials"] == 2 and cfg["ratios"] == [0.0, 0.3] and cfg["hypotheses"] == 50
    assert cfg["selectors"] == names
    # the summary table is printed on stdout, naming the default selector
    assert DEFAULT_SELECTOR in res.stdout and "oracle" in res.stdout


def test_resolved_config_reproduces_the_run(tiny_run, tmp_path):
    out, _ = tiny_run
    res = _invoke("--out", str(tmp_path / "again"), "--config", str(out / "config_resolved.yaml"),
                  "--selectors", "oracle,pnp-magsac")
    assert res.exit_code == 0, res.output
    first = {(r["selector"], r["outlier_ratio"], r["trial"]): r["trans_err_pct"]
             for r in _csv(out / "trials.csv")}
    for r in _csv(tmp_path / "again" / "trials.csv"):
        assert first[(r["selector"], r["outlier_ratio"], r["trial"])] == r["trans_err_pct"]


def test_timing_adds_the_fig3_pair(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("timing:\n  hypotheses: [20, 40]\n  landmarks: [30, 60]\n  trials: 1\n")
    out = tmp_path / "t"
    res = _invoke("--out", str(out), "--config", str(cfg), "--trials", "1", "--ratios", "0.2",
                  "--landmarks", "30", "--hypotheses", "20", "--selectors", "oracle",
                  "--workers", "1", "--timing")
    assert res.exit_code == 0, res.output
    rows = _csv(out / "timing.csv")
    assert {"sweep", "selector", "n_hypotheses", "n_landmarks", "select_ms"} <= set(rows[0])
    assert {r["sweep"] for r in rows} == {"hypotheses", "landmarks"}
    assert {"em", "ransac", DEFAULT_SELECTOR} == {r["selector"] for r in rows}
    assert (out / "fig3_timing.png").stat().st_size > 0


@pytest.mark.parametrize("args,flag", [
    (["--ratios", "0,1.2"], "--ratios"),
    (["--ratios", "-0.1"], "--ratios"),
    (["--ratios", "a,b"], "--ratios"),
    (["--selectors", "em,nope"], "--selectors"),
    (["--trials", "0"], "--trials"),
    (["--hypotheses", "0"], "--hypotheses"),
    (["--landmarks", "3"], "--landmarks"),
    (["--workers", "-1"], "--workers"),
    (["--config", "/nonexistent/synth.yaml"], "/nonexistent/synth.yaml"),
])
def test_bad_flags_give_one_line_errors(tmp_path, args, flag):
    res = _invoke("--out", str(tmp_path / "o"), *args)
    assert res.exit_code != 0
    assert flag in res.output
    assert "Traceback" not in res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert not (tmp_path / "o" / "trials.csv").exists()


def test_bad_config_names_the_key(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("motion:\n  trans_max: [1, 0, 0]\n")
    res = _invoke("--out", str(tmp_path / "o"), "--config", str(cfg))
    assert res.exit_code != 0 and "trans_max" in res.output and "Traceback" not in res.output
    cfg.write_text("selectors: [em, bogus]\n")
    res = _invoke("--out", str(tmp_path / "o"), "--config", str(cfg))
    assert res.exit_code != 0 and "bogus" in res.output


def test_missing_out_and_help():
    res = _invoke()
    assert res.exit_code != 0 and "--out" in res.output
    res = _invoke("--help")
    assert res.exit_code == 0
    for flag in ("--ratios", "--trials", "--hypotheses", "--landmarks", "--selectors",
                 "--workers", "--seed", "--config", "--out", "--timing"):
        assert flag in res.output
    assert "synth" in CliRunner().invoke(main, ["--help"]).output


def test_summary_is_the_same_in_process_on_a_local_cluster_and_on_remote_workers(
        tiny_run, external_cluster, tmp_path):
    """summary.csv equal for 1 worker (in-process), a LocalCluster of 2 and a scheduler reached
    by address with its own 2 workers (separate processes): every column but the times."""
    timed = {"time_ms_median", "time_ms_mean"}

    def summary(out):
        return [{k: v for k, v in r.items() if k not in timed} for r in _csv(out / "summary.csv")]

    base = summary(tiny_run[0])
    tiny_dask = [a for a in TINY if a not in ("--workers", "1")]
    local = tmp_path / "local"
    r = _invoke("--out", str(local), *tiny_dask, "--workers", "2")
    assert r.exit_code == 0, r.output
    assert "2 Dask workers" in r.output
    remote = tmp_path / "remote"
    r = _invoke("--out", str(remote), *tiny_dask, "--scheduler", external_cluster)
    assert r.exit_code == 0, r.output
    assert external_cluster in r.output
    assert summary(local) == base and summary(remote) == base
    trials = [{k: v for k, v in r.items() if k != "time_ms"} for r in _csv(remote / "trials.csv")]
    assert trials == [{k: v for k, v in r.items() if k != "time_ms"}
                      for r in _csv(tiny_run[0] / "trials.csv")]
    r = _invoke("--out", str(tmp_path / "x"), *tiny_dask, "--scheduler", external_cluster,
                "--workers", "2")
    assert r.exit_code == 2 and "drop --workers" in r.output
