"""End to end on short rendered sequences (made here, seconds each): the trajectory follows the
exact ground truth, an injected disparity bias is self-calibrated without ground truth, a moving
lorry carrying a fifth of the landmarks does not pull the motion (at a third it does, with some
seeds: a known weakness, tested as such), and a selector in the shared pass of `compare` equals
`emse3 run --selector`."""
from __future__ import annotations

import csv
import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from emse3_cli.cli import main
from emse3_cli.metrics.evaluate import evaluate
from emse3_cli.features import extract_frame
from emse3_cli.pipeline import run_sequence, run_trackers
from emse3_cli.render import RenderedSequence, preset, render_sequence
from emse3_cli.render.config import MovingObject, TrafficConfig
from emse3_cli.pipeline.config import RunConfig


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """The first 24 frames of the demo loop, rendered as the folder `emse3 run` reads."""
    out = tmp_path_factory.mktemp("render") / "clip"
    render_sequence(replace(preset("demo"), frames=24), out, workers=2)
    return out


def test_run_on_a_rendered_folder_follows_the_exact_ground_truth(clip, tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(main, ["run", str(clip), "--out", str(out)])
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["status"] == "complete" and rep["bridged_frames"] == 0
    g = rep["gt"]                                   # found in the folder (groundtruth_kitti.txt)
    assert g is not None and g["source"].endswith("groundtruth_kitti.txt")
    assert g["gt_distance_m"] > 3.0
    assert g["end_point_error_pct"] < 1.0           # exact ground truth, no calibration error
    r = rep["rectification"]                        # rendered exactly rectified
    assert abs(r["vertical_disparity_px"]) < 0.03 and r["vertical_disparity_spread_px"] < 0.25
    assert r["band_loss_share"] < 1e-3 and r["frames"] == rep["frames"]
    rows = list(csv.DictReader((out / "frames.csv").open()))    # the row test is opt-in
    assert r["epipolar_mad_k"] is None and r["epipolar_rejected_share"] is None
    assert all(x["quads_off_row"] == "0" for x in rows)
    assert g["rpe_rot_rmse_deg"] < 0.05
    assert abs(rep["disparity_offset_px"]) < 0.1    # no bias was injected


def test_compare_shared_pass_equals_single_runs(clip, tmp_path):
    """Each selector of the one-pass comparison gives exactly the poses of its own run."""
    from emse3_cli.io.open import open_sequence
    seq = open_sequence(clip)
    cfgs = [RunConfig(selector=s) for s in ("em", "pnp")]
    shared = run_trackers(seq, cfgs)
    for cfg, r in zip(cfgs, shared):
        alone = run_sequence(seq, cfg)
        assert np.array_equal(r.poses, alone.poses), cfg.selector
        assert np.array_equal(r.motion_covs, alone.motion_covs)
        assert [f.disparity_offset_px for f in r.frames] == \
            [f.disparity_offset_px for f in alone.frames]


def test_compare_gives_every_selector_the_same_landmarks_and_hypotheses(clip):
    """The paper's comparison: with the first selector's online offset shared, em, ransac and
    em-refine receive the same hypotheses at every frame (whatever each selector drew from its
    own stream before), pnp the same landmarks, and with the offset fixed each selector of the
    pass equals its own run, ransac included."""
    from emse3_cli.io.open import open_sequence
    seq = open_sequence(clip)
    names = ("em-refine", "em", "ransac", "pnp")
    seen: dict = {}

    def hook(i, k, est, hyps, lms, prior):
        seen[i, k] = (None if hyps is None else np.array(hyps.motions.quat_wxyz),
                      np.array(lms.prev), np.array(lms.cov_prev))

    res = run_trackers(seq, [RunConfig(selector=n) for n in names], on_estimate=hook,
                       shared_offset=True)
    offsets = [[f.disparity_offset_px for f in r.frames] for r in res]
    assert offsets[1:] == [offsets[0]] * 3 and len(set(offsets[0])) > 3   # one estimate, moving
    for k in range(1, len(seq)):
        q0, p0, c0 = seen[0, k]
        for i in (1, 2, 3):
            qi, pi, ci = seen[i, k]
            assert np.array_equal(pi, p0) and np.array_equal(ci, c0), (names[i], k)
            if i < 3:   # em-refine fits the first of the sets em and ransac get (adaptive)
                n = min(len(qi), len(q0))
                assert n >= 64 and np.array_equal(qi[:n], q0[:n]), (names[i], k)
    fixed = [RunConfig(selector=n, estimate_disparity_offset=False, disparity_offset_px=0.1)
             for n in ("ransac", "em-refine")]
    for cfg, r in zip(fixed, run_trackers(seq, fixed, shared_offset=True)):
        assert np.array_equal(r.poses, run_sequence(seq, cfg).poses), cfg.selector


def test_an_offset_learned_late_is_applied_to_the_early_frames(tmp_path):
    """A 1 px disparity bias in the images, the look-ahead 8 frames here: frames 0 .. 7 are
    chained with the offset the online estimate reaches only at frame 8 (the same evidence: the
    online run's offset in use at frame 8), exactly as a run with the offset fixed at that value
    chains them (the weights' offset variance off in both, so the offset is all that could
    differ), and from frame 8 on it learns on. Online alone, frame 1 uses the prior's 0 px."""
    from emse3_cli.io.open import open_sequence
    out = tmp_path / "biased"
    cfg = replace(preset("demo"), frames=14)
    render_sequence(replace(cfg, camera=replace(cfg.camera, disparity_bias_px=1.0)), out,
                    workers=2)
    seq = open_sequence(out)
    ahead = RunConfig(disparity_offset_lookahead_frames=8, disparity_sigma_from_offset=False)
    r = run_sequence(seq, ahead)
    online = run_sequence(seq, replace(ahead, disparity_offset_lookahead_frames=0))
    early = [f.disparity_offset_px for f in r.frames[:8]]
    assert early == [online.frames[8].disparity_offset_px] * 8      # learned late, used early
    assert online.frames[1].disparity_offset_px == 0.0
    # 7 frames from the demo's slow start: 0.81 px measured (1 px injected), 0.0 online
    assert abs(early[0] - 1.0) < 0.25
    assert len({f.disparity_offset_px for f in r.frames[8:]}) > 1     # learning goes on
    fixed = run_sequence(seq, replace(ahead, estimate_disparity_offset=False,
                                      disparity_offset_px=early[0]))
    assert np.array_equal(r.poses[:8], fixed.poses[:8])


@pytest.mark.parametrize("bias", [pytest.param(-1.0, marks=pytest.mark.slow),
                                  pytest.param(0.0, marks=pytest.mark.slow),
                                  pytest.param(0.5, marks=pytest.mark.slow), 1.5])
def test_injected_disparity_bias_is_self_calibrated(tmp_path, bias):
    """Disparity bias in the images (not in calib.yaml), beyond the old 1 px clamp too: the
    online estimate, without ground truth, ends within 0.05 px of it (issue 8's target), its
    reported sigma is honest (|z| < 2), and, with the look-ahead and the between-segment sigma
    on (off by default, docs/choices.md), every frame from 1 to 20 used an offset within 0.1 px
    of it (issue 30's target: the look-ahead's 20 frames set it before chaining). CI runs
    1.5 px (beyond the old clamp); -1, 0 and +0.5 px are slow (`-m slow`; each renders and runs
    60 frames with SIFT, ~40 s here), and `scripts/accuracy_table.py --offsets=-1,0,0.5,1.5`
    measures all four in both modes."""
    out = tmp_path / "biased"
    cfg = replace(preset("demo"), frames=60)
    cfg = replace(cfg, camera=replace(cfg.camera, disparity_bias_px=bias))
    render_sequence(cfg, out, workers=2)
    ahead = tmp_path / "ahead.yaml"
    ahead.write_text("disparity_offset_lookahead_frames: 20\ndisparity_offset_segment_frames: 10\n")
    res = CliRunner().invoke(main, ["run", str(out), "--config", str(ahead), "--out",
                                    str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "run" / "report.json").read_text())
    err = rep["disparity_offset_px"] - bias
    assert abs(err) < 0.05, rep["disparity_offset_px"]
    rows = list(csv.DictReader((tmp_path / "run" / "frames.csv").open()))
    used = [float(x["disparity_offset_px"]) for x in rows]   # the offset each frame used
    assert max(abs(d - bias) for d in used[1:21]) < 0.1, used[:21]   # by frame 20: from frame 1
    assert 0 < rep["disparity_offset_sigma_px"] < 0.15
    assert abs(err / rep["disparity_offset_sigma_px"]) < 2.0


@pytest.mark.parametrize("vbias", [0.8, 2.5])
def test_a_vertical_rectification_error_is_measured_and_warned_about(tmp_path, vbias):
    """The right image shifted down by vbias px (a rectification error the calibration does not
    hold): report.json's rectification gives y_l - y_r = -vbias at 0.8 px, without a warning;
    at 2.5 px, beyond the 2 px epipolar band, the few matches left sit at its edge and `emse3
    run` says why in one line, naming the calibration file."""
    out = tmp_path / "vbias"
    cfg = replace(preset("demo"), frames=4)
    render_sequence(replace(cfg, camera=replace(cfg.camera, vertical_bias_px=vbias)), out,
                    workers=2)
    gate = tmp_path / "gate.yaml"             # with the row test on (opt-in)
    gate.write_text("matcher:\n  epipolar_mad_k: 3.5\n")
    res = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "run"),
                                    "--config", str(gate)])
    # at 2.5 px too few stereo matches are left to estimate (bridged frames: exit code 1)
    assert res.exit_code in ((0,) if vbias < 1.0 else (0, 1)), res.output
    r = json.loads((tmp_path / "run" / "report.json").read_text())["rectification"]
    warned = [ln for ln in res.output.splitlines() if "off the rectified row" in ln]
    if vbias < 1.0:
        assert abs(r["vertical_disparity_px"] + vbias) < 0.05, r
        assert r["band_loss_share"] < 0.01 and not warned
        # the row test centres on the measured offset: a test about 0 would drop nearly all
        rows = list(csv.DictReader((tmp_path / "run" / "frames.csv").open()))
        off = sum(int(x["quads_off_row"]) for x in rows)
        assert r["epipolar_mad_k"] == 3.5
        assert r["epipolar_rejected_share"] == off / (off + sum(int(x["quad_matches"])
                                                                for x in rows))
        assert 0 < r["epipolar_rejected_share"] < 0.2
    else:               # the matches seen are those inside the band: the median is truncated
        # to the band's outer half on the bias's side (-1.50 px before the SIFT positions were
        # corrected, -1.496 px after: which of the tail's matches pass moves slightly)
        assert -2.0 <= r["vertical_disparity_px"] < -1.0, r
        assert len(warned) == 1 and "calib.yaml" in warned[0] and "epipolar_band_px" in warned[0]


def _moving_share(seq: RenderedSequence, k: int, cfg: RunConfig) -> float:
    """Share of the landmarks the estimator gets at frame k (quads k-1 -> k after the run's
    depth gate) that lie on moving objects, from the renderer's z-buffer."""
    from emse3_cli.features import match_frames
    from emse3_cli.pipeline.frontend import depth_gate as _depth_gate
    mc = cfg.matcher
    feats = [extract_frame(*seq.load(i), seq.calib, mc) for i in (k - 1, k)]
    limit = (None if cfg.max_depth_baselines is None
             else cfg.max_depth_baselines * seq.calib.baseline)
    m = _depth_gate(match_frames(*feats, mc), seq.calib, limit)
    obs = np.asarray(m.curr)
    ss = seq.renderer.cfg.camera.supersample
    qid = seq.frame(k).left_buf.qid
    iy = np.clip(np.round((obs[:, 1] + 0.5) * ss - 0.5).astype(int), 0, qid.shape[0] - 1)
    ix = np.clip(np.round((obs[:, 0] + 0.5) * ss - 0.5).astype(int), 0, qid.shape[1] - 1)
    quads = seq.renderer.scene.quads_at(float(seq.renderer.scene.drive.t[k]))
    return float(np.mean(quads.obj[np.maximum(qid[iy, ix], 0)] >= 0))


def _lorry_runs(gap_m: float, seeds) -> tuple[list, list, RenderedSequence]:
    """A printed lorry (sides and back) driving with the vehicle ``gap_m`` ahead in the next
    lane, 14 frames: the moving share of the landmarks at frames 5, 9 and 13, and the
    default run (em-refine, every landmark kept) with each seed, all in one pass."""
    traffic = TrafficConfig(lead_car=False, oncoming_cars=0, crossing_pedestrians=0, extra=(
        MovingObject("truck", follow_gap_m=gap_m, lateral_m=3.5),))
    seq = RenderedSequence(replace(preset("demo"), frames=14, traffic=traffic))
    cfg = RunConfig()
    shares = [_moving_share(seq, k, cfg) for k in (5, 9, 13)]
    return shares, run_trackers(seq, [replace(cfg, seed=s) for s in seeds]), seq


def _follows_the_ground_truth(res, seq) -> bool:
    """The run stays on the exact ground truth: locked on the lorry the errors are the motion
    itself (RPE translation ~0.4 m, rotation 0.6-0.9 deg a frame, end point 2-3x the path)."""
    ev = evaluate(seq.gt_poses, res.poses)
    moved = np.linalg.norm(seq.gt_poses[-1, :3, 3])
    return bool(res.n_bridged == 0 and ev["rpe_trans_rmse_m"] < 0.04
                and ev["rpe_rot_rmse_deg"] < 0.45 and ev["end_point_error_m"] < 0.2 * moved)


#: seeds of the lorry tests: every one must hold (not a chosen few); 0-15 all follow the
#: ground truth at 18 m, and at 16 m 16 of 40 seeds lock on the lorry
LORRY_SEEDS = tuple(range(6))


def test_moving_objects_with_a_fifth_of_the_landmarks_do_not_pull_the_motion():
    """The lorry 18 m ahead holds 15-30 % of the landmarks the estimator sees, all agreeing
    with a near-zero motion: em-refine follows the exact ground truth with every seed."""
    shares, runs, seq = _lorry_runs(18.0, LORRY_SEEDS)
    assert 0.15 <= np.mean(shares) <= 0.3, shares
    follows = [_follows_the_ground_truth(r, seq) for r in runs]
    assert all(follows), [s for s, ok in zip(LORRY_SEEDS, follows) if not ok]


@pytest.mark.slow
def test_moving_objects_with_a_third_of_the_landmarks_can_pull_em_refine():
    """A known weakness, kept visible: the lorry 16 m ahead holds 30-50 % of the landmarks (at
    50 % and more it is the majority and every selector follows it, PnP included), and
    em-refine locks on it with some seeds, where the wrong motion has more inliers than the
    true one (README, "Row test"; 16 of seeds 0-39 lock, 3 and 4 of 0-5). The test
    xfails while that holds and fails once every seed follows, so a fix is noticed. Slow
    (`-m slow`: a second 14-frame render, ~20 s of CPU), to keep the suite in its budget."""
    shares, runs, seq = _lorry_runs(16.0, LORRY_SEEDS)
    assert 0.3 <= np.mean(shares) <= 0.5, shares
    follows = [_follows_the_ground_truth(r, seq) for r in runs]
    locked = [s for s, ok in zip(LORRY_SEEDS, follows) if not ok]
    assert len(locked) < len(LORRY_SEEDS), "every seed locks on the lorry"
    if locked:
        pytest.xfail(f"em-refine locks on the lorry with seeds {locked} of {list(LORRY_SEEDS)}")
    pytest.fail("every seed follows the ground truth at 16 m: the weakness is fixed; make this "
                "test assert it")
