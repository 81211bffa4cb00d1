"""Stereo video as input: videos written by OpenCV's VideoWriter (FFV1 in .mkv, lossless) from
the frames of a rendered folder give that folder's images, times and poses."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from bagtools import write_video
from conftest import assert_one_line_error
from emse3_cli.cli import main
from emse3_cli.io.open import open_sequence


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def folder(clip8):
    return open_sequence(clip8)


@pytest.fixture(scope="module")
def videos(folder, tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("videos")
    pairs = [folder.load(k) for k in range(len(folder))]
    return {
        "side-by-side": write_video(d / "sbs.mkv", [np.hstack(p) for p in pairs]),
        "top-bottom": write_video(d / "tb.mkv", [np.vstack(p) for p in pairs]),
        "left": write_video(d / "left.mkv", [p[0] for p in pairs]),
        "right": write_video(d / "right.mkv", [p[1] for p in pairs]),
        "short": write_video(d / "short.mkv", [p[1] for p in pairs[:-1]]),
        "slow": write_video(d / "slow.mkv", [p[1] for p in pairs], fps=5.0),
    }


@pytest.mark.parametrize("layout", ["side-by-side", "top-bottom", "two videos"])
def test_a_lossless_video_gives_the_folder_images_and_times(folder, videos, clip8, layout):
    kw = ({"right_video": videos["right"]} if layout == "two videos"
          else {"stereo_layout": layout})
    path = videos["left"] if layout == "two videos" else videos[layout]
    with open_sequence(path, calib_path=clip8 / "calib.yaml", **kw) as seq:
        assert seq.layout == "video" and len(seq) == len(folder) and seq.notes == ()
        assert np.allclose(seq.timestamps, folder.timestamps, atol=1e-9)   # 10 Hz container
        for k in list(range(len(seq))) + [2, 5]:          # in order, then jumps back
            for a, b in zip(seq.load(k), folder.load(k)):
                assert np.array_equal(a, b), (layout, k)


def test_run_on_a_video_gives_the_poses_of_the_folder(videos, clip8, clip8_run, tmp_path):
    for name, extra in (("sbs", ["--stereo-layout", "side-by-side"]),
                        ("two", ["--right-video", videos["right"]])):
        video = videos["side-by-side"] if name == "sbs" else videos["left"]
        out = tmp_path / name
        r = invoke("run", video, *extra, "--calib", clip8 / "calib.yaml", "--gt",
                   clip8 / "groundtruth_kitti.txt", "--out", out)
        assert r.exit_code == 0, r.output
        assert (out / "poses.txt").read_bytes() == (clip8_run / "poses.txt").read_bytes()
        assert (out / "trajectory_tum.txt").read_bytes() == \
            (clip8_run / "trajectory_tum.txt").read_bytes()


def test_chunks_reopen_a_video_with_its_options(videos, clip8, clip8_run, tmp_path):
    """--chunks on two videos: the chunk workers reopen the input with --right-video (the
    source options travel with the tasks), and the first chunk equals the folder's run."""
    out = tmp_path / "chunked"
    r = invoke("run", videos["left"], "--right-video", videos["right"], "--calib",
               clip8 / "calib.yaml", "--gt", clip8 / "groundtruth_kitti.txt", "--out", out,
               "--chunks", 2, "--workers", 2)
    assert r.exit_code == 0, r.output
    a = (out / "poses.txt").read_text().splitlines()
    b = (clip8_run / "poses.txt").read_text().splitlines()
    seam = json.loads((out / "report.json").read_text())["chunks"]["seams"][0]
    assert len(a) == len(b) == 8 and a[:seam + 1] == b[:seam + 1]


def test_bad_videos_are_one_line_errors(videos, clip8, tmp_path):
    calib = clip8 / "calib.yaml"
    assert_one_line_error(invoke("run", videos["side-by-side"], "--calib", calib, "--out", tmp_path / "a"),
                   "sbs.mkv", "--stereo-layout")
    assert_one_line_error(invoke("run", videos["side-by-side"], "--stereo-layout", "side-by-side",
                          "--out", tmp_path / "b"), "sbs.mkv", "--calib")
    assert_one_line_error(invoke("run", videos["side-by-side"], "--stereo-layout", "top-bottom",
                          "--calib", calib, "--out", tmp_path / "c"),
                   "1280x240", "calib.yaml", "640x480")
    assert_one_line_error(invoke("run", videos["left"], "--right-video", videos["short"], "--calib",
                          calib, "--out", tmp_path / "d"), "short.mkv", "7 frames", "has 8")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00not a video" * 100)
    assert_one_line_error(invoke("run", junk, "--stereo-layout", "side-by-side", "--calib", calib,
                          "--out", tmp_path / "e"), "junk.mp4")
    cut = tmp_path / "cut.mkv"
    raw = Path(videos["side-by-side"]).read_bytes()
    cut.write_bytes(raw[:len(raw) // 3])
    r = invoke("run", cut, "--stereo-layout", "side-by-side", "--calib", calib, "--out",
               tmp_path / "f")
    if r.exit_code == 0:             # FFV1 frames are independent: the frames before the cut
        assert "Traceback" not in r.output
        assert "announces 8 frames but" in " ".join(r.output.split())
    else:
        assert_one_line_error(r, "cut.mkv")
    assert_one_line_error(invoke("run", videos["left"], "--left-topic", "/x", "--calib", calib,
                          "--right-video", videos["right"], "--out", tmp_path / "g"),
                   "--left-topic", "does not apply to a video")


def test_two_videos_out_of_step_are_reported(videos, clip8):
    seq = open_sequence(videos["left"], calib_path=clip8 / "calib.yaml",
                        right_video=videos["slow"])
    assert len(seq.notes) == 1 and "slow.mkv: frame 7 is at 1.400 s" in seq.notes[0]
