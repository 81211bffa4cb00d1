"""Shared test fixtures. Real data is read from ../shared/data beside the checkout (never copied)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
#: the shipped emse3 calibration of KITTI odometry 04-12 (sequence 06), for generic-layout clips
KITTI_04_12_CALIB_YAML = (REPO / "configs" / "calib_kitti_04-12.yaml").read_text()


#: set by .ci/run: there an absent ../shared/data fails the suite instead of skipping
REQUIRE_SHARED = os.environ.get("EMSE3_REQUIRE_SHARED", "") not in ("", "0")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ../shared/data. Absent: the test skips (fails under EMSE3_REQUIRE_SHARED=1, as
    in CI, which lays a copy of shared/ beside the clone)."""
    if not SHARED_DATA.is_dir():
        msg = f"{SHARED_DATA} absent: this test reads the real data in ../shared/data"
        if REQUIRE_SHARED:
            pytest.fail(msg + " (EMSE3_REQUIRE_SHARED is set)")
        pytest.skip(msg)
    return SHARED_DATA


# Property tests draw their examples from a fixed seed, so a CI run is reproducible; run with
# HYPOTHESIS_PROFILE=explore to search new examples.
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(__import__("os").environ.get("HYPOTHESIS_PROFILE", "ci"))


def render_demo_clip(tmp_path_factory, frames: int) -> Path:
    """The first ``frames`` frames of the built-in demo loop, rendered as the folder `emse3 run`
    reads (with its exact ground truth)."""
    from dataclasses import replace

    from emse3_cli.render import preset, render_sequence
    out = tmp_path_factory.mktemp("demo_clip") / "clip"
    render_sequence(replace(preset("demo"), frames=frames), out, workers=2)
    return out


#: frames of the clip the bag, video and API tests share
SHARED_CLIP_FRAMES = 8


@pytest.fixture(scope="session")
def clip8(tmp_path_factory) -> Path:
    """The first 8 frames of the demo loop, rendered once per test session."""
    return render_demo_clip(tmp_path_factory, SHARED_CLIP_FRAMES)


@pytest.fixture(scope="session")
def clip8_run(clip8, tmp_path_factory) -> Path:
    """``emse3 run`` of :func:`clip8` (the folder every other input of those frames must match)."""
    from click.testing import CliRunner

    from emse3_cli.cli import main
    out = tmp_path_factory.mktemp("clip8_run") / "run"
    r = CliRunner().invoke(main, ["run", str(clip8), "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


def assert_one_line_error(result, *words) -> str:
    """A CliRunner result that is one ``emse3: error:`` line holding every word, exit 2, no
    traceback; returns the line."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [ln for ln in result.output.splitlines() if ln.startswith("emse3: error:")]
    assert len(lines) == 1, result.output
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def render_moving_clip(tmp_path_factory, frames: int = 8) -> Path:
    """``frames`` frames of the built-in demo world driven off at once (no standing start, 5 Hz,
    5 m/s^2): 0.1 m to 1.4 m between frames, as KITTI's first frames move, with exact ground
    truth, as the folder `emse3 run` reads."""
    from dataclasses import replace

    from emse3_cli.render import preset, render_sequence
    cfg = preset("demo")
    cfg = replace(cfg, frames=frames, drive=replace(cfg.drive, rate_hz=5.0, start_standing_s=0.0,
                                                    accel_mps2=5.0))
    out = tmp_path_factory.mktemp("moving_clip") / "clip"
    render_sequence(cfg, out, workers=2)
    return out


@pytest.fixture(scope="session")
def moving_clip(tmp_path_factory) -> Path:
    """:func:`render_moving_clip`'s 8 frames, rendered once per session for the pipeline and
    matcher tests (the built-in world in place of KITTI where the claim is not about KITTI)."""
    return render_moving_clip(tmp_path_factory)


@pytest.fixture(scope="session")
def demo_clip12(tmp_path_factory) -> Path:
    """The first 12 frames of the demo loop, rendered once for the batch and chunk tests."""
    return render_demo_clip(tmp_path_factory, 12)


_BIN = Path(__import__("sys").executable).parent


def _wait_for(path: Path, timeout: float = 60.0) -> None:
    t0 = time.time()
    while not path.is_file() or not path.read_text().strip():
        if time.time() - t0 > timeout:
            raise TimeoutError(f"{path} not written in {timeout} s")
        time.sleep(0.2)


@pytest.fixture
def external_cluster(tmp_path):
    """`dask scheduler` and `dask worker` (2 worker processes, one thread each) started as
    separate processes on 127.0.0.1; yields the scheduler's address."""
    sfile = tmp_path / "scheduler.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen([str(_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
                               "0", "--no-dashboard", "--dashboard-address", "127.0.0.1:0",
                               "--scheduler-file", str(sfile)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                              cwd=tmp_path)]
    try:
        _wait_for(sfile)
        addr = json.loads(sfile.read_text())["address"]
        assert addr.startswith("tcp://127.0.0.1:")
        procs.append(subprocess.Popen([str(_BIN / "dask"), "worker", addr, "--nworkers", "2",
                                       "--nthreads", "1", "--no-dashboard", "--host",
                                       "127.0.0.1"], stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL, env=env, cwd=tmp_path))
        yield addr
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def truncated_copy(src: Path, dst: Path, n: int, first: int = 0) -> Path:
    """Frames ``first`` .. ``first + n - 1`` of a rendered clip (images symlinked, ground truth cut)."""
    for cam in ("left", "right"):
        (dst / cam).mkdir(parents=True)
        for p in sorted((src / cam).iterdir())[first:first + n]:
            (dst / cam / p.name).symlink_to(p)
    shutil.copy(src / "calib.yaml", dst / "calib.yaml")
    lines = (src / "groundtruth_kitti.txt").read_text().splitlines(True)[first:first + n]
    (dst / "groundtruth_kitti.txt").write_text("".join(lines))
    return dst
