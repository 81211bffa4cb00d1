"""`emse3 run --chunks K`: the ranges, and a chunked run on a LocalCluster against independent
truths: chunk 0 is the sequential run's first frames byte for byte, every later chunk is a
plain `emse3 run` of its own frame range mapped by the seam pose, and the stitched covariances
are the chain of every motion covariance from frame 0."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from conftest import truncated_copy
from emse3_cli.jobs.chunked import chunk_ranges
from emse3_cli.cli import main
from emse3_cli.io.trajectory import read_kitti
from emse3_cli.trajectory import chain_covariances

K = 3


@given(st.integers(2, 3000), st.integers(1, 50))
def test_chunk_ranges_cover_and_overlap_by_one_frame(n, k):
    r = chunk_ranges(n, k)
    assert len(r) == min(k, n - 1)
    assert r[0][0] == 0 and r[-1][1] == n - 1
    assert all(a < b for a, b in r)
    assert all(r[i][1] == r[i + 1][0] for i in range(len(r) - 1))    # one shared frame
    sizes = [b - a for a, b in r]
    assert max(sizes) - min(sizes) <= 1                                # motions split evenly


def test_chunk_ranges_refuse_nonsense():
    with pytest.raises(ValueError):
        chunk_ranges(1, 2)
    with pytest.raises(ValueError):
        chunk_ranges(10, 0)


@pytest.fixture(scope="module")
def chunked(demo_clip12, tmp_path_factory):
    base = tmp_path_factory.mktemp("chunks")
    out = base / "chunked"
    r = CliRunner().invoke(main, ["run", str(demo_clip12), "--out", str(out), "--fast",
                                  "--chunks", str(K), "--workers", "2"])
    assert r.exit_code == 0, r.output
    plain = base / "plain"
    r = CliRunner().invoke(main, ["run", str(demo_clip12), "--out", str(plain), "--fast"])
    assert r.exit_code == 0, r.output
    return out, plain, base


def test_chunk_zero_is_the_sequential_run(chunked):
    out, plain, _ = chunked
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "complete" and rep["frames"] == 12
    ch = rep["chunks"]
    assert ch["k"] == K and ch["ranges"] == [list(r) for r in chunk_ranges(12, K)]
    assert ch["seams"] == [a for a, _ in chunk_ranges(12, K)[1:]]
    b1 = ch["ranges"][0][1]
    a = (out / "poses.txt").read_text().splitlines()
    b = (plain / "poses.txt").read_text().splitlines()
    assert len(a) == len(b) == 12
    assert a[:b1 + 1] == b[:b1 + 1]
    assert a[b1 + 1:] != b[b1 + 1:]      # the seams change what follows (no prior, new offset)


def test_later_chunks_are_runs_of_their_own_range(chunked, demo_clip12):
    out, _, base = chunked
    P = read_kitti(out / "poses.txt")
    for i, (a, b) in enumerate(chunk_ranges(12, K)[1:], start=1):
        seg = truncated_copy(demo_clip12, base / f"range{i}", b - a + 1, first=a)
        o = base / f"range{i}_run"
        r = CliRunner().invoke(main, ["run", str(seg), "--out", str(o), "--fast"])
        assert r.exit_code == 0, r.output
        Q = read_kitti(o / "poses.txt")
        np.testing.assert_allclose(P[a:b + 1], P[a] @ Q, atol=2e-8)


def test_stitched_covariances_chain_every_motion(chunked):
    out, _, _ = chunked
    c = np.load(out / "covariances.npz")
    P = read_kitti(out / "poses.txt")
    motions = np.linalg.inv(P[:-1]) @ P[1:]
    M = np.concatenate([np.eye(4)[None], motions])
    tr = chain_covariances(M, c["motion_covs"])
    scale = np.abs(c["pose_covs"]).max()
    assert scale > 0
    np.testing.assert_allclose(c["pose_covs"], tr.pose_covs, atol=1e-6 * scale)
    frames = (out / "frames.csv").read_text().splitlines()[1:]
    assert [int(f.split(",")[0]) for f in frames] == list(range(12))


def test_workers_without_chunks_is_a_usage_error(demo_clip12, tmp_path):
    r = CliRunner().invoke(main, ["run", str(demo_clip12), "--out", str(tmp_path / "o"),
                                  "--workers", "2"])
    assert r.exit_code == 2 and "--chunks" in r.output
