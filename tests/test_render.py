"""The built-in stereo world (emse3_cli.render): geometry against the exact poses, determinism,
the loop, and the folder `emse3 run` reads. Independent truths: the pinhole projection of the
scene's own 3-D points, image correlation (OpenCV's matchTemplate), closed-form disparity."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from emse3_cli.render import Renderer, preset
from emse3_cli.render.config import PhotometryConfig, RenderConfig
from emse3_cli.render.path import LoopPath, drive_loop
from emse3_cli.render.scene import FACADE

QUIET = PhotometryConfig(noise_sigma=0.0, shot_noise=0.0, gain_sigma=0.0, stereo_gain_sigma=0.0,
                         vignetting=0.0)


def _subpixel_peak(res: np.ndarray) -> tuple[float, float]:
    """Location of the maximum of a correlation surface, refined by a parabola per axis."""
    y, x = np.unravel_index(np.argmax(res), res.shape)
    dx = dy = 0.0
    if 0 < x < res.shape[1] - 1:
        a, b, c = res[y, x - 1], res[y, x], res[y, x + 1]
        dx = 0.5 * (a - c) / (a - 2 * b + c)
    if 0 < y < res.shape[0] - 1:
        a, b, c = res[y - 1, x], res[y, x], res[y + 1, x]
        dy = 0.5 * (a - c) / (a - 2 * b + c)
    return x + dx, y + dy


def _surface_point(r: Renderer, fr, u: int, v: int, quads):
    """Exact 3-D world point seen at final pixel (u, v) of the left image, and its quad."""
    ss = r.cfg.camera.supersample
    buf = fr.left_buf
    us, vs = int(round((u + 0.5) * ss - 0.5)), int(round((v + 0.5) * ss - 0.5))
    q = buf.qid[vs, us]
    T = buf.T_world_cam
    d = T[:3, :3] @ np.array([(u - r.K.cx) / r.K.f, (v - r.K.cy) / r.K.f, 1.0])
    n = np.cross(quads.U[q], quads.V[q])
    t = n @ (quads.P0[q] - T[:3, 3]) / (n @ d)
    return T[:3, 3] + t * d, q


def _project(T_world_cam, K, X):
    P = T_world_cam[:3, :3].T @ (X - T_world_cam[:3, 3])
    return K.f * P[0] / P[2] + K.cx, K.f * P[1] / P[2] + K.cy, P[2]


@pytest.fixture(scope="module")
def quiet_renderer():
    return Renderer(replace(preset("demo"), photometry=QUIET))


@pytest.mark.parametrize("k", [20, 100])
def test_points_reproject_where_the_poses_say(quiet_renderer, k):
    """Facade points seen in frame k are found by correlation in frame k+1 and in the right
    image where the exact poses project them: no bias beyond 0.03 px per axis (median over
    hundreds of points), and each within the precision of the correlation peak (median 0.2 px).
    """
    r = quiet_renderer
    f0, f1 = r.frame(k), r.frame(k + 1)
    quads = r.scene.quads_at(float(r.scene.drive.t[k]))
    T1 = r.scene.drive.T_world_cam[k + 1]
    T0r = r.scene.drive.T_world_cam[k] @ r.T_left_right
    rng = np.random.default_rng(0)
    h, s = 7, 4            # template half-size, search margin (px)
    errs = {"next": [], "right": []}
    ss = r.cfg.camera.supersample
    for _ in range(1500):
        u, v = int(rng.integers(30, 610)), int(rng.integers(30, 450))
        X, q = _surface_point(r, f0, u, v, quads)
        patch_ids = f0.left_buf.qid[(v - h) * ss:(v + h + 1) * ss, (u - h) * ss:(u + h + 1) * ss]
        if quads.material[q] != FACADE or np.any(patch_ids != q):
            continue
        tmpl = f0.left[v - h:v + h + 1, u - h:u + h + 1].astype(np.float32)
        if tmpl.std() < 8:
            continue
        for name, T, K, img in (("next", T1, r.K, f1.left), ("right", T0r, r.K_right, f0.right)):
            up, vp, z = _project(T, K, X)
            x0, y0 = int(round(up)) - h - s, int(round(vp)) - h - s
            if z < 1 or x0 < 0 or y0 < 0 or x0 + 2 * (h + s) + 1 > 640 or y0 + 2 * (h + s) + 1 > 480:
                continue
            win = img[y0:y0 + 2 * (h + s) + 1, x0:x0 + 2 * (h + s) + 1].astype(np.float32)
            res = cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED)
            if res.max() < 0.95:
                continue
            px, py = _subpixel_peak(res)
            errs[name].append((x0 + px + h - up, y0 + py + h - vp))
    for name, e in errs.items():
        e = np.array(e)
        assert len(e) >= 200, f"too few correlated facade points for {name}"
        bias = np.abs(np.median(e, axis=0))
        assert bias.max() < 0.03, f"{name}: median offset {bias} px"
        assert np.median(np.hypot(*e.T)) < 0.2, f"{name}: median error too large"


@pytest.mark.parametrize("bias", [0.0, 0.5])
def test_disparity_of_a_known_plane(bias):
    """Disparity measured by correlation along the row = f b / z of the exact plane - bias."""
    cfg = replace(preset("demo"), photometry=QUIET)
    cfg = replace(cfg, camera=replace(cfg.camera, disparity_bias_px=bias))
    r = Renderer(cfg)
    fr = r.frame(45)
    quads = r.scene.quads_at(float(r.scene.drive.t[45]))
    rng = np.random.default_rng(1)
    h = 7
    errs = []
    f, b = r.K.f, cfg.camera.baseline
    for _ in range(4000):
        if len(errs) >= 40:
            break
        u, v = int(rng.integers(120, 610)), int(rng.integers(30, 450))
        X, q = _surface_point(r, fr, u, v, quads)
        if quads.material[q] != FACADE:
            continue
        z = _project(fr.left_buf.T_world_cam, r.K, X)[2]
        d_true = f * b / z
        if not 2 < d_true < 90:
            continue
        tmpl = fr.left[v - h:v + h + 1, u - h:u + h + 1].astype(np.float32)
        x0 = int(round(u - d_true)) - h - 4
        if tmpl.std() < 8 or x0 < 0:
            continue
        row = fr.right[v - h:v + h + 1, x0:x0 + 2 * h + 9].astype(np.float32)
        res = cv2.matchTemplate(row, tmpl, cv2.TM_CCOEFF_NORMED)
        if res.max() < 0.9:
            continue
        px, _ = _subpixel_peak(res)
        errs.append((u - (x0 + px + h)) - (d_true - bias))
    assert len(errs) >= 40
    assert abs(np.median(errs)) < 0.05, f"median disparity error {np.median(errs):.3f} px"


def test_same_seed_same_images_other_seed_other_images():
    cfg = replace(preset("demo"), frames=3)
    a, b = Renderer(cfg).frame(2), Renderer(cfg).frame(2)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    c = Renderer(replace(cfg, seed=5)).frame(2)
    assert np.mean(np.abs(a.left.astype(int) - c.left.astype(int))) > 5


@pytest.mark.parametrize("name", ["demo", "long", "hard-long"])
def test_the_loop_closes_and_has_the_documented_size(name):
    cfg = preset(name)
    path = LoopPath.from_config(cfg.loop)
    d = drive_loop(path, cfg.drive, cfg.camera.height_m, cfg.seed)
    T = d.T_world_cam
    assert np.allclose(T[0], T[-1], atol=1e-9)            # back at the start, at rest
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    assert abs(steps.sum() - path.length) < 0.01 * path.length
    assert steps.max() < cfg.drive.cruise_mps / cfg.drive.rate_hz * 1.01
    if name in ("long", "hard-long"):
        assert path.length >= 1000 and len(T) <= 1500
    R = T[:, :3, :3]
    assert np.allclose(R @ np.transpose(R, (0, 2, 1)), np.eye(3), atol=1e-12)


def test_loop_coordinates_invert_the_path():
    p = LoopPath.from_config(preset("demo").loop)
    s = np.linspace(0, p.length, 997, endpoint=False)
    for lat in (-3.0, 0.0, 2.5):
        xz, _ = p.at(s, lat)
        s2, l2 = p.coords(xz[:, 0], xz[:, 1])
        ds = (s2 - s + p.length / 2) % p.length - p.length / 2
        assert np.abs(ds).max() < 1e-9 and np.abs(l2 - lat).max() < 1e-9


def test_moving_objects_move_and_the_static_scene_does_not(quiet_renderer):
    r = quiet_renderer
    sc = r.scene
    a, b = sc.quads_at(10.0), sc.quads_at(11.0)
    static = a.obj < 0
    assert np.array_equal(a.P0[static], b.P0[static])
    mov = a.obj >= 0
    assert mov.any() and np.abs(a.P0[mov] - b.P0[mov]).max() > 0.5


def test_render_config_refuses_nonsense():
    with pytest.raises(ValueError):
        RenderConfig(seed=-1)
    with pytest.raises(ValueError):
        replace(preset("demo").camera, baseline=0.0)
    with pytest.raises(ValueError):
        preset("nope")


def test_noise_wraps_and_varies_far_from_the_origin():
    """Texture lattices are periodic (256 cells) and vary everywhere, also thousands of cells
    from the origin (cv2.remap's own wrap comes back constant there)."""
    from emse3_cli.render.textures import NoiseBank
    nb = NoiseBank(0)
    v = np.full(64, 100.3, np.float32)
    for u0 in (-3000.0, 0.0, 5000.0):
        u = (u0 + np.linspace(0, 20, 64)).astype(np.float32)
        a = nb.octave(0, u, v)
        assert a.std() > 0.1
        assert np.allclose(a, nb.octave(0, u + 256 * 7, v), atol=1e-4)


def test_render_cli_writes_the_layout_run_reads(tmp_path):
    from click.testing import CliRunner
    from emse3_cli.cli import main
    from emse3_cli.io.open import open_sequence
    out = tmp_path / "r"
    res = CliRunner().invoke(main, ["render", "--out", str(out), "--frames", "3", "--workers", "1",
                                    "--disparity-bias", "0.25"])
    assert res.exit_code == 0, res.output
    seq = open_sequence(out)
    assert len(seq) == 3 and seq.layout == "generic"
    assert seq.gt_source.endswith("groundtruth_kitti.txt") and np.allclose(seq.gt_poses[0], np.eye(4))
    assert (seq.calib.f, seq.calib.baseline, seq.calib.width, seq.calib.height) == (500, 0.4, 640, 480)
    assert np.allclose(np.diff(seq.timestamps), 0.1)
    left0 = (out / "left" / "000000.png").read_bytes()
    # scene.yaml regenerates the same images; a second render into the folder needs --overwrite
    res = CliRunner().invoke(main, ["render", "--out", str(out), "--frames", "3"])
    assert res.exit_code == 2 and "--overwrite" in res.output
    res = CliRunner().invoke(main, ["render", "--out", str(out), "--overwrite", "--config",
                                    str(out / "scene.yaml")])
    assert res.exit_code == 2 and "outside the inputs" in res.output      # its own input
    again = tmp_path / "again"
    res = CliRunner().invoke(main, ["render", "--out", str(again), "--config",
                                    str(out / "scene.yaml"), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert (again / "left" / "000000.png").read_bytes() == left0


@pytest.mark.parametrize("args, needle", [
    (["--frames", "1"], "--frames 1"),
    (["--seed", "-2"], "--seed -2"),
    (["--preset", "nope"], "nope"),
])
def test_render_cli_bad_input_is_one_line(tmp_path, args, needle):
    from click.testing import CliRunner
    from emse3_cli.cli import main
    res = CliRunner().invoke(main, ["render", "--out", str(tmp_path / "o"), *args])
    assert res.exit_code == 2 and needle in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_exposure_varies_but_does_not_drift_over_a_long_loop():
    r = Renderer(preset("long"))
    g = np.log(r.gain)
    assert np.std(np.diff(g)) > 0.02                 # frame-to-frame changes exist
    assert np.abs(g).max() < 0.35                     # auto-exposure: never drifts away
