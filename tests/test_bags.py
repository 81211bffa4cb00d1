"""ROS 1 and ROS 2 bags as input, against the folder they were written from.

The bags are written here by rosbags' own writers (ROS 1 ``rosbag1.Writer``, ROS 2
``rosbag2.Writer`` with sqlite3 and mcap storage, typestore serialisation) from a rendered clip
(exact ground truth) or from the shared EuRoC frames (raw, unrectified). The truth a bag is held
to is the folder reader's: the same images byte for byte (lossless encodings), the same
calibration, the same poses from ``emse3 run``; JPEG's difference is measured and bounded.
"""
from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from bagtools import camera_infos, write_bag
from conftest import SHARED_CLIP_FRAMES, assert_one_line_error
from emse3_cli.cli import main
from emse3_cli.io.bags.frames import pair_stamps
from emse3_cli.io.open import open_sequence

N = SHARED_CLIP_FRAMES
T0 = 1_600_000_000_000_000_000          # ns, an epoch-like start (float64 s keeps 0.2 us)


def stamps(n=N, rate=10.0):
    return [T0 + int(round(k * 1e9 / rate)) for k in range(n)]


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def clip(clip8) -> Path:
    return clip8


@pytest.fixture(scope="module")
def folder(clip):
    return open_sequence(clip)


@pytest.fixture(scope="module")
def infos(clip):
    return camera_infos(yaml.safe_load((clip / "calib.yaml").read_text()))


@pytest.fixture(scope="module")
def folder_run(clip8_run) -> Path:
    return clip8_run


@pytest.fixture(scope="module")
def bagdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bags")


def make_bag(bagdir, folder, infos, name, writer="ros1", **kw) -> Path:
    out = bagdir / (name + (".bag" if writer == "ros1" else ""))
    if not out.exists():
        kw.setdefault("gt", (stamps(len(folder)), folder.gt_poses))
        write_bag(out, list(folder.left), list(folder.right), kw.pop("stamps", stamps(len(folder))),
                  writer=writer, infos=infos, size=(640, 480), **kw)
    return out


# ---------------------------------------------------------------------------------------------
# Same images, same calibration, same poses
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("writer", ["ros1", "sqlite3", "mcap"])
@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "rgb8", "mono16", "png"])
def test_lossless_bags_give_the_folder_images_calibration_and_ground_truth(
        bagdir, folder, infos, writer, encoding):
    bag = make_bag(bagdir, folder, infos, f"{writer}_{encoding}", writer, encoding=encoding)
    with open_sequence(bag, gt_topic="/gt") as seq:
        assert seq.layout == ("rosbag1" if writer == "ros1" else "rosbag2")
        assert len(seq) == len(folder) and seq.calib == folder.calib and seq.rectifier is None
        assert seq.source_options["left_topic"] == "/stereo/left/image_raw"
        for k in range(len(seq)):
            for a, b in zip(seq.load(k), folder.load(k)):
                assert a.dtype == np.uint8 and np.array_equal(a, b), (k, writer, encoding)
        assert np.allclose(seq.timestamps - seq.timestamps[0],
                           folder.timestamps - folder.timestamps[0], atol=1e-6)
        assert np.abs(seq.gt_poses - folder.gt_poses).max() < 1e-9
        assert seq.notes == ()


def test_ros2_storage_files_open_on_their_own(bagdir, folder, infos):
    for writer, ext in (("sqlite3", ".db3"), ("mcap", ".mcap")):
        bag = make_bag(bagdir, folder, infos, f"{writer}_mono8", writer)
        (storage,) = bag.glob(f"*{ext}")
        seq = open_sequence(storage)
        assert len(seq) == len(folder)
        assert np.array_equal(seq.load(N - 1)[1], folder.load(N - 1)[1])


def test_run_on_a_bag_gives_the_poses_of_the_folder(bagdir, folder, infos, folder_run, tmp_path):
    for writer, enc in (("ros1", "mono8"), ("mcap", "png")):
        bag = make_bag(bagdir, folder, infos, f"{writer}_{enc}", writer, encoding=enc)
        out = tmp_path / writer
        r = invoke("run", bag, "--gt-topic", "/gt", "--out", out)
        assert r.exit_code == 0, r.output
        assert (out / "poses.txt").read_bytes() == (folder_run / "poses.txt").read_bytes()
        a, b = np.load(out / "covariances.npz"), np.load(folder_run / "covariances.npz")
        assert np.array_equal(a["pose_covs"], b["pose_covs"])
        rep = json.loads((out / "report.json").read_text())
        ref = json.loads((folder_run / "report.json").read_text())
        assert rep["sequence"]["layout"] == ("rosbag1" if writer == "ros1" else "rosbag2")
        assert abs(rep["gt"]["end_point_error_m"] - ref["gt"]["end_point_error_m"]) < 1e-9
        assert "camera_info" in r.output and "rectified images" in r.output


def test_jpeg_bag_differs_from_the_folder_by_a_measured_amount(bagdir, folder, infos,
                                                               folder_run, tmp_path):
    """JPEG (quality 95) changes the images, so the poses move a little: measured here (the
    figure README.md quotes) and bounded."""
    from emse3_cli.io.trajectory import read_kitti
    bag = make_bag(bagdir, folder, infos, "sqlite3_jpeg", "sqlite3", encoding="jpeg",
                   left_topic="/stereo/left/image_raw/compressed",
                   right_topic="/stereo/right/image_raw/compressed")
    seq = open_sequence(bag)
    assert seq.source_options["left_topic"] == "/stereo/left/image_raw/compressed"
    assert "/stereo/left/camera_info" in seq.calib_source
    diff = np.abs(seq.load(3)[0].astype(int) - folder.load(3)[0].astype(int))
    assert 0 < diff.mean() < 3
    out = tmp_path / "jpeg"
    r = invoke("run", bag, "--out", out)
    assert r.exit_code == 0, r.output
    P, Q = read_kitti(out / "poses.txt"), read_kitti(folder_run / "poses.txt")
    dt = np.linalg.norm(P[:, :3, 3] - Q[:, :3, 3], axis=1).max()
    path = np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1).sum()
    print(f"JPEG q95 bag vs PNG folder: image |diff| mean {diff.mean():.2f} grey levels, "
          f"largest position difference {dt * 1e3:.2f} mm over {path:.3f} m")
    assert 0 < dt < 0.02 * max(path, 0.1)


def test_unrectified_pair_is_rectified_from_camera_info_as_from_the_calibration_file(
        tmp_path, folder, folder_run):
    """Raw (distorted, rotated) cameras made from the rendered frames: the folder with the
    unrectified calib.yaml and a bag with the CameraInfo a ROS stereo calibration would hold
    (K, D, R, P) give the same rectified images and the same poses."""
    from emse3_cli.geometry.quaternion import qexp, q_to_matrix
    from emse3_cli.io.calibration import read_calibration
    Krend = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    Kraw = np.array([[480.0, 0, 324.0], [0, 482.0, 236.0], [0, 0, 1]])
    D = np.array([-0.12, 0.03, 0.0004, -0.0003])
    rots = [q_to_matrix(qexp(np.array(v) / 2)) for v in ([0.0, 0.01, 0.004], [0.003, -0.008, 0])]
    h, w = 480, 640
    grid = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(float)
    maps = [cv2.undistortPoints(grid, Kraw, D, R=R, P=Krend).reshape(h, w, 2).astype(np.float32)
            for R in rots]
    raw = tmp_path / "raw"
    for side in ("left", "right"):
        (raw / side).mkdir(parents=True)
    lefts, rights = [], []
    for k in range(N):
        imgs = folder.load(k)
        for side, img, m, acc in zip(("left", "right"), imgs, maps, (lefts, rights)):
            r = cv2.remap(img, m[..., 0], m[..., 1], cv2.INTER_LINEAR)
            cv2.imwrite(str(raw / side / f"{k:06d}.png"), r)
            acc.append(r)
    T = np.eye(4)                     # p_raw_left = R_l^T (R_r p_raw_right + b e_x)
    T[:3, :3] = rots[0].T @ rots[1]
    T[:3, 3] = rots[0].T @ [0.4, 0, 0]
    cam = {"intrinsics": [480.0, 482.0, 324.0, 236.0], "distortion": D.tolist()}
    (raw / "calib.yaml").write_text(yaml.safe_dump(
        {"width": w, "height": h, "rate_hz": 10.0, "left": cam, "right": cam,
         "T_left_right": T.tolist()}))
    rect = read_calibration(raw / "calib.yaml").rectifier
    bag = tmp_path / "raw.bag"
    write_bag(bag, lefts, rights, stamps(), writer="ros1", infos=camera_infos(None, rect),
              size=(w, h))
    fseq, bseq = open_sequence(raw), open_sequence(bag)
    assert bseq.rectifier is not None and "raw images" in bseq.calib_source
    assert bseq.calib == fseq.calib
    for k in (0, N - 1):
        for a, b in zip(bseq.load(k), fseq.load(k)):
            assert np.array_equal(a, b)
    ra, rb = tmp_path / "ra", tmp_path / "rb"
    assert invoke("run", raw, "--out", ra).exit_code == 0
    r = invoke("run", bag, "--out", rb)
    assert r.exit_code == 0, r.output
    assert (ra / "poses.txt").read_bytes() == (rb / "poses.txt").read_bytes()


def test_euroc_raw_frames_through_a_bag_equal_the_euroc_folder(shared_data, tmp_path):
    """EuRoC's own raw frames with the CameraInfo of its sensor.yaml stereo calibration."""
    euroc = next(p for p in (shared_data / "euroc").iterdir() if p.is_dir())
    ref = open_sequence(euroc)
    n = 10
    ts = [int(f.stem) for f in ref.left[:n]]          # the nanosecond file names
    bag = tmp_path / "euroc"
    write_bag(bag, list(ref.left[:n]), list(ref.right[:n]), ts, writer="mcap",
              infos=camera_infos(None, ref.rectifier), size=ref.raw_size,
              left_topic="/cam0/image_raw", right_topic="/cam1/image_raw")
    seq = open_sequence(bag)
    assert seq.source_options["left_topic"] == "/cam0/image_raw"
    assert seq.calib == ref.calib and len(seq) == n
    assert np.array_equal(seq.timestamps, ref.timestamps[:n])
    for k in (0, 5, n - 1):
        for a, b in zip(seq.load(k), ref.load(k)):
            assert np.array_equal(a, b)
    # EuRoC's own bags carry no CameraInfo: the shipped unrectified calibration instead
    bare = write_bag(tmp_path / "euroc_bare", list(ref.left[:n]), list(ref.right[:n]), ts,
                     writer="sqlite3", left_topic="/cam0/image_raw",
                     right_topic="/cam1/image_raw")
    calib = Path(__file__).resolve().parents[1] / "configs" / "calib_euroc.yaml"
    seq = open_sequence(bare, calib_path=calib)
    assert abs(seq.calib.f - ref.calib.f) < 1e-9 and abs(seq.calib.baseline - ref.calib.baseline) < 1e-12
    for a, b in zip(seq.load(n - 1), ref.load(n - 1)):
        assert np.array_equal(a, b)
    # the TUM ground truth as a file, associated by time as for the folder (the bag's pose is
    # taken as the left camera's; the body frame's needs T_BS, so compare in that frame)
    gt = next(g for g in euroc.iterdir() if g.name.startswith("groundtruth_"))
    seq = open_sequence(bag, gt_path=gt)
    T_BS = np.array(yaml.safe_load("\n".join(
        ln for ln in (euroc / "mav0" / "cam0" / "sensor.yaml").read_text().splitlines()
        if not ln.startswith("%YAML")))["T_BS"]["data"]).reshape(4, 4)
    T_cam_body = np.linalg.inv(T_BS)
    # folder: relative(T_W_B T_BS R1^T); bag: relative(T_W_B R1^T) -> conjugate by T_BS
    R = np.eye(4)
    R[:3, :3] = ref.rectifier.R1.T
    conj = np.linalg.inv(R) @ T_cam_body @ R
    expect = np.einsum("ij,njk,kl->nil", np.linalg.inv(conj), ref.gt_poses[:n], conj)
    assert np.abs(seq.gt_poses - expect).max() < 1e-9


# ---------------------------------------------------------------------------------------------
# Topics, pairing
# ---------------------------------------------------------------------------------------------

def test_left_and_right_are_told_by_camera_info_when_the_names_do_not(bagdir, folder, infos):
    bag = make_bag(bagdir, folder, infos, "unnamed", "mcap", gt=None,
                   left_topic="/b/image", right_topic="/a/image")
    seq = open_sequence(bag)
    assert seq.source_options["left_topic"] == "/b/image"
    assert np.array_equal(seq.load(2)[0], folder.load(2)[0])


def test_swapped_topics_are_told_by_camera_info(bagdir, folder, infos, tmp_path):
    bag = make_bag(bagdir, folder, infos, "ros1_mono8")
    assert_one_line_error(invoke("run", bag, "--left-topic", "/stereo/right/image_raw",
                                 "--right-topic", "/stereo/left/image_raw", "--out",
                                 tmp_path / "o"),
                          str(bag), "swap them", "--left-topic /stereo/left/image_raw")


def test_several_image_topics_are_listed_with_their_counts(bagdir, folder, infos, tmp_path):
    bag = tmp_path / "four.bag"
    extra = {}
    for t in ("/stereo/left/image_rect", "/stereo/right/image_rect"):
        def make(T, hdr, t=t):
            return T["sensor_msgs/msg/Image"](header=hdr, height=2, width=2, encoding="mono8",
                                              is_bigendian=0, step=2, data=np.zeros(4, np.uint8))
        extra[t] = ("sensor_msgs/msg/Image", make)
    write_bag(bag, list(folder.left), list(folder.right), stamps(), infos=infos,
              size=(640, 480), extra_topics=extra)
    r = invoke("run", bag, "--out", tmp_path / "o")
    line = assert_one_line_error(r, str(bag), "4 image topics", "--left-topic",
                                 f"/stereo/left/image_rect (Image, {N} messages)")
    assert "/stereo/right/image_raw" in line
    seq = open_sequence(bag, left_topic="/stereo/left/image_raw",
                        right_topic="/stereo/right/image_raw")
    assert len(seq) == N


def test_unpaired_frames_are_skipped_and_reported(tmp_path, folder, infos):
    left, right = list(folder.left), list(folder.right)
    right[3] = None                        # the right camera dropped frame 3
    ts = stamps()
    bag = write_bag(tmp_path / "drop.bag", left, right, ts, infos=infos, size=(640, 480),
                    right_stamp_shift_ns=2_000_000)      # 2 ms late: within 5 ms
    seq = open_sequence(bag)
    assert len(seq) == N - 1
    assert np.array_equal(seq.load(3)[0], folder.load(4)[0])
    assert np.array_equal(seq.load(3)[1], folder.load(4)[1])
    assert len(seq.notes) == 1 and "1 of 8 messages on /stereo/left/image_raw" in seq.notes[0]
    r = invoke("run", bag, "--stamp-tolerance", "0.001", "--out", tmp_path / "o")
    assert_one_line_error(r, str(bag), "within 1 ms", "--stamp-tolerance", "2.000 ms")


def test_pair_stamps_is_mutual_nearest_within_the_tolerance():
    L = np.array([0, 100, 200, 300, 400])
    R = np.array([1, 99, 150, 205, 260, 401])
    assert pair_stamps(L, R, 5).tolist() == [[0, 0], [1, 1], [2, 3], [4, 5]]
    assert pair_stamps(L, R, 0).tolist() == []
    assert pair_stamps(L[::-1], R, 5).tolist() == [[4, 0], [3, 1], [2, 3], [0, 5]]


# ---------------------------------------------------------------------------------------------
# Bad bags: one line naming the bag and the topic, exit 2, no traceback
# ---------------------------------------------------------------------------------------------

def test_a_bag_without_image_topics(tmp_path, folder):
    bag = write_bag(tmp_path / "gt_only.bag", [None] * N, [None] * N, stamps(),
                    gt=(stamps(), folder.gt_poses))
    assert_one_line_error(invoke("run", bag, "--out", tmp_path / "o"), str(bag),
                          "no image topic", "/gt (PoseStamped, 8 messages)")


def test_a_bag_with_one_camera_only(tmp_path, folder, infos):
    bag = write_bag(tmp_path / "mono.mcap.d", list(folder.left), [None] * N, stamps(),
                    writer="mcap")
    assert_one_line_error(invoke("run", bag, "--out", tmp_path / "o"), str(bag),
                          "one camera only", "/stereo/left/image_raw (8 messages)")


def test_mismatched_stamps(tmp_path, folder, infos):
    bag = write_bag(tmp_path / "late.bag", list(folder.left), list(folder.right), stamps(),
                    infos=infos, size=(640, 480), right_stamp_shift_ns=30_000_000)
    assert_one_line_error(invoke("run", bag, "--out", tmp_path / "o"), str(bag),
                          "0 of 8 left frames on /stereo/left/image_raw",
                          "/stereo/right/image_raw", "30.000 ms")


def test_an_unknown_encoding(tmp_path, folder, infos):
    bag = write_bag(tmp_path / "yuv", list(folder.left), list(folder.right), stamps(),
                    writer="sqlite3", encoding="yuv422", infos=infos, size=(640, 480))
    assert_one_line_error(invoke("run", bag, "--out", tmp_path / "o"), str(bag),
                          "/stereo/left/image_raw", "'yuv422'", "mono8")


def test_a_topic_of_another_type(tmp_path, bagdir, folder, infos):
    bag = make_bag(bagdir, folder, infos, "ros1_mono8")
    assert_one_line_error(invoke("run", bag, "--left-topic", "/gt", "--out", tmp_path / "o"),
                          str(bag), "--left-topic /gt", "geometry_msgs/PoseStamped",
                          "not an image")
    assert_one_line_error(invoke("run", bag, "--gt-topic", "/stereo/left/camera_info", "--out",
                                 tmp_path / "o"), str(bag), "sensor_msgs/CameraInfo",
                          "not a pose")


def test_no_camera_info_needs_calib(tmp_path, clip, folder):
    bag = write_bag(tmp_path / "noinfo.bag", list(folder.left), list(folder.right), stamps())
    assert_one_line_error(invoke("run", bag, "--out", tmp_path / "o"), str(bag),
                          "no CameraInfo", "--calib")
    seq = open_sequence(bag, calib_path=clip / "calib.yaml")
    assert seq.calib == folder.calib


@pytest.mark.parametrize("writer", ["ros1", "sqlite3", "mcap"])
def test_a_truncated_bag(tmp_path, bagdir, folder, infos, writer):
    src = make_bag(bagdir, folder, infos, f"{writer}_mono8", writer)
    data = src if writer == "ros1" else next(src.glob("*.db3" if writer == "sqlite3"
                                                      else "*.mcap"))
    raw = data.read_bytes()
    cut = tmp_path / data.name
    cut.write_bytes(raw[:len(raw) // 2])
    r = invoke("run", cut, "--out", tmp_path / "o")
    assert_one_line_error(r, str(cut))
    assert data.read_bytes() == raw          # the user's file is untouched


def test_bag_options_do_not_apply_to_a_folder(clip, tmp_path):
    assert_one_line_error(invoke("run", clip, "--left-topic", "/x", "--out", tmp_path / "o"),
                          "--left-topic", "does not apply to a folder")


# ---------------------------------------------------------------------------------------------
# compare and --resume on a bag
# ---------------------------------------------------------------------------------------------

def test_compare_on_a_bag(bagdir, folder, infos, folder_run, tmp_path):
    bag = make_bag(bagdir, folder, infos, "ros1_mono8")
    out = tmp_path / "cmp"
    r = invoke("compare", bag, "--selectors", "em-refine,ransac", "--out", out)
    assert r.exit_code == 0, r.output
    # with the shared offset the first selector is exactly its run alone
    assert (out / "em-refine" / "poses.txt").read_bytes() == \
        (folder_run / "poses.txt").read_bytes()


def test_an_interrupted_bag_run_resumes_to_the_same_poses(bagdir, folder, infos, folder_run,
                                                          tmp_path, monkeypatch):
    from emse3_cli.io import results
    bag = make_bag(bagdir, folder, infos, "sqlite3_mono8", "sqlite3")
    real = results.ResultWriter.frame
    sent = []

    def frame_then_signal(self, rec):
        real(self, rec)
        if rec.index == 3 and not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(results.ResultWriter, "frame", frame_then_signal)
    out = tmp_path / "run"
    r = invoke("run", bag, "--left-topic", "/stereo/left/image_raw", "--out", out)
    assert r.exit_code == 130, r.output
    monkeypatch.undo()
    r = invoke("run", "--resume", out)
    assert r.exit_code == 0, r.output
    assert (out / "poses.txt").read_bytes() == (folder_run / "poses.txt").read_bytes()


def test_resume_refuses_a_bag_that_changed(bagdir, folder, infos, tmp_path):
    from emse3_cli.jobs.resume import launch_record, reopen_sequence
    from emse3_cli.errors import UserError
    from emse3_cli.pipeline.config import RunConfig
    bag = tmp_path / "b.bag"
    write_bag(bag, list(folder.left), list(folder.right), stamps(), infos=infos, size=(640, 480))
    seq = open_sequence(bag)
    launch = launch_record("run", seq, str(bag), None, None, [RunConfig()])
    again, _ = reopen_sequence(launch, tmp_path)
    assert again.source_options == seq.source_options
    bag.unlink()                   # the same frames and calibration, other times
    write_bag(bag, list(folder.left), list(folder.right), stamps(rate=20.0), infos=infos,
              size=(640, 480))
    with pytest.raises(UserError, match="has changed"):
        reopen_sequence(launch, tmp_path)


def test_mono16_becomes_8_bit_as_opencv_reads_a_16_bit_png():
    from emse3_cli.io.frames import mono16_to_8
    a = np.random.default_rng(1).integers(0, 65536, (50, 60), dtype=np.uint16)
    ok, buf = cv2.imencode(".png", a)
    assert np.array_equal(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE), mono16_to_8(a))


@pytest.mark.parametrize("writer", ["ros1", "sqlite3", "mcap"])
def test_damaged_bags_open_or_fail_with_one_line(tmp_path, bagdir, folder, infos, writer):
    """Cut at many points and with bytes overwritten: every damaged copy opens and reads (the
    damage fell into pixel data) or is a UserError; nothing else escapes."""
    from emse3_cli.errors import UserError
    src = make_bag(bagdir, folder, infos, f"{writer}_mono8", writer)
    data = src if writer == "ros1" else next(src.glob("*.db3" if writer == "sqlite3"
                                                      else "*.mcap"))
    raw = data.read_bytes()
    rng = np.random.default_rng(7)
    damaged = [raw[:int(f * len(raw))] for f in (0.0, 0.01, 0.5, 0.999)]
    for _ in range(6):
        b = bytearray(raw)
        at = rng.integers(0, len(b), 16)
        for i in at:
            b[i] = rng.integers(0, 256)
        damaged.append(bytes(b))
    outcomes = []
    for k, blob in enumerate(damaged):
        p = tmp_path / f"d{k}{data.suffix}"
        p.write_bytes(blob)
        try:
            seq = open_sequence(p)
            for i in range(len(seq)):
                seq.load(i)
            outcomes.append("ok")
        except UserError as e:
            assert "\n" not in str(e) and str(p) in str(e), e
            outcomes.append("error")
    assert outcomes[:2] == ["error", "error"]       # empty and nearly empty files


@pytest.mark.parametrize("msgtype", ["nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped"])
def test_ground_truth_from_odometry_and_transform_topics(tmp_path, folder, infos, msgtype):
    from emse3_cli.geometry.quaternion import matrix_to_q
    ts = stamps()
    at = {ns: T for ns, T in zip(ts, folder.gt_poses)}

    def make(T, hdr):
        P = at[hdr.stamp.sec * 10**9 + hdr.stamp.nanosec]
        q = matrix_to_q(P[:3, :3])
        quat = T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])
        if msgtype.endswith("TransformStamped"):
            tr = T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=P[0, 3], y=P[1, 3], z=P[2, 3]),
                rotation=quat)
            return T[msgtype](header=hdr, child_frame_id="cam", transform=tr)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=P[0, 3], y=P[1, 3], z=P[2, 3]),
            orientation=quat)
        twist = T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0),
                                             angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=0))
        return T[msgtype](header=hdr, child_frame_id="cam",
                          pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose,
                                                                         covariance=np.zeros(36)),
                          twist=T["geometry_msgs/msg/TwistWithCovariance"](
                              twist=twist, covariance=np.zeros(36)))

    bag = write_bag(tmp_path / "odom", list(folder.left), list(folder.right), ts, writer="mcap",
                    infos=infos, size=(640, 480), extra_topics={"/odom": (msgtype, make)})
    seq = open_sequence(bag, gt_topic="/odom")
    assert np.abs(seq.gt_poses - folder.gt_poses).max() < 1e-9
    assert seq.gt_source.endswith(": /odom")


def test_frames_in_order_stream_from_one_reader(bagdir, folder, infos, monkeypatch):
    """Reading frame after frame continues one iterator (a seek only at the start and on a jump),
    so a bag is read once, not once a frame."""
    from emse3_cli.io.bags.frames import BagFrames
    seeks = []
    real = BagFrames._seek
    monkeypatch.setattr(BagFrames, "_seek", lambda self, i: (seeks.append(i), real(self, i)))
    seq = open_sequence(make_bag(bagdir, folder, infos, "mcap_mono8", "mcap"))
    for k in range(len(seq)):
        seq.load(k)
    assert seeks == [0]
    assert np.array_equal(seq.load(2)[0], folder.load(2)[0]) and seeks == [0, 2]
    assert np.array_equal(seq.load(3)[1], folder.load(3)[1]) and seeks == [0, 2]


def test_cameras_of_different_sizes_are_refused_at_opening(tmp_path, folder):
    half = [cv2.resize(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), (320, 240)) for f in folder.right]
    bag = write_bag(tmp_path / "sizes.bag", list(folder.left), half, stamps())
    assert_one_line_error(invoke("run", bag, "--out", tmp_path / "o"), str(bag),
                          "/stereo/right/image_raw holds 320x240", "640x480")
    assert not (tmp_path / "o").exists()                # refused before any output
