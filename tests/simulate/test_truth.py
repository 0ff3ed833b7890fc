"""The true skeleton and its motion: rigid bones, feet on the floor, rest at both ends."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.segments import segment_lengths
from kinect_eval.simulate.anthropometry import RATIOS, make_subject
from kinect_eval.simulate.noise import lowpass_noise, stream
from kinect_eval.simulate.truth import TASKS, TRUTH_JOINTS, make_timing, pose_at


def _trial(task: str, seed: int = 3):
    sub = make_subject(stream(seed, "subject"))
    tm = make_timing(task, stream(seed, "timing", task), repetitions=3, repetition_s=2.5,
                     repetition_sd=0.1, amplitude_sd=0.1, rest_start_s=2.0, rest_end_s=2.0,
                     ramp_s=1.0 if task == "waving" else 0.0)
    t = np.arange(0, tm.duration_s, 1 / 60)
    return sub, tm, pose_at(sub, tm, t)


def test_subject_follows_the_ratios_and_the_seed() -> None:
    a = make_subject(stream(1, "subject"), proportion_sd=0.0, asymmetry_sd=0.0)
    for k, r in RATIOS.items():
        assert a.lengths[k] == pytest.approx(r * a.stature_m)
    b = make_subject(stream(2, "subject"))
    assert a.stature_m != b.stature_m
    c = make_subject(stream(1, "subject"))
    d = make_subject(stream(1, "subject"))
    assert c == d


@pytest.mark.parametrize("task", TASKS)
def test_bones_are_rigid_and_the_knee_rolls_back(task: str) -> None:
    sub, _, pose = _trial(task)
    lengths = segment_lengths(pose.joints_m, TRUTH_JOINTS)
    for seg in ("upper_arm_l", "forearm_r", "lower_leg_r", "foot_l", "hip_r"):
        assert np.ptp(lengths[seg]) < 1e-9, seg
    assert lengths["lower_leg_l"].mean() == pytest.approx(sub.length("shank", "l"), abs=1e-3)
    if task in ("squat", "stepping"):
        # the knee centre rolls back (posterior, in the thigh frame) with flexion
        rel = np.einsum("nji,nj->ni", pose.frames["thigh_l"],
                        pose.joint("knee_l") - pose.joint("hip_l"))
        flexed = np.argmax(pose.channels["knee_l"])
        assert rel[0, 0] - rel[flexed, 0] > 0.01


def test_squat_keeps_the_feet_on_the_floor_and_goes_down() -> None:
    _, tm, pose = _trial("squat")
    for j in ("ankle_l", "ankle_r", "foot_l", "foot_r"):
        p = pose.joint(j)
        assert np.ptp(p[:, 2]) < 0.003, j
        assert np.ptp(p[:, 0]) < 0.015, j
    sb = pose.joint("spine_base")
    assert sb[:, 2].min() < sb[0, 2] - 0.25          # deep squat
    low = np.argmin(sb[:, 2])
    assert sb[low, 0] < sb[0, 0] - 0.05              # pelvis goes back, not forward
    wr = pose.joint("wrist_r")
    assert np.abs(wr[low, 1]) > 0.6                  # arms extended laterally


def test_stepping_lifts_one_foot_at_a_time() -> None:
    _, _, pose = _trial("stepping")
    zl, zr = pose.joint("ankle_l")[:, 2], pose.joint("ankle_r")[:, 2]
    ground = min(zl.min(), zr.min())
    assert zl.max() - ground > 0.15 and zr.max() - ground > 0.15
    assert np.all(np.minimum(zl, zr) - ground < 0.01)   # one foot always on the floor


def test_trials_start_and_end_at_rest_facing_plus_x() -> None:
    for task in TASKS:
        _, tm, pose = _trial(task)
        n0 = int(1.0 * 60)
        for block in (slice(0, n0), slice(-n0, None)):
            w = pose.joint("wrist_l")[block]
            assert np.ptp(w, axis=0).max() < 0.03, task      # still (sway only)
            assert (pose.joint("wrist_l")[block, 2] < pose.joint("hip_l")[block, 2]).all()
        fwd = pose.frames["pelvis"][:, :2, 0]
        heading = np.degrees(np.arctan2(fwd[:, 1], fwd[:, 0]))
        assert np.abs(heading).max() < 10.0, task
        # left is +Y, up is +Z
        assert (pose.joint("hip_l")[:, 1] > pose.joint("hip_r")[:, 1]).all()
        assert (pose.joint("head")[:, 2] > pose.joint("neck")[:, 2]).all()


def test_waving_raises_the_hands_above_the_head() -> None:
    _, _, pose = _trial("waving")
    assert (pose.joint("wrist_l")[:, 2] > pose.joint("head")[:, 2]).mean() > 0.3


def test_duration_cap_keeps_whole_repetitions() -> None:
    tm = make_timing("tilt", stream(0, "t"), repetitions=10, repetition_s=3.0,
                     repetition_sd=0.1, amplitude_sd=0.1, rest_start_s=2.0, rest_end_s=2.0,
                     duration_s=12.0)
    assert 1 <= tm.n_repetitions < 10
    assert tm.duration_s <= 12.0 + 1.0


def test_lowpass_noise_is_unit_variance_smooth_and_seeded() -> None:
    x = lowpass_noise(np.random.default_rng(0), (40000, 2), 15.0)
    assert x.std(axis=0) == pytest.approx([1.0, 1.0], abs=0.08)
    assert np.diff(x, 2, axis=0).std() < 0.06          # smooth: tiny second differences
    y = lowpass_noise(np.random.default_rng(0), (40000, 2), 15.0)
    assert np.array_equal(x, y)
    assert not np.array_equal(stream(0, "a").random(3), stream(0, "b").random(3))
