"""Sequence loaders on the real shared data and on tiny generated folders; bad input -> UserError."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from emse3_cli.errors import UserError
from emse3_cli.io import open_sequence

REPO = Path(__file__).resolve().parents[1]
EUROC = "euroc/V1_01_easy_first95"


def _path_length(T: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum())


# --------------------------------------------------------------------------------------------
# Real data
# --------------------------------------------------------------------------------------------

def test_kitti_odometry_06(shared_data):
    seq = open_sequence(shared_data / "kitti_odometry" / "sequences" / "06")
    assert seq.layout == "kitti_odometry" and seq.name == "06" and len(seq) == 51
    c = seq.calib
    assert (c.f, c.cx, c.cy, c.width, c.height) == (707.0912, 601.8873, 183.1104, 1226, 370)
    assert c.baseline == pytest.approx(0.53716, abs=1e-5)
    assert seq.calib_source.endswith("calib.txt")
    np.testing.assert_allclose(seq.timestamps, np.arange(51) / 10.0)     # no times.txt: 10 Hz
    assert [p.name for p in seq.left] == [p.name for p in seq.right]
    assert seq.gt_poses.shape == (51, 4, 4)
    np.testing.assert_allclose(seq.gt_poses[0], np.eye(4), atol=1e-12)
    assert _path_length(seq.gt_poses) == pytest.approx(59.9, abs=0.1)
    # the last pose is line 51 of poses/06.txt (its first line is the identity)
    raw = np.loadtxt(shared_data / "kitti_odometry" / "poses" / "06.txt")
    np.testing.assert_allclose(seq.gt_poses[-1, :3, :], raw[-1].reshape(3, 4), atol=1e-9)
    left, right = seq.load(50)
    assert left.shape == right.shape == (370, 1226) and left.dtype == np.uint8
    np.testing.assert_array_equal(left, cv2.imread(str(seq.left[50]), cv2.IMREAD_GRAYSCALE))


def test_kitti_raw_drive(shared_data):
    seq = open_sequence(shared_data / "kitti_raw" / "2011_09_26" / "2011_09_26_drive_0001_sync")
    assert seq.layout == "kitti_raw" and len(seq) == 108 and seq.gt_poses is None
    assert (seq.calib.width, seq.calib.height) == (1242, 375)
    assert seq.calib.f == 721.5377
    assert seq.calib.baseline == pytest.approx(0.5372, abs=1e-4)
    assert seq.calib_source.endswith("calib_cam_to_cam.txt")
    # 13:02:25.967790592 -> 13:02:26.070920448
    assert seq.timestamps[0] == 0.0
    assert seq.timestamps[1] == pytest.approx(0.103129856, abs=1e-9)
    assert seq.timestamps[-1] == pytest.approx(11.0, abs=0.1)
    left, right = seq.load(107)
    assert left.shape == right.shape == (375, 1242)


def _euroc_frames_on_disk(mav0: Path) -> list[str]:
    return sorted(set(os.listdir(mav0 / "cam0" / "data")) & set(os.listdir(mav0 / "cam1" / "data")))


def _median_row_offset(left: np.ndarray, right: np.ndarray) -> float:
    sift = cv2.SIFT_create(800)
    k1, d1 = sift.detectAndCompute(left, None)
    k2, d2 = sift.detectAndCompute(right, None)
    m = cv2.BFMatcher(cv2.NORM_L2, crossCheck=True).match(d1, d2)
    p1 = np.array([k1[x.queryIdx].pt for x in m])
    p2 = np.array([k2[x.trainIdx].pt for x in m])
    dx, dy = p1[:, 0] - p2[:, 0], p1[:, 1] - p2[:, 1]
    ok = (dx > 0) & (dx < 120) & (np.abs(dy) < 40)      # loose gate, the raw pair is off by ~13 px
    assert ok.sum() > 100
    return float(np.median(np.abs(dy[ok])))


def test_euroc(shared_data):
    root = shared_data / EUROC
    seq = open_sequence(root)
    assert seq.layout == "euroc" and seq.name == "V1_01_easy_first95"
    both = _euroc_frames_on_disk(root / "mav0")
    n_csv1 = sum(1 for ln in (root / "mav0/cam1/data.csv").read_text().splitlines()
                 if ln and not ln.startswith("#"))
    assert len(seq) == len(both) == 95 and n_csv1 > 95           # cam1 lists frames without images
    assert [p.name for p in seq.left] == both == [p.name for p in seq.right]
    np.testing.assert_allclose(seq.timestamps, np.array([int(n[:-4]) for n in both]) * 1e-9)
    assert np.diff(seq.timestamps) == pytest.approx(0.05, abs=1e-4)
    assert seq.calib.baseline == pytest.approx(0.110, abs=1e-3)
    assert (seq.calib.width, seq.calib.height) == (752, 480)
    left, right = seq.load(10)
    assert left.shape == right.shape == (480, 752) and left.dtype == np.uint8
    # black borders: alpha=0 keeps every rectified pixel inside the raw image
    assert (left[:, :3] > 0).mean() > 0.9 and (left[-3:] > 0).mean() > 0.9
    # rectified: matched features on the same row; raw: not
    raw_l = cv2.imread(str(seq.left[10]), cv2.IMREAD_GRAYSCALE)
    raw_r = cv2.imread(str(seq.right[10]), cv2.IMREAD_GRAYSCALE)
    assert _median_row_offset(left, right) < 1.0
    assert _median_row_offset(raw_l, raw_r) > 3.0


def test_euroc_ground_truth_independent(shared_data):
    """Camera-centre distances and rotation angles relative to frame 0 are frame-invariant: compute
    them straight from the TUM file and T_BS (scipy) and compare."""
    root = shared_data / EUROC
    seq = open_sequence(root / "mav0")                   # mav0 itself is accepted too
    assert seq.gt_poses.shape == (95, 4, 4)
    np.testing.assert_allclose(seq.gt_poses[0], np.eye(4), atol=1e-12)
    assert _path_length(seq.gt_poses) == pytest.approx(0.017, abs=0.002)
    gt = np.loadtxt(root / "groundtruth_V1_01_easy_tum.txt")
    idx = np.array([np.argmin(np.abs(gt[:, 0] - t)) for t in seq.timestamps])
    assert np.abs(gt[idx, 0] - seq.timestamps).max() < 1e-3
    R_wb = Rotation.from_quat(gt[idx, 4:8])               # scipy: x, y, z, w
    T_bs = np.array([0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
                     0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
                     -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
                     0, 0, 0, 1.0]).reshape(4, 4)
    centres = gt[idx, 1:4] + R_wb.apply(T_bs[:3, 3])
    np.testing.assert_allclose(np.linalg.norm(seq.gt_poses[:, :3, 3], axis=1),
                               np.linalg.norm(centres - centres[0], axis=1), atol=1e-6)
    R_wc = R_wb * Rotation.from_matrix(T_bs[:3, :3])
    angles = (R_wc[0].inv() * R_wc).magnitude()
    ours = Rotation.from_matrix(seq.gt_poses[:, :3, :3]).magnitude()
    np.testing.assert_allclose(ours, angles, atol=1e-6)
    # rectified frame, not the raw cam0 frame: the displacement is R1 times the raw one
    d_raw = R_wc[0].inv().apply(centres[-1] - centres[0])
    np.testing.assert_allclose(seq.gt_poses[-1, :3, 3], seq.rectifier.R1 @ d_raw, atol=1e-6)


def test_calib_override_size_mismatch_kitti(shared_data):
    seq_dir = shared_data / "kitti_odometry" / "sequences" / "06"
    seq = open_sequence(seq_dir, calib_path=REPO / "configs" / "calib_kitti_04-12.yaml")
    assert seq.calib_source.endswith("calib_kitti_04-12.yaml") and seq.calib.f == 707.0912
    with pytest.raises(UserError, match="1226x370.*calib_kitti_00-02.yaml"):
        open_sequence(seq_dir, calib_path=REPO / "configs" / "calib_kitti_00-02.yaml")


# --------------------------------------------------------------------------------------------
# Generic layout on generated data
# --------------------------------------------------------------------------------------------

W, H = 40, 30
CALIB = f"f: 50.0\ncx: 20.0\ncy: 15.0\nbaseline: 0.25\nwidth: {W}\nheight: {H}\n"


def _make_generic(root: Path, n: int = 4, ext: str = ".png", calib: str | None = CALIB,
                  rng_seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(rng_seed)
    imgs = []
    for side in ("left", "right"):
        (root / side).mkdir(parents=True, exist_ok=True)
        for i in range(n):
            img = rng.integers(0, 256, (H, W), dtype=np.uint8)
            cv2.imwrite(str(root / side / f"frame_{i:03d}{ext}"), img)
            imgs.append(img)
    if calib is not None:
        (root / "calib.yaml").write_text(calib)
    return imgs


@pytest.mark.parametrize("ext", [".png", ".pgm"])
def test_generic_layout(tmp_path, ext):
    imgs = _make_generic(tmp_path, 4, ext, CALIB + "rate_hz: 5\n")
    seq = open_sequence(tmp_path)
    assert seq.layout == "generic" and len(seq) == 4 and seq.gt_poses is None
    assert seq.calib.f == 50.0 and seq.calib.baseline == 0.25
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.2, 0.4, 0.6])
    left, right = seq.load(2)
    np.testing.assert_array_equal(left, imgs[2])
    np.testing.assert_array_equal(right, imgs[4 + 2])


@pytest.mark.parametrize("name", ["{i}.png", "cam_{i}.png", "seq3_frame{i}_L.png"])
def test_frames_keep_their_numeric_order_without_zero_padding(tmp_path, name):
    """9 before 10: a plain string sort ran 0, 1, 10, 11, 2, ... and mixed up the motion."""
    rng = np.random.default_rng(3)
    imgs = {}
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for i in range(12):
            imgs[side, i] = rng.integers(0, 256, (H, W), dtype=np.uint8)
            cv2.imwrite(str(tmp_path / side / name.format(i=i)), imgs[side, i])
    (tmp_path / "calib.yaml").write_text(CALIB)
    seq = open_sequence(tmp_path)
    assert [p.name for p in seq.left] == [name.format(i=i) for i in range(12)]
    for i in (2, 9, 10, 11):
        left, right = seq.load(i)
        np.testing.assert_array_equal(left, imgs["left", i])
        np.testing.assert_array_equal(right, imgs["right", i])


def test_kitti_frames_numbered_twice_are_refused(tmp_path):
    root = tmp_path / "sequences" / "00"
    img = np.zeros((H, W), np.uint8)
    for cam in ("image_0", "image_1"):
        (root / cam).mkdir(parents=True)
        for n in ("000001.png", "1.png", "000002.png"):
            cv2.imwrite(str(root / cam / n), img)
    (root / "calib.txt").write_text("P0: 50 0 20 0 0 50 15 0 0 0 1 0\n"
                                    "P1: 50 0 20 -12.5 0 50 15 0 0 0 1 0\n")
    with pytest.raises(UserError, match="frame number 1 again"):
        open_sequence(root)


def test_generic_without_rate_uses_frame_index(tmp_path):
    _make_generic(tmp_path, 3)
    np.testing.assert_allclose(open_sequence(tmp_path).timestamps, [0, 1, 2])


def test_generic_calib_path_and_unrectified_form(tmp_path):
    _make_generic(tmp_path / "seq", 2, calib=None)
    yaml_text = (f"width: {W}\nheight: {H}\n"
                 "left: {intrinsics: [50, 50, 20, 15], distortion: [0, 0, 0, 0]}\n"
                 "right: {intrinsics: [50, 50, 20, 15]}\n"
                 "T_left_right: [1,0,0,0.3, 0,1,0,0, 0,0,1,0, 0,0,0,1]\n")
    (tmp_path / "rig.yaml").write_text(yaml_text)
    seq = open_sequence(tmp_path / "seq", calib_path=tmp_path / "rig.yaml")
    assert seq.rectifier is not None and seq.calib.baseline == pytest.approx(0.3)
    assert seq.calib.f == pytest.approx(50.0, rel=1e-3)
    left, _ = seq.load(0)
    assert left.shape == (H, W)


def test_gt_override_tum_and_kitti(tmp_path):
    _make_generic(tmp_path, 3)
    # camera moves 1 m along z per frame, TUM timestamps 0, 1, 2 s (rate 1 Hz); frame 0 at x=5
    (tmp_path / "gt.tum").write_text("# t tx ty tz qx qy qz qw\n"
                                     + "".join(f"{i}.0 5 0 {i} 0 0 0 1\n" for i in range(3)))
    seq = open_sequence(tmp_path, gt_path=tmp_path / "gt.tum")
    np.testing.assert_allclose(seq.gt_poses[:, 2, 3], [0, 1, 2], atol=1e-12)
    np.testing.assert_allclose(seq.gt_poses[:, 0, 3], 0, atol=1e-12)
    (tmp_path / "gt.txt").write_text("".join(f"1 0 0 0 0 1 0 0 0 0 1 {2 * i}\n" for i in range(3)))
    seq = open_sequence(tmp_path, gt_path=tmp_path / "gt.txt")
    np.testing.assert_allclose(seq.gt_poses[:, 2, 3], [0, 2, 4])


def test_gt_tum_interpolates_and_rejects_uncovered(tmp_path):
    _make_generic(tmp_path, 3, calib=CALIB + "rate_hz: 20\n")      # frames at 0, 0.05, 0.1 s
    # samples every 0.1 s: frame 1 halfway -> interpolated, 90 deg about z -> 45 deg
    q = Rotation.from_euler("z", [[0], [90]], degrees=True).as_quat()
    (tmp_path / "gt.tum").write_text(f"0.0 0 0 0 {' '.join(map(str, q[0]))}\n"
                                     f"0.1 2 0 0 {' '.join(map(str, q[1]))}\n")
    seq = open_sequence(tmp_path, gt_path=tmp_path / "gt.tum")
    np.testing.assert_allclose(seq.gt_poses[1, :3, 3], [1, 0, 0], atol=1e-12)
    assert Rotation.from_matrix(seq.gt_poses[1, :3, :3]).magnitude() == pytest.approx(np.pi / 4)
    (tmp_path / "gt2.tum").write_text("0.0 0 0 0 0 0 0 1\n0.05 0 0 0 0 0 0 1\n")
    with pytest.raises(UserError, match="gt2.tum.*1 of 3 frames"):
        open_sequence(tmp_path, gt_path=tmp_path / "gt2.tum")


# --------------------------------------------------------------------------------------------
# Bad input: one-line UserError naming the file
# --------------------------------------------------------------------------------------------

def _raises(fn, *needles):
    with pytest.raises(UserError) as e:
        fn()
    msg = str(e.value)
    assert "\n" not in msg
    for n in needles:
        assert str(n) in msg, msg
    return msg


def test_missing_folder(tmp_path):
    _raises(lambda: open_sequence(tmp_path / "nope"), tmp_path / "nope", "not found")


def test_unknown_layout(tmp_path):
    (tmp_path / "stuff").mkdir()
    _raises(lambda: open_sequence(tmp_path), tmp_path, "image_0", "mav0", "left")


def test_generic_missing_calibration(tmp_path):
    _make_generic(tmp_path, 2, calib=None)
    _raises(lambda: open_sequence(tmp_path), tmp_path, "calib.yaml", "calib_path")


def test_mismatched_left_right(tmp_path):
    _make_generic(tmp_path, 3)
    (tmp_path / "right" / "frame_002.png").unlink()
    _raises(lambda: open_sequence(tmp_path), "frame_002.png", "3 left and 2 right")


def test_zero_images(tmp_path):
    (tmp_path / "left").mkdir()
    (tmp_path / "right").mkdir()
    (tmp_path / "calib.yaml").write_text(CALIB)
    _raises(lambda: open_sequence(tmp_path), tmp_path / "left", "no images")


def test_unreadable_image(tmp_path):
    _make_generic(tmp_path, 3)
    (tmp_path / "left" / "frame_000.png").write_bytes(b"not a png")
    _raises(lambda: open_sequence(tmp_path), tmp_path / "left" / "frame_000.png", "unreadable")
    _make_generic(tmp_path / "b", 3)
    seq = open_sequence(tmp_path / "b")
    (tmp_path / "b" / "right" / "frame_001.png").write_bytes(b"\x89PNG broken")
    _raises(lambda: seq.load(1), tmp_path / "b" / "right" / "frame_001.png", "unreadable")
    (tmp_path / "b" / "left" / "frame_002.png").unlink()
    _raises(lambda: seq.load(2), tmp_path / "b" / "left" / "frame_002.png", "missing")


def test_image_size_mismatch(tmp_path):
    _make_generic(tmp_path, 2, calib=CALIB.replace(f"width: {W}", "width: 64"))
    _raises(lambda: open_sequence(tmp_path), "frame_000.png", "40x30", "64x30", "calib.yaml")


def _kitti_seq(tmp_path: Path, calib_text: str | None) -> Path:
    seq = tmp_path / "sequences" / "00"
    for cam in ("image_0", "image_1"):
        (seq / cam).mkdir(parents=True)
        for i in range(2):
            cv2.imwrite(str(seq / cam / f"{i:06d}.png"), np.zeros((H, W), np.uint8))
    if calib_text is not None:
        (seq / "calib.txt").write_text(calib_text)
    return seq


P0 = "P0: 50 0 20 0 0 50 15 0 0 0 1 0\n"


@pytest.mark.parametrize("calib_text,needles", [
    (None, ["calib.txt", "calib_path"]),
    (P0, ["calib.txt", "missing P1"]),
    (P0 + "P1: 50 0 20 -x 0 50 15 0 0 0 1 0\n", ["calib.txt", "P1 is not numeric"]),
    (P0 + "P1: 50 0 20 -10 0 50 15 0\n", ["calib.txt", "P1 has 8 values"]),
    ("garbage line\n", ["calib.txt", "KEY: numbers"]),
])
def test_kitti_bad_calibration(tmp_path, calib_text, needles):
    seq = _kitti_seq(tmp_path, calib_text)
    _raises(lambda: open_sequence(seq), *needles)


def test_kitti_small_ok_and_gt_lookup(tmp_path):
    seq_dir = _kitti_seq(tmp_path, P0 + "P1: 50 0 20 -10 0 50 15 0 0 0 1 0\nTr: 1 2 3\n")
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")   # one pose, 2 frames
    _raises(lambda: open_sequence(seq_dir), "00.txt", "1 poses")
    (tmp_path / "poses" / "00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 3\n")
    (seq_dir / "times.txt").write_text("0.0\n0.1037\n")
    seq = open_sequence(seq_dir)
    assert seq.calib.baseline == 0.2 and (seq.calib.width, seq.calib.height) == (W, H)
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.1037])
    np.testing.assert_allclose(seq.gt_poses[1, 2, 3], 3.0)


def test_euroc_missing_sensor_yaml(tmp_path, shared_data):
    src = shared_data / EUROC / "mav0"
    names = sorted(os.listdir(src / "cam0" / "data"))[:2]
    for cam in ("cam0", "cam1"):
        (tmp_path / "mav0" / cam / "data").mkdir(parents=True)
        for n in names:
            os.symlink(src / cam / "data" / n, tmp_path / "mav0" / cam / "data" / n)
    shutil.copy(src / "cam0" / "sensor.yaml", tmp_path / "mav0" / "cam0" / "sensor.yaml")
    _raises(lambda: open_sequence(tmp_path), tmp_path / "mav0" / "cam1" / "sensor.yaml")
    shutil.copy(src / "cam1" / "sensor.yaml", tmp_path / "mav0" / "cam1" / "sensor.yaml")
    seq = open_sequence(tmp_path)                       # no data.csv: the files on disk
    assert len(seq) == 2 and seq.gt_poses is None


# --------------------------------------------------------------------------------------------
# Operating-system and editor files are not frames (issue 32 item 2), in every folder layout
# --------------------------------------------------------------------------------------------

#: what macOS (AppleDouble ._*, .DS_Store), Windows and editors leave beside the frames
def _junk(frame_name: str) -> tuple[str, ...]:
    return (f"._{frame_name}", ".DS_Store", "Thumbs.db", "desktop.ini", f".{frame_name}.swp")


LAYOUT_CASES = [("kitti_odometry", {}), ("kitti_raw", {}), ("euroc", {}),
                ("euroc", {"csv": False}), ("generic", {})]


def test_the_cases_cover_every_layout():
    from emse3_cli.io.folders import LAYOUTS
    from layouts import BUILDERS
    assert set(BUILDERS) == set(LAYOUTS) == {name for name, _ in LAYOUT_CASES}


@pytest.mark.parametrize("layout, kw", LAYOUT_CASES)
def test_os_and_editor_files_are_skipped_and_counted(tmp_path, layout, kw):
    """A folder copied from a Mac (``image_0/._000002.png`` beside every frame) or a Windows
    machine opens with its real frames only; the skipped files are listed on the Sequence."""
    from layouts import BUILDERS
    built = BUILDERS[layout](tmp_path, 3, **kw)
    plain = open_sequence(built.path)
    junk = []
    for d in built.image_dirs:
        for name in built.names:
            for j in _junk(name)[::4]:                   # ._NAME and .NAME.swp of every frame
                (d / j).write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        ")
                junk.append(d / j)
        for j in _junk(built.names[0])[1:4]:             # .DS_Store, Thumbs.db, desktop.ini
            (d / j).write_bytes(b"\x00\x00\x00\x01Bud1")
            junk.append(d / j)
    seq = open_sequence(built.path)
    assert seq.layout == layout and len(seq) == 3
    assert [p.name for p in seq.left] == list(built.names) == [p.name for p in seq.right]
    np.testing.assert_array_equal(seq.timestamps, plain.timestamps)
    for i in range(3):
        for a, b in zip(seq.load(i), plain.load(i)):
            np.testing.assert_array_equal(a, b)
    assert plain.skipped_files == ()
    assert sorted(seq.skipped_files) == sorted(str(p.relative_to(seq.root)) for p in junk)
    assert len(seq.skipped_files) == 2 * (2 * 3 + 3)


@pytest.mark.parametrize("layout, kw", LAYOUT_CASES)
def test_a_folder_of_os_files_only_has_no_frames(tmp_path, layout, kw):
    from layouts import BUILDERS
    built = BUILDERS[layout](tmp_path, 2, **kw)
    for d in built.image_dirs:
        for name in built.names:
            (d / name).unlink()
            for j in _junk(name):
                (d / j).write_bytes(b"\x00\x05\x16\x07")
    needle = "no frame has an image in both cam0 and cam1" if layout == "euroc" else "no images"
    _raises(lambda: open_sequence(built.path), needle, "operating-system or editor files",
            "skipped")


def test_os_file_names():
    from emse3_cli.io.folders import is_os_file
    for name in ("._000002.png", ".DS_Store", "Thumbs.db", "THUMBS.DB", "desktop.ini",
                 "Desktop.ini", ".000001.png.swp", ".hidden.png"):
        assert is_os_file(name), name
    for name in ("000002.png", "thumbs.db.png", "frame_.png", "_000002.png"):
        assert not is_os_file(name), name
