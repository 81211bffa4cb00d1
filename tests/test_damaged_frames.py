"""A frame that cannot be decoded mid-run costs that frame, not the run (issue 32 item 1), and
the OS and editor files a folder carries are counted in report.json (item 2).

A damaged image (truncated: a valid PNG header and the data cut short, as an interrupted copy
leaves it; zero bytes; another size than the calibration's) at the first, a middle or the last
frame of a folder, a bag or a video: the run completes (exit 0), the frame is bridged with the
reader's message as its reason (frames.csv, report.json ``bridged`` and ``unreadable_frames``),
one warning names the file, and the next frame, which has nothing to be matched against, is
bridged too. The truths: every pose before the damaged frame is the undamaged run's, byte for
byte (same images, same state); the frames estimated after it agree with the undamaged run's
motions (same images, only the random stream and the prior moved on differently); what the
up-front checks refused before (the first left image of a folder, a bag's first message of
each camera) is still refused with its one-line error.
"""
from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from bagtools import camera_infos, write_bag, write_video
from conftest import SHARED_CLIP_FRAMES, assert_one_line_error
from emse3_cli.cli import main
from emse3_cli.io.open import open_sequence
from emse3_cli.io.trajectory import read_kitti

N = SHARED_CLIP_FRAMES
KINDS = ("truncated", "empty", "size")
T0 = 1_600_000_000_000_000_000


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def damaged_bytes(png: bytes, kind: str) -> bytes:
    """A PNG's bytes damaged: cut to a third (signature and IHDR kept), empty, or re-encoded
    16 px smaller each way."""
    if kind == "truncated":
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) // 3 > 33
        return png[:len(png) // 3]
    if kind == "empty":
        return b""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    return cv2.imencode(".png", img[:-16, :-16])[1].tobytes()


@pytest.fixture(scope="module")
def reference(clip8, tmp_path_factory) -> Path:
    """The undamaged clip's run (``--fast``: the cheap matcher; the bridging is the tracker's)."""
    out = tmp_path_factory.mktemp("damaged_ref") / "run"
    r = invoke("run", clip8, "--fast", "--out", out)
    assert r.exit_code == 0, r.output
    return out


def rows(out: Path) -> list[dict]:
    with (out / "frames.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def motions(poses: np.ndarray) -> np.ndarray:
    return np.linalg.inv(poses[:-1]) @ poses[1:]


def check_bridged_run(r, out: Path, ref: Path, k: int, where: str, n: int = N) -> None:
    """Exit 0; frame k bridged as unreadable naming ``where`` (warned once), frame k+1 bridged
    for want of features; poses before k the reference's bytes, the estimated frames after
    k+1 the reference's motions within 5 mm and 0.3 deg."""
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    warned = [ln for ln in r.output.splitlines() if ln.startswith("emse3: warning: frame ")]
    assert len(warned) == 1 and f"frame {k}: " in warned[0] and where in warned[0], r.output
    rec = rows(out)
    assert len(rec) == n
    assert rec[k]["status"] == "bridged" and rec[k]["reason"].startswith("unreadable: ")
    assert where in rec[k]["reason"]
    if k + 1 < n:
        assert rec[k + 1]["status"] == "bridged"
        assert rec[k + 1]["reason"] == f"no features of frame {k} (unreadable)"
    others = [i for i in range(n) if i not in (k, k + 1)]
    assert all(rec[i]["status"] in ("ok", "first") for i in others), rec
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "complete" and rep["frames"] == n
    assert rep["unreadable_frames"] == [k]
    assert [b["frame"] for b in rep["bridged"]] == [i for i in (k, k + 1) if i < n]
    got_lines = (out / "poses.txt").read_text().splitlines()
    ref_lines = (ref / "poses.txt").read_text().splitlines()
    assert got_lines[:k] == ref_lines[:k]
    got, want = read_kitti(out / "poses.txt"), read_kitti(ref / "poses.txt")
    if k == 0:                      # bridged from the identity: frame 1's camera is the origin
        assert np.array_equal(got[0], np.eye(4)) and np.array_equal(got[1], np.eye(4))
    mg, mw = motions(got), motions(want[:n])
    for i in [i for i in others if i > k + 1]:
        dt = np.linalg.norm(mg[i - 1][:3, 3] - mw[i - 1][:3, 3])
        dr = np.degrees(np.arccos(np.clip((np.trace(mg[i - 1][:3, :3].T @ mw[i - 1][:3, :3])
                                           - 1) / 2, -1, 1)))
        assert dt < 5e-3 and dr < 0.3, (i, dt, dr)


# Folders
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("k, side", [(0, "right"), (3, "left"), (N - 1, "right")])
@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_image_in_a_folder_is_bridged_and_the_run_completes(clip8, reference,
                                                                      tmp_path, k, side, kind):
    clip = tmp_path / "clip"
    shutil.copytree(clip8, clip)
    img = sorted((clip / side).iterdir())[k]
    img.write_bytes(damaged_bytes(img.read_bytes(), kind))
    out = tmp_path / "run"
    r = invoke("run", clip, "--fast", "--out", out)
    check_bridged_run(r, out, reference, k, str(img))


@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_first_left_image_is_still_refused_up_front(clip8, tmp_path, kind):
    """The up-front check decodes the first left image (and checks its size against the
    calibration): refused as before, one line naming the file, nothing written."""
    clip = tmp_path / "clip"
    shutil.copytree(clip8, clip)
    img = sorted((clip / "left").iterdir())[0]
    img.write_bytes(damaged_bytes(img.read_bytes(), kind))
    out = tmp_path / "run"
    r = invoke("run", clip, "--fast", "--out", out)
    assert_one_line_error(r, str(img))
    assert not out.exists()


# Bags (PNG CompressedImage: the folder's images, lossless)
# ---------------------------------------------------------------------------------------------

def _bag(clip8: Path, out: Path, k: int, side: str, kind: str) -> Path:
    seq = open_sequence(clip8)
    left = [p.read_bytes() for p in seq.left]
    right = [p.read_bytes() for p in seq.right]
    (left if side == "left" else right)[k] = damaged_bytes(
        (left if side == "left" else right)[k], kind)
    infos = camera_infos(yaml.safe_load((clip8 / "calib.yaml").read_text()))
    return write_bag(out, left, right, [T0 + k * 100_000_000 for k in range(N)],
                     encoding="png", infos=infos, size=(640, 480))


@pytest.mark.parametrize("k, side", [(3, "right"), (N - 1, "left")])
@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_bag_message_is_bridged_and_the_run_completes(clip8, reference, tmp_path, k,
                                                                side, kind):
    bag = _bag(clip8, tmp_path / "d.bag", k, side, kind)
    out = tmp_path / "run"
    r = invoke("run", bag, "--fast", "--out", out)
    topic = f"/stereo/{side}/image_raw"
    check_bridged_run(r, out, reference, k, f"{bag}: {topic} message {k}")


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_first_bag_message_is_still_refused_up_front(clip8, tmp_path, side, kind):
    bag = _bag(clip8, tmp_path / "d.bag", 0, side, kind)
    r = invoke("run", bag, "--fast", "--out", tmp_path / "run")
    assert_one_line_error(r, str(bag), f"/stereo/{side}/image_raw")


# Video (MJPG in AVI: one JPEG per frame, so one frame can be damaged alone)
# ---------------------------------------------------------------------------------------------

def _jpeg_chunks(data: bytes) -> list[tuple[int, int]]:
    """(offset, size) of every frame's JPEG in an AVI's movi list (``00dc`` chunks)."""
    out, i = [], data.find(b"00dc")
    while i >= 0:
        size = int.from_bytes(data[i + 4:i + 8], "little")
        if data[i + 8:i + 10] == b"\xff\xd8":
            out.append((i + 8, size))
        i = data.find(b"00dc", i + 4)
    return out


@pytest.fixture(scope="module")
def mjpg(clip8, tmp_path_factory) -> tuple[Path, Path]:
    """The clip side by side as MJPG, and that video's undamaged run."""
    seq = open_sequence(clip8)
    d = tmp_path_factory.mktemp("mjpg")
    video = write_video(d / "sbs.avi", [np.hstack(seq.load(k)) for k in range(N)],
                        fourcc="MJPG")
    assert len(_jpeg_chunks(video.read_bytes())) == N
    out = d / "run"
    r = invoke("run", video, "--stereo-layout", "side-by-side", "--calib", clip8 / "calib.yaml",
               "--fast", "--out", out)
    assert r.exit_code == 0, r.output
    return video, out


@pytest.mark.parametrize("k", [0, 3])
def test_a_damaged_video_frame_is_bridged_and_the_run_completes(clip8, mjpg, tmp_path, k):
    """Frame k's JPEG zeroed in place (the container intact): OpenCV's grab fails on it and
    goes on with the next frame; the scan keeps it as a frame (its time from its neighbours)
    and the run bridges it. Before, the scan stopped there: the video seemed k frames long."""
    video, ref = mjpg
    data = bytearray(video.read_bytes())
    off, size = _jpeg_chunks(bytes(data))[k]
    data[off:off + size] = bytes(size)
    bad = tmp_path / "bad.avi"
    bad.write_bytes(bytes(data))
    seq = open_sequence(bad, calib_path=clip8 / "calib.yaml", stereo_layout="side-by-side")
    assert len(seq) == N
    assert np.allclose(seq.timestamps, open_sequence(video, calib_path=clip8 / "calib.yaml",
                                                     stereo_layout="side-by-side").timestamps)
    assert any(f"frame {k} does not decode" in n for n in seq.notes), seq.notes
    out = tmp_path / "run"
    r = invoke("run", bad, "--stereo-layout", "side-by-side", "--calib", clip8 / "calib.yaml",
               "--fast", "--out", out)
    check_bridged_run(r, out, ref, k, f"{bad}: frame {k}")


def test_a_damaged_last_video_frame_ends_the_video_with_a_note(clip8, mjpg, tmp_path):
    """The last frame's JPEG zeroed: a failed grab at the end cannot be told from the video's
    end, so the video has N - 1 frames, the note says the container announced N, and the run
    of those completes with the undamaged run's poses."""
    video, ref = mjpg
    data = bytearray(video.read_bytes())
    off, size = _jpeg_chunks(bytes(data))[N - 1]
    data[off:off + size] = bytes(size)
    bad = tmp_path / "bad.avi"
    bad.write_bytes(bytes(data))
    out = tmp_path / "run"
    r = invoke("run", bad, "--stereo-layout", "side-by-side", "--calib", clip8 / "calib.yaml",
               "--fast", "--out", out)
    assert r.exit_code == 0, r.output
    assert f"announces {N} frames but {N - 1} decode" in r.output
    assert (out / "poses.txt").read_text().splitlines() == \
        (ref / "poses.txt").read_text().splitlines()[:N - 1]


# OS and editor files (item 2)
# ---------------------------------------------------------------------------------------------

def test_skipped_os_files_are_counted_in_the_report_and_told_once(clip8, reference, tmp_path):
    """25 AppleDouble, .DS_Store, Thumbs.db, desktop.ini and swap files beside the frames: the
    run is the clean folder's (poses byte for byte), one line says how many were skipped,
    report.json counts all 25 and names the first 20; the clean folder's report has neither."""
    clip = tmp_path / "clip"
    shutil.copytree(clip8, clip)
    junk = []
    for side in ("left", "right"):
        for p in sorted((clip / side).iterdir()):
            junk.append(clip / side / f"._{p.name}")
        junk += [clip / side / n for n in (".DS_Store", "Thumbs.db", "desktop.ini")]
    junk += [clip / "left" / f".00000{i}.png.swp" for i in range(3)]
    for j in junk:
        j.write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        ")
    assert len(junk) == 25
    out = tmp_path / "run"
    r = invoke("run", clip, "--fast", "--out", out)
    assert r.exit_code == 0, r.output
    told = [ln for ln in r.output.splitlines() if "operating-system or editor file" in ln]
    assert len(told) == 1 and "skipped 25 " in told[0], r.output
    rep = json.loads((out / "report.json").read_text())
    want = sorted(str(j.relative_to(clip)) for j in junk)
    assert rep["skipped_files"] == 25
    assert len(rep["skipped_file_names"]) == 20
    assert set(rep["skipped_file_names"]) <= set(want)
    assert (out / "poses.txt").read_bytes() == (reference / "poses.txt").read_bytes()
    clean = json.loads((reference / "report.json").read_text())
    assert "skipped_files" not in clean and "skipped_file_names" not in clean
    assert "unreadable_frames" not in clean


def test_max_bridged_share_still_applies_to_unreadable_frames(clip8, tmp_path):
    """Frames 2 and 4 of 8 empty: 2, 3, 4 and 5 bridged, 4 of 7 > max_bridged_share 0.5, so
    the run ends with exit 1 and the loud warning, its folder complete."""
    clip = tmp_path / "clip"
    shutil.copytree(clip8, clip)
    for k in (2, 4):
        sorted((clip / "right").iterdir())[k].write_bytes(b"")
    out = tmp_path / "run"
    r = invoke("run", clip, "--fast", "--out", out)
    assert r.exit_code == 1, r.output
    assert "max_bridged_share 0.5" in r.output and "Traceback" not in r.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["unreadable_frames"] == [2, 4] and rep["bridged_frames"] == 4
    assert rep["bridged_share_exceeded"] and rep["status"] == "complete"
