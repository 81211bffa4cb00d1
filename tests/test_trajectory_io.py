"""KITTI and TUM trajectory files: round trips, evo reading what we write (and the reverse), and
one-line errors naming file and line for malformed input."""
from __future__ import annotations

import io

import numpy as np
import pytest
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from evo.tools import file_interface
from hypothesis import given, settings
from hypothesis import strategies as st

from emse3_cli.errors import UserError
from emse3_cli.geometry.quaternion import q_to_matrix, qnormalize
from emse3_cli.io.trajectory import read_kitti, read_tum, write_kitti, write_tum


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = q_to_matrix(qnormalize(rng.normal(size=(n, 4))))
    T[:, :3, 3] = rng.normal(0, 100, (n, 3))
    return T


@pytest.fixture
def poses() -> np.ndarray:
    return _random_poses(np.random.default_rng(0), 25)


# --- KITTI ------------------------------------------------------------------------------------
def test_kitti_round_trip_stringio(poses):
    buf = io.StringIO()
    write_kitti(buf, poses)
    text = buf.getvalue()
    first = text.splitlines()[0]
    assert not first.startswith("#") and len(first.split(" ")) == 12  # no header, single spaces
    assert len(text.splitlines()) == 25
    back = read_kitti(io.StringIO(text))
    assert back.shape == (25, 4, 4)
    assert np.allclose(back, poses, rtol=1e-9, atol=1e-12)


def test_kitti_round_trip_path_and_evo_reads_it(tmp_path, poses):
    p = tmp_path / "est.txt"
    write_kitti(p, poses[:, :3, :])  # (N, 3, 4) accepted too
    assert np.allclose(read_kitti(str(p)), poses, rtol=1e-9, atol=1e-12)
    evo_path = file_interface.read_kitti_poses_file(str(p))
    assert evo_path.num_poses == 25
    assert np.allclose(np.array(evo_path.poses_se3), poses, rtol=1e-9, atol=1e-12)


def test_we_read_evo_written_kitti(tmp_path, poses):
    p = tmp_path / "evo.txt"
    file_interface.write_kitti_poses_file(str(p), PosePath3D(poses_se3=list(poses)))
    assert np.allclose(read_kitti(p), poses, atol=1e-9)


def test_kitti_reads_the_reference_ground_truth(shared_data):
    gt = read_kitti(shared_data / "reference_trajectories" / "KITTI_00_gt.txt")
    assert gt.shape == (4541, 4, 4)
    assert np.allclose(gt[0], np.eye(4), atol=1e-6)
    assert np.all(gt[:, 3] == [0, 0, 0, 1])


# --- TUM --------------------------------------------------------------------------------------
def test_tum_round_trip_with_header(poses):
    t = 1403636579.763555555 + np.arange(25) * 0.05
    buf = io.StringIO()
    write_tum(buf, t, poses)
    text = buf.getvalue()
    head = [ln for ln in text.splitlines() if ln.startswith("#")]
    assert head and "tx ty tz qx qy qz qw" in head[0]
    assert any("T_world_cam" in ln for ln in head)
    body = [ln for ln in text.splitlines() if not ln.startswith("#")]
    q_w = np.array([float(ln.split()[7]) for ln in body])
    assert np.all(q_w >= 0)
    t_back, p_back = read_tum(io.StringIO(text))
    assert np.allclose(t_back, t, rtol=0, atol=2e-6)
    assert np.allclose(p_back, poses, rtol=1e-8, atol=1e-9)


def test_tum_no_header():
    buf = io.StringIO()
    write_tum(buf, [0.0], np.eye(4)[None], header=None)
    assert not buf.getvalue().startswith("#")


def test_evo_reads_our_tum(tmp_path, poses):
    t = 100.0 + np.arange(25) * 0.1
    p = tmp_path / "traj.tum"
    write_tum(p, t, poses, header="custom header\nsecond line")
    assert p.read_text().startswith("# custom header\n# second line\n")
    traj = file_interface.read_tum_trajectory_file(str(p))
    assert traj.num_poses == 25
    assert np.allclose(traj.timestamps, t, atol=1e-9)
    assert np.allclose(np.array(traj.poses_se3), poses, rtol=1e-8, atol=1e-9)


def test_we_read_evo_written_tum(tmp_path, poses):
    t = 5.0 + np.arange(25) * 0.1
    p = tmp_path / "evo.tum"
    file_interface.write_tum_trajectory_file(
        str(p), PoseTrajectory3D(poses_se3=list(poses), timestamps=t))
    t_back, p_back = read_tum(p)
    assert np.allclose(t_back, t) and np.allclose(p_back, poses, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.integers(min_value=1, max_value=40), st.integers(min_value=0, max_value=2**32 - 1))
def test_tum_round_trip_property(n, seed):
    T = _random_poses(np.random.default_rng(seed), n)
    buf = io.StringIO()
    write_tum(buf, np.arange(n) * 0.1, T)
    _, back = read_tum(io.StringIO(buf.getvalue()))
    assert np.allclose(back, T, rtol=1e-8, atol=1e-8)


def test_tum_normalises_quaternions_off_by_rounding_only():
    """One rule for ``eval`` and ground truth: a quaternion within QUATERNION_NORM_TOL of unit
    (printed digits, a hand-written 0.7071) is normalised; one further off (norm 2 was normalised
    by eval and refused by ``run --gt`` before) is refused, naming file, line and the fix."""
    from emse3_cli.io.trajectory import QUATERNION_NORM_TOL
    _, P = read_tum(io.StringIO("0 1 2 3 0 0 0 1.005\n1 0 0 0 0 0 0.7071 0.7071\n"))
    assert QUATERNION_NORM_TOL == 1e-2
    assert np.allclose(P[0, :3, :3], np.eye(3)) and np.allclose(P[0, :3, 3], [1, 2, 3])
    assert np.allclose(P[1, :3, :3] @ P[1, :3, :3].T, np.eye(3), atol=1e-12)
    for text in ("0 1 2 3 0 0 0 2\n", "0 0 0 0 0 0 0 1\n1 1 2 3 0 0 0 1.02\n"):
        with pytest.raises(UserError) as err:
            read_tum(io.StringIO(text))
        msg = str(err.value)
        assert f"<stream>, line {text.count(chr(10))}" in msg and "not 1" in msg, msg
        assert "unit quaternion" in msg and "\n" not in msg


# --- malformed input --------------------------------------------------------------------------
GOOD_KITTI = "1 0 0 0 0 1 0 0 0 0 1 0\n"


@pytest.mark.parametrize("reader, text, line, what", [
    (read_kitti, GOOD_KITTI + GOOD_KITTI + "1 0 0 0 0 1 0 0 0 0 1\n", 3, "expected 12"),
    (read_kitti, GOOD_KITTI + "1 0 0 0 0 1 0 x 0 0 1 0\n", 2, "not a number"),
    (read_kitti, GOOD_KITTI + "1 0 0 0 0 1 0 nan 0 0 1 0\n", 2, "NaN"),
    (read_tum, "# header\n0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n", 3, "expected 8"),
    (read_tum, "0 0 0 0 0 0 0 0\n", 1, "norm 0, not 1"),
    (read_tum, "# header\n0 0 0 0 0 0 0 1\n\n1 0 0 0 0 0 0 2\n", 4, "norm 2, not 1"),
])
def test_malformed_names_file_and_line(tmp_path, reader, text, line, what):
    p = tmp_path / "bad_traj.txt"
    p.write_text(text)
    with pytest.raises(UserError) as err:
        reader(p)
    msg = str(err.value)
    assert str(p) in msg and f"line {line}" in msg and what in msg
    assert "\n" not in msg


def test_missing_empty_and_directory(tmp_path):
    with pytest.raises(UserError, match="nope.txt: file not found"):
        read_kitti(tmp_path / "nope.txt")
    empty = tmp_path / "empty.txt"
    empty.write_text("# only a comment\n\n")
    with pytest.raises(UserError, match="empty.txt: no poses"):
        read_tum(empty)
    with pytest.raises(UserError, match="directory"):
        read_kitti(tmp_path)


def test_stream_errors_name_the_stream():
    with pytest.raises(UserError, match="<stream>, line 1"):
        read_kitti(io.StringIO("1 2 3\n"))


def test_writer_shape_checks():
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        write_kitti(io.StringIO(), np.eye(4))
    with pytest.raises(ValueError, match="2 timestamps for 1 poses"):
        write_tum(io.StringIO(), [0.0, 1.0], np.eye(4)[None])
