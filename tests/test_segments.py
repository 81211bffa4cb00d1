"""Table I's segment labelling (emse3_cli.metrics.segments): kinematics from motions, the rule, runs."""
from __future__ import annotations

import numpy as np
import pytest

from emse3_cli.geometry import quaternion as Q
from emse3_cli.metrics.segments import (LABELS, Segment, SegmentRule, label_frames, motion_profile,
                                segment_sigmas, segments_from_labels)

DT = 0.1


def _motions(speeds, yaw_rates_dps):
    """T_prev_curr per frame (frame 0 identity): forward speed (m/s), heading rate (deg/s)."""
    n = len(speeds)
    M = np.tile(np.eye(4), (n, 1, 1))
    for k in range(1, n):
        phi = np.array([0.0, np.radians(yaw_rates_dps[k]) * DT, 0.0])
        M[k, :3, :3] = Q.q_to_matrix(Q.rotvec_to_q(phi))
        M[k, 2, 3] = speeds[k] * DT
    return M


def _drive():
    """2 s standing, 3 s accelerating at 2 m/s², 3 s cruising at 6 m/s, 2 s cornering at
    20 deg/s, 2 s braking at -3 m/s² (to rest at the last frame): 120 frames at 10 Hz."""
    v, w = [], []
    for k in range(121):
        t = k * DT
        if t < 2.0:
            s = 0.0
        elif t < 5.0:
            s = 2.0 * (t - 2.0)
        elif t < 10.0:
            s = 6.0
        else:
            s = max(6.0 - 3.0 * (t - 10.0), 0.0)
        v.append(s)
        w.append(20.0 if 8.0 <= t < 10.0 else 0.0)
    return np.array(v), np.array(w)


def test_profile_recovers_speed_acceleration_and_heading_rate():
    v, w = _drive()
    p = motion_profile(_motions(v, w), np.arange(len(v)) * DT, window_s=1.0)
    assert np.isnan(p.speed[0]) and np.isnan(p.accel[0])
    assert np.allclose(p.speed[1:], v[1:], atol=1e-9)
    k = int(3.5 / DT)                         # mid-acceleration
    assert p.accel[k] == pytest.approx(2.0, abs=1e-6)
    assert p.speed_smooth[k] == pytest.approx(v[k], abs=1e-6)
    assert np.degrees(p.heading_rate[int(9.0 / DT)]) == pytest.approx(20.0, abs=1e-6)
    assert p.accel[int(7.0 / DT)] == pytest.approx(0.0, abs=1e-9)


def test_labels_and_segments_of_a_scripted_drive():
    v, w = _drive()
    rule = SegmentRule()
    lab = label_frames(motion_profile(_motions(v, w), np.arange(len(v)) * DT, rule.window_s), rule)
    assert lab[0] == "" and set(lab[1:]) <= set(LABELS)
    segs = segments_from_labels(lab, rule.min_frames)
    assert [s.label for s in segs] == ["standing", "accelerating", "cruising", "cornering",
                                       "braking"]
    assert segs[0].start == 1 and segs[-1].stop == len(v)
    assert all(a.stop == b.start for a, b in zip(segs, segs[1:]))   # cover every frame once
    acc = segs[1]
    assert abs(acc.start * DT - 2.0) <= 0.4 and abs(acc.stop * DT - 5.0) <= 0.4


def test_noise_does_not_cut_the_drive_into_single_frames():
    v, w = _drive()
    rng = np.random.default_rng(3)
    vn = v + rng.normal(0, 0.05, len(v)) * (v > 0)
    wn = w + rng.normal(0, 0.5, len(v))
    rule = SegmentRule()
    lab = label_frames(motion_profile(_motions(vn, wn), np.arange(len(v)) * DT, rule.window_s),
                       rule)
    segs = segments_from_labels(lab, rule.min_frames)
    assert all(len(s) >= rule.min_frames for s in segs)
    assert [s.label for s in segs][:4] == ["standing", "accelerating", "cruising", "cornering"]


def test_short_runs_merge_into_the_run_before():
    lab = np.array(["", "a", "a", "a", "b", "a", "a", "a", "c", "c", "c"])
    assert segments_from_labels(lab, 1) == [Segment("a", 1, 4), Segment("b", 4, 5),
                                            Segment("a", 5, 8), Segment("c", 8, 11)]
    assert segments_from_labels(lab, 2) == [Segment("a", 1, 8), Segment("c", 8, 11)]
    # the first run is short: it joins the run after it
    assert segments_from_labels(np.array(["", "x", "y", "y", "y"]), 2) == [Segment("y", 1, 5)]


def test_segment_sigmas_are_rms_of_used_frames_in_table_units():
    n = 6
    C = np.zeros((n, 6, 6))
    sig = np.array([0.001, 0.002, 0.003, 0.0001, 0.0002, 0.0003])   # m, m, m, rad, rad, rad
    for k in range(n):
        C[k] = np.diag((sig * (1 + k)) ** 2)
    use = np.array([False, True, True, False, True, True])
    segs = [Segment("a", 1, 3), Segment("b", 3, 4), Segment("c", 4, 6)]
    out = segment_sigmas(C, use, segs)
    rms = np.sqrt((2 ** 2 + 3 ** 2) / 2)
    assert np.allclose(out[0], np.r_[np.degrees(sig[3:]), 1e3 * sig[:3]] * rms)
    assert np.all(np.isnan(out[1]))                 # its only frame was bridged
    assert out[2, 3] == pytest.approx(1e3 * sig[0] * np.sqrt((5 ** 2 + 6 ** 2) / 2))


def test_rule_validation():
    with pytest.raises(ValueError, match="SegmentRule"):
        SegmentRule(window_s=0)
