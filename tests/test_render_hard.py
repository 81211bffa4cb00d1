"""The hard preset's imperfections (emse3_cli/render/imperfections.py): each switch changes the
images the way it says, by the stated size, and every switch off gives the demo's images.
Independent truths: the sensor model's closed-form variance, global renders at the exposure's
instants (blur, rolling shutter), the config's stated calibration errors, a line fit of the
stereo matches' rows (rectification residual). Small cameras keep every render cheap."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import yaml

from emse3_cli.config import from_dict, to_dict
from emse3_cli.errors import UserError
from emse3_cli.render import Renderer, RenderConfig, preset, render_sequence
from emse3_cli.render.config import CameraConfig, PhotometryConfig
from emse3_cli.render.imperfections import ExposureConfig, RigErrorConfig, StreetConfig
from emse3_cli.render.scene import FOLIAGE, VEHICLE

QUIET = PhotometryConfig(noise_sigma=0.0, shot_noise=0.0, gain_sigma=0.0, stereo_gain_sigma=0.0,
                         vignetting=0.0)
SMALL = CameraConfig(width=320, height=240, f=250.0, supersample=1)
K_MOVING = 60          # a frame at cruise speed (about 10 m/s)


def _small(cfg: RenderConfig, **kw) -> RenderConfig:
    return replace(cfg, camera=replace(SMALL, **kw))


def test_hard_with_every_switch_off_is_the_demo():
    """The hard preset differs from the demo only in the imperfection switches."""
    demo, hard = preset("demo"), preset("hard")
    off = replace(hard, preset="demo", street=StreetConfig(), exposure=ExposureConfig(),
                  rig_error=RigErrorConfig(), camera=demo.camera, city=demo.city,
                  photometry=demo.photometry)
    assert off == demo
    assert hard.street.active and hard.exposure.active and hard.rig_error.active


def test_street_shading_with_its_switches_off_renders_the_demo_bytes():
    """The street code path (StreetLook active, every effect at its off value) changes nothing."""
    base = _small(preset("demo"))
    a = Renderer(base).frame(K_MOVING)
    b = Renderer(replace(base, street=StreetConfig(shadow_width_m=9.0))).frame(K_MOVING)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)


def test_an_old_scene_yaml_without_the_new_keys_is_the_demo():
    d = to_dict(preset("demo"))
    for k in ("street", "exposure", "rig_error"):
        d.pop(k)
    d["photometry"].pop("stereo_gain_jitter")
    assert from_dict(RenderConfig, d, "scene.yaml") == preset("demo")


@pytest.mark.parametrize("section,key,value", [("street", "shadow_darkness", 1.5),
                                               ("exposure", "blur_samples", 1),
                                               ("rig_error", "focal_rel", 0.5),
                                               ("photometry", "shot_noise", -1.0)])
def test_bad_switch_values_are_refused_naming_the_key(section, key, value):
    d = to_dict(preset("hard"))
    d[section][key] = value
    with pytest.raises(UserError, match=f"{section}.{key}"):
        from_dict(RenderConfig, d, "scene.yaml")


def test_noise_raises_the_variance_of_a_flat_patch_by_the_stated_amount():
    """On a flat patch of intensity I (DN) the sensor adds variance read^2 + shot^2 I."""
    ph = replace(preset("hard").photometry, gain_sigma=0.0, stereo_gain_sigma=0.0,
                 stereo_gain_jitter=0.0, vignetting=0.0)
    r = Renderer(replace(_small(preset("demo")), photometry=ph))
    for level in (0.2, 0.6):
        img = np.full((240, 320), level, np.float32)
        out = r._sensor(img, 3, 0).astype(float)
        dn = 255 * level
        want = ph.noise_sigma ** 2 + ph.shot_noise ** 2 * dn + 1 / 12     # + rounding
        assert out.mean() == pytest.approx(dn, abs=0.1)
        assert out.var() == pytest.approx(want, rel=0.05)


def test_stereo_gain_jitter_has_the_stated_spread():
    r = Renderer(replace(preset("demo"), photometry=replace(
        preset("demo").photometry, stereo_gain_jitter=0.02)))
    assert np.std(np.log(r.stereo_jitter)) == pytest.approx(0.02, rel=0.15)


@pytest.fixture(scope="module")
def quiet_small():
    """(config, renderer) of the demo loop with a small camera and no sensor effects."""
    cfg = replace(_small(preset("demo")), photometry=QUIET)
    return cfg, Renderer(cfg)


def _global_left(r: Renderer, t: float) -> np.ndarray:
    quads = r.scene.quads_at(float(r.scene.drive.t[K_MOVING]))
    return r._view(r.track.at(np.array([t]))[0], r.K, quads)[0]


def test_motion_blur_is_the_mean_of_the_views_over_the_exposure(quiet_small):
    """With two samples the blurred view is the mean of the global views at t -+ exposure/2
    (up to the first-order depth and the bilinear resampling); 40 ms makes it visible."""
    cfg, r0 = quiet_small
    r = Renderer(replace(cfg, exposure=ExposureConfig(exposure_s=0.04, blur_samples=2)))
    t = float(r.scene.drive.t[K_MOVING])
    quads = r.scene.quads_at(t)
    blurred = r._view(r.scene.drive.T_world_cam[K_MOVING], r.K, quads, t)[0]
    truth = 0.5 * (_global_left(r0, t - 0.02) + _global_left(r0, t + 0.02))
    sharp = _global_left(r0, t)
    err, base = np.abs(blurred - truth)[8:-8, 8:-8], np.abs(sharp - truth)[8:-8, 8:-8]
    assert base.mean() > 0.01                     # the blur is there
    assert err.mean() < 0.4 * base.mean()         # and it is the exposure's (bilinear floor)


def test_rolling_shutter_rows_are_the_views_at_their_readout_times(quiet_small):
    cfg, r0 = quiet_small
    ro = 0.03
    r = Renderer(replace(cfg, exposure=ExposureConfig(readout_s=ro)))
    t = float(r.scene.drive.t[K_MOVING])
    quads = r.scene.quads_at(t)
    rs = r._view(r.scene.drive.T_world_cam[K_MOVING], r.K, quads, t)[0]
    sharp = _global_left(r0, t)
    for v in (30, 210):
        tv = t + ro * (v - r.K.cy) / r.K.height
        truth = _global_left(r0, tv)[v, 8:-8]
        err = np.abs(rs[v, 8:-8] - truth).mean()
        # the bilinear re-sampling of a sharp view is the floor (~0.3-0.4 of the readout's
        # change); a readout of the wrong sign or size would leave it near 1 or beyond
        assert err < 0.5 * np.abs(sharp[v, 8:-8] - truth).mean()


def test_trigger_offset_renders_the_right_camera_later():
    cfg = replace(_small(preset("demo")), photometry=QUIET)
    a = Renderer(cfg).frame(K_MOVING)
    b = Renderer(replace(cfg, exposure=ExposureConfig(trigger_offset_s=0.001))).frame(K_MOVING)
    assert np.array_equal(a.left, b.left) and not np.array_equal(a.right, b.right)
    r = Renderer(cfg)
    t = float(r.scene.drive.t[K_MOVING])
    T = r.track.at(np.array([t + 0.001]))[0] @ r.T_left_right
    assert np.allclose(b.right_buf.T_world_cam, T)


def test_the_written_calibration_differs_from_the_rig_by_the_stated_amounts(tmp_path):
    hard = preset("hard")
    cfg = replace(_small(hard), frames=2)
    render_sequence(cfg, tmp_path / "clip", workers=1)
    c = yaml.safe_load((tmp_path / "clip" / "calib.yaml").read_text())
    re = hard.rig_error
    assert c["f"] == pytest.approx(SMALL.f * (1 + re.focal_rel), rel=1e-12)
    assert c["baseline"] == pytest.approx(SMALL.baseline * (1 + re.baseline_rel), rel=1e-12)
    assert c["cx"] == pytest.approx((SMALL.width - 1) / 2 + re.cx_px)
    assert c["cy"] == pytest.approx((SMALL.height - 1) / 2 + re.cy_px)
    assert re.focal_rel and re.baseline_rel and re.cx_px and re.cy_px


def test_rectification_residual_shows_as_stereo_dy_at_the_stated_size():
    """rect_pitch_px moves the right rows down (stereo_dy = -it at the centre), rect_roll_px
    tilts them (+-it at the borders): a line fit of y_l - y_r over x_l of the matcher's stereo
    matches recovers both."""
    from emse3_cli.features import extract_frame
    from emse3_cli.pipeline.config import RunConfig
    from emse3_cli.types import StereoCalib
    re = RigErrorConfig(rect_pitch_px=-0.3, rect_roll_px=0.4)
    cfg = replace(preset("demo"), photometry=QUIET, rig_error=re)
    r = Renderer(cfg)
    fr = r.frame(K_MOVING)
    c = StereoCalib(r.K.f, r.K.cx, r.K.cy, cfg.camera.baseline, r.K.width, r.K.height)
    o = extract_frame(fr.left, fr.right, c, RunConfig().matcher).obs
    dy, x = o[:, 1] - o[:, 3], (o[:, 0] - r.K.cx) / (r.K.width / 2)
    keep = np.abs(dy - np.median(dy)) < 1.0
    slope, icpt = np.polyfit(x[keep], dy[keep], 1)
    assert icpt == pytest.approx(-re.rect_pitch_px, abs=0.06)
    assert slope == pytest.approx(re.rect_roll_px, abs=0.08)


def test_street_parts_are_where_they_say():
    """Parked cars and trees are static quads on the straights, beside the road."""
    base = _small(preset("demo"))
    r0 = Renderer(base)
    r = Renderer(replace(base, street=StreetConfig(parked_cars_per_100m=8.0, trees_per_100m=6.0)))
    extra = len(r.scene.static) - len(r0.scene.static)
    crowns = np.sum(r.scene.static.material == FOLIAGE)
    assert crowns == 5 * len(r.tree_xz) and len(r.tree_xz) > 0
    cars = np.sum((r.scene.static.material == VEHICLE) & (r.scene.static.obj == -1))
    assert extra == crowns + cars
    # taken bays: about 8 per 100 m of each curb's straights (binomial, 2 curbs)
    L = r.scene.path.length
    n_cars = (cars - 4 * len(r.tree_xz)) / 5
    assert 0.3 * 8 * 2 * L / 100 < n_cars < 1.2 * 8 * 2 * L / 100


def test_shadows_darken_the_ground_by_the_stated_share():
    from emse3_cli.render.street import street_look
    cfg = replace(preset("demo"), street=StreetConfig(shadow_darkness=0.6, shadow_width_m=3.0))
    r = Renderer(cfg)
    look = street_look(cfg, r.sun, r.tree_xz)
    s = np.linspace(0, r.scene.path.length, 2000, endpoint=False)
    f = []
    mid = 0.5 * (look.l_in + look.l_out)          # 6.5 m from each facade: beyond 1.5 widths
    for lat in (look.l_in + 0.2, look.l_out - 0.2, mid):      # at both facades, mid-street
        xz, _ = r.scene.path.at(s, np.full_like(s, lat))
        f.append(look.ground_shadow(r.noise, r.scene.path, xz[:, 0], xz[:, 1], s,
                                    np.full_like(s, lat), np.full_like(s, 0.01)))
    at_walls = np.concatenate(f[:2])
    assert np.isclose(at_walls.min(), 0.4) and np.isclose(at_walls.max(), 1.0)
    assert 0.3 < np.mean(np.isclose(at_walls, 0.4)) < 0.7   # one side in shadow, the other lit
    assert np.all(f[2] == 1.0)                               # mid-street: out of the band


def test_render_command_takes_the_hard_preset(tmp_path):
    """``emse3 render --preset hard --frames N`` (a small camera through --config, for speed):
    the folder `run` reads, its scene.yaml the hard preset's, a bad switch a one-line error."""
    from click.testing import CliRunner

    from emse3_cli.cli import main
    cfg = tmp_path / "small.yaml"
    cfg.write_text("camera: {width: 160, height: 120, f: 125.0, supersample: 1}\n")
    out = tmp_path / "hard"
    res = CliRunner().invoke(main, ["render", "--preset", "hard", "--frames", "3", "--config",
                                    str(cfg), "--out", str(out), "--workers", "1"])
    assert res.exit_code == 0, res.output
    scene = yaml.safe_load((out / "scene.yaml").read_text())
    assert scene["preset"] == "hard" and scene["frames"] == 3
    assert scene["exposure"] == to_dict(preset("hard").exposure)
    assert len(list((out / "left").glob("*.png"))) == 3
    bad = tmp_path / "bad.yaml"
    bad.write_text("exposure: {trigger_offset_s: 0.5}\n")
    res = CliRunner().invoke(main, ["render", "--preset", "hard", "--frames", "3", "--config",
                                    str(bad), "--out", str(tmp_path / "bad")])
    assert res.exit_code != 0 and "exposure.trigger_offset_s" in res.output
    assert "Traceback" not in res.output


def test_pose_track_is_exact_at_frames_and_constant_rate_between():
    """At frame times the track gives the exact poses; half-way its rotation is the geodesic
    mid-point (equal angles to both ends) and its position the chord's mid-point."""
    from emse3_cli.render.exposure import PoseTrack
    r = Renderer(_small(preset("demo")))
    T = r.scene.drive.T_world_cam
    tr = PoseTrack(T, 10.0)
    k = np.array([0, 60, 200])
    assert np.allclose(tr.at(k / 10.0), T[k], atol=1e-12)
    mid = tr.at((k + 0.5) / 10.0)

    def ang(A, B):
        return np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1))

    for i, kk in enumerate(k):
        a, b = ang(T[kk, :3, :3], mid[i, :3, :3]), ang(mid[i, :3, :3], T[kk + 1, :3, :3])
        assert a == pytest.approx(b, abs=1e-9)
        assert np.allclose(mid[i, :3, 3], 0.5 * (T[kk, :3, 3] + T[kk + 1, :3, 3]))
