"""The Python API (`import emse3_cli as emse3`): the README's example runs as written, and the
API's run is `emse3 run`'s (same poses and covariances)."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def readme_example() -> str:
    section = README.split("## Python API", 1)[1]
    return section.split("```python", 1)[1].split("```", 1)[0]


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The README example, run in a fresh folder: its namespace and what it printed."""
    import os

    import emse3_cli.render  # noqa: F401  (as in a session that rendered before: no shadowing)
    where = tmp_path_factory.mktemp("api_example")
    cwd = os.getcwd()
    os.chdir(where)
    out = io.StringIO()
    ns: dict = {"__name__": "readme_example"}
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(readme_example(), "README.md (Python API)", "exec"), ns)
    finally:
        os.chdir(cwd)
    return where, ns, out.getvalue()


def test_the_api_names_are_not_shadowed_by_subpackages():
    """``import emse3_cli.render`` (the renderer) sets the package attribute ``render``: an API
    name must not be a submodule's name, or it stops being the function once that is imported."""
    import pkgutil

    import emse3_cli
    import emse3_cli.api
    subs = {m.name for m in pkgutil.iter_modules(emse3_cli.__path__)}
    assert not subs & set(emse3_cli._API)
    for name in emse3_cli._API:
        assert getattr(emse3_cli, name) is getattr(emse3_cli.api, name)


def test_the_readme_example_runs_and_prints_what_it_says(example):
    where, ns, printed = example
    lines = printed.splitlines()
    assert lines[0] == "(10, 4, 4) (9, 6, 6)"
    m = re.fullmatch(r"RPE (\d+\.\d\d) mm, median sigma_z (\d+\.\d\d) mm", lines[1])
    assert m, lines[1]
    rpe, sigma = float(m.group(1)), float(m.group(2))
    assert 0 < rpe < 10 and 0 < sigma < 10         # a mm-level estimate of a 10 Hz clip
    assert (where / "street_top.png").stat().st_size > 10_000
    res = ns["result"]
    assert res.pose_covariances.shape == (10, 6, 6) and res.timestamps.shape == (10,)
    assert np.all(np.isfinite(res.poses)) and np.allclose(res.poses[0], np.eye(4))
    assert res.report()["gt"]["rpe_trans_rmse_m"] == ns["errors"]["rpe_trans_rmse_m"]


def test_api_run_equals_emse3_run(example, tmp_path):
    from emse3_cli.cli import main
    from emse3_cli.io.trajectory import read_kitti
    where, ns, _ = example
    out = tmp_path / "cli"
    r = CliRunner().invoke(main, ["run", str(where / "street"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    res = ns["result"]
    assert np.abs(read_kitti(out / "poses.txt") - res.poses).max() < 1e-8   # text precision
    cov = np.load(out / "covariances.npz")
    assert np.array_equal(cov["motion_covs"][1:], res.motion_covariances)
    assert np.array_equal(cov["pose_covs"], res.pose_covariances)


def test_run_folder_writes_what_emse3_run_writes(example, tmp_path):
    """A result folder from Python, no click: the same bytes as the command's folder."""
    import emse3_cli as emse3
    from emse3_cli.cli import main
    from emse3_cli.errors import UserError
    where, _, _ = example
    r = CliRunner().invoke(main, ["run", str(where / "street"), "--fast", "--out",
                                  str(tmp_path / "cli")])
    assert r.exit_code == 0, r.output
    rep = emse3.run_folder(where / "street", tmp_path / "api", fast=True)
    assert rep["status"] == "complete" and rep["frames"] == 10
    for name in ("poses.txt", "trajectory_tum.txt", "covariances.npz"):
        assert (tmp_path / "api" / name).read_bytes() == (tmp_path / "cli" / name).read_bytes()
    with pytest.raises(UserError, match="--overwrite"):      # the same output rules as the command
        emse3.run_folder(where / "street", tmp_path / "api", fast=True)


def test_configs_selectors_and_bags_through_the_api(example, tmp_path):
    import emse3_cli as emse3
    from emse3_cli.errors import UserError
    from emse3_cli.pipeline.config import RunConfig
    where, ns, _ = example
    cfg = emse3.load_config({"hypotheses": 100}, selector="ransac")
    assert cfg.hypotheses == 100 and cfg.selector == "ransac"
    assert emse3.load_config(RunConfig(seed=3)).seed == 3
    with pytest.raises(UserError, match="hypotheses"):
        emse3.load_config({"hypotheses": "many"})
    with pytest.raises(UserError, match="--selector"):
        emse3.load_config(None, selector="nope")
    # a bag of the same frames, opened by path with the API's keywords
    import yaml
    from bagtools import camera_infos, write_bag
    seq = ns["seq"]
    cal = yaml.safe_load((where / "street" / "calib.yaml").read_text())
    n = 4
    ts = [10**18 + k * 10**8 for k in range(n)]
    bag = write_bag(tmp_path / "s.bag", list(seq.left[:n]), list(seq.right[:n]), ts,
                    infos=camera_infos(cal), size=(640, 480), left_topic="/l/image",
                    right_topic="/r/image")
    r_bag = emse3.run(bag, left_topic="/l/image", right_topic="/r/image", selector="em")
    from emse3_cli.pipeline import run_sequence

    class First:                  # the folder's first n frames
        calib, timestamps = seq.calib, seq.timestamps[:n]
        def __len__(self):
            return n
        def load(self, i):
            return seq.load(i)
    ref = run_sequence(First(), emse3.load_config(None, selector="em"))
    assert np.array_equal(r_bag.poses, ref.poses)
    ev = r_bag.evaluate(seq.gt_poses[:n])
    assert ev["frames"] == n and emse3.evaluate(seq.gt_poses[:n], r_bag.poses) == ev
    with pytest.raises(ValueError, match="no ground truth"):
        r_bag.evaluate()
    ax = emse3.plot(r_bag, ns["result"], labels=["bag", "folder"])
    assert [t.get_text() for t in ax.get_legend().get_texts()][:2] == ["bag", "folder"]
