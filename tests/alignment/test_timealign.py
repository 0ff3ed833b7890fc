import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.alignment.timealign import (
    estimate_offset,
    estimate_offset_between,
    match_frames,
    motion_signal,
    resample,
)
from kinect_eval.errors import CalibrationError
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import JointCentres, SkeletonRecording

NAMES = ("spine_base", "wrist_l", "wrist_r")


def _centres(t, p, names=NAMES):
    return JointCentres(names=tuple(names), time_s=np.asarray(t, float), positions_m=p)


# ------------------------------------------------------------------ resample
def test_resample_linear_is_exact():
    t = np.arange(0.0, 1.0001, 0.01)
    p = np.stack([np.stack([t, 2 * t + 1, -t], axis=1)] * 2, axis=1)  # (N, 2, 3) linear in t
    out = resample(_centres(t, p, ("a", "b")), np.array([0.0, 0.005, 0.333, 0.9999, 1.0]))
    q = out.time_s
    expect = np.stack([q, 2 * q + 1, -q], axis=1)
    np.testing.assert_allclose(out.positions_m[:, 0], expect, atol=1e-12)
    np.testing.assert_allclose(out.positions_m[:, 1], expect, atol=1e-12)
    assert out.names == ("a", "b")


def test_resample_nan_outside_span_and_across_gaps():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    p = np.zeros((5, 2, 3))
    p[:, :, 0] = t[:, None]
    p[2, 0] = np.nan  # joint 0 missing at t = 0.2
    p[3, 1, 2] = np.nan  # one coordinate of joint 1 missing at t = 0.3
    q = np.array([-0.01, 0.0, 0.15, 0.1, 0.25, 0.35, 0.4, 0.41])
    out = resample(_centres(t, p, ("a", "b")), q).positions_m
    # outside the span
    assert np.isnan(out[[0, 7]]).all()
    # joint 0: between 0.1 and 0.3 bridges the gap -> NaN; exactly on 0.1 keeps the sample
    assert np.isnan(out[2, 0]).all() and np.isnan(out[4, 0]).all()
    np.testing.assert_allclose(out[3, 0], [0.1, 0, 0])
    np.testing.assert_allclose(out[5, 0], [0.35, 0, 0])
    np.testing.assert_allclose(out[6, 0], [0.4, 0, 0])
    # joint 1: a NaN coordinate makes the whole joint NaN around t = 0.3, never partial
    assert np.isnan(out[4, 1]).all() and np.isnan(out[5, 1]).all()
    np.testing.assert_allclose(out[2, 1], [0.15, 0, 0])


def test_resample_rejects_unsorted_reference():
    t = np.array([0.0, 0.2, 0.1])
    with pytest.raises(CalibrationError, match="increasing"):
        resample(_centres(t, np.zeros((3, 3, 3))), np.array([0.05]))


# ------------------------------------------------------------------ match_frames
def test_match_frames_nearest_within_tolerance():
    ta = np.array([0.0, 0.1, 0.2, 0.3, 0.5])
    tb = np.array([0.004, 0.095, 0.13, 0.31, 0.7])
    idx, dt = match_frames(ta, tb, 0.012)
    np.testing.assert_array_equal(idx, [0, 1, -1, 3, -1])
    np.testing.assert_allclose(dt[[0, 1, 3]], [0.004, -0.005, 0.01], atol=1e-12)
    assert np.isnan(dt[[2, 4]]).all()


def test_match_frames_one_to_one():
    ta = np.array([0.0, 0.01, 0.02])
    tb = np.array([0.012])
    idx, _ = match_frames(ta, tb, 0.05)
    np.testing.assert_array_equal(idx, [0, 0, 0])
    idx, _ = match_frames(ta, tb, 0.05, one_to_one=True)
    np.testing.assert_array_equal(idx, [-1, 0, -1])


# ------------------------------------------------------------------ motion signal
def _smooth_motion(rng, t, n_joints=3, amp=0.15):
    """Non-periodic smooth motion: sums of sines with random frequencies and phases."""
    p = np.zeros((t.size, n_joints, 3))
    for j in range(n_joints):
        for c in range(3):
            for _ in range(4):
                f = rng.uniform(0.15, 1.2)
                p[:, j, c] += amp * rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * f * t
                                                                  + rng.uniform(0, 2 * np.pi))
    p += rng.normal(scale=0.3, size=(1, n_joints, 3))
    return p


def test_motion_signal_is_frame_invariant(rng):
    t = np.arange(0, 5, 1 / 30)
    p = _smooth_motion(rng, t)
    r = Rotation.random(random_state=7).as_matrix()
    q = p @ r.T + np.array([2.0, -1.0, 3.0])
    q_flip = q * np.array([-1.0, -1.0, 1.0])  # Kinect 2 axes vs Azure axes: a rotation by pi
    s0 = motion_signal(p, NAMES, t)
    np.testing.assert_allclose(motion_signal(q, NAMES, t), s0, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(motion_signal(q_flip, NAMES, t), s0, atol=1e-9, equal_nan=True)
    assert np.isfinite(s0[5:-5]).all() and (s0[5:-5] > 0).all()


def test_motion_signal_needs_a_joint():
    with pytest.raises(CalibrationError, match="motion signal"):
        motion_signal(np.zeros((10, 1, 3)), ["head"], np.arange(10.0))


# ------------------------------------------------------------------ offset
def _two_clocks(rng, offset_s, noise_m, static=False):
    """A reference at 100 Hz (mocap clock) and a camera at 30 Hz stamped on its own clock."""
    t_true = np.arange(0.0, 20.0, 0.01)
    p_true = _smooth_motion(rng, t_true)
    if static:
        p_true = np.repeat(p_true[:1], t_true.size, axis=0)
    ref_p = p_true + 0.002 * rng.standard_normal(p_true.shape)
    # camera samples at its own instants (phase not aligned with the mocap), mocap time 1..19 s
    t_cam_mocap = np.arange(1.0, 19.0, 1 / 30) + 0.0123
    cam_p = np.empty((t_cam_mocap.size, 3, 3))
    for j in range(3):
        for c in range(3):
            cam_p[:, j, c] = np.interp(t_cam_mocap, t_true, p_true[:, j, c])
    r = Rotation.random(random_state=11).as_matrix()
    cam_p = cam_p @ r.T + np.array([0.5, 1.0, 2.5])  # camera frame
    cam_p += noise_m * rng.standard_normal(cam_p.shape)
    return t_true, ref_p, t_cam_mocap + offset_s, cam_p


@pytest.mark.parametrize("offset", [0.0, 0.4321, -1.1])
def test_estimate_offset_recovers_known_offset_within_a_frame(rng, offset):
    t_ref, p_ref, t_cam, p_cam = _two_clocks(rng, offset, noise_m=0.01)
    sig_r = motion_signal(p_ref, NAMES, t_ref)
    sig_c = motion_signal(p_cam, NAMES, t_cam)
    est = estimate_offset(t_ref, sig_r, t_cam, sig_c, max_lag_s=2.0)
    assert est.trustworthy, est.reason
    assert abs(est.offset_s - offset) < 1 / 30
    assert est.quality > 0.8


def test_estimate_offset_sub_frame_refinement(rng):
    """Both at 30 Hz, the camera sampling 12.3 ms after the reference's instants: the
    parabolic refinement recovers the offset to a tenth of a frame, not to the nearest frame."""
    t = np.arange(0.0, 20.0, 1 / 30)
    p = _smooth_motion(rng, t)
    tc = np.arange(1.0, 19.0, 1 / 30) + 0.0123
    pc = np.stack([np.stack([np.interp(tc, t, p[:, j, c]) for c in range(3)], axis=-1)
                   for j in range(3)], axis=1)
    est = estimate_offset(t, motion_signal(p, NAMES, t), tc + 0.3, motion_signal(pc, NAMES, tc))
    assert est.trustworthy, est.reason
    assert abs(est.offset_s - 0.3) < 0.1 / 30


def test_estimate_offset_between_recordings(rng):
    offset = 0.777
    t_ref, p_ref, t_cam, p_cam = _two_clocks(rng, offset, noise_m=0.01)
    layout = load_layout("kinect2_25")
    pos = np.full((t_cam.size, layout.n_joints, 3), np.nan)
    for k, name in enumerate(NAMES):
        pos[:, layout.canonical_index(name)] = p_cam[:, k]
    rec = SkeletonRecording("kinect2", layout, t_cam, pos,
                            np.full(pos.shape[:2], 2, dtype=np.int8))
    est = estimate_offset_between(_centres(t_ref, p_ref), rec)
    assert est.trustworthy, est.reason
    assert abs(est.offset_s - offset) < 1 / 30


def test_static_trial_is_not_trusted(rng):
    t_ref, p_ref, t_cam, p_cam = _two_clocks(rng, 0.3, noise_m=0.005, static=True)
    est = estimate_offset(t_ref, motion_signal(p_ref, NAMES, t_ref),
                          t_cam, motion_signal(p_cam, NAMES, t_cam))
    assert not est.trustworthy
    assert "motion" in est.reason or "weak" in est.reason


def test_periodic_signal_is_ambiguous():
    # a pure periodic signal (period 0.5 s) within a 2 s search range: several equal peaks
    t = np.arange(0, 30, 0.01)
    s = 1.0 + np.sin(2 * np.pi * 2.0 * t)
    tc = np.arange(0, 30, 1 / 30)
    sc = 1.0 + np.sin(2 * np.pi * 2.0 * (tc - 0.1))
    est = estimate_offset(t, s, tc, sc, max_lag_s=2.0)
    assert not est.trustworthy
    assert "ambiguous" in est.reason


def test_estimate_offset_on_real_azure_recording(real_data, rng):
    """The real Azure recording against a second, synthetic viewpoint of it (rotated,
    translated, noisy, time shifted): the offset is recovered within a frame."""
    from kinect_eval.io.azure import load_azure_csv

    rec = load_azure_csv(real_data / "pymocapviewer" / "azure_positions.csv")
    r = Rotation.from_euler("y", 80, degrees=True).as_matrix()
    pos = rec.positions_m @ r.T + np.array([2.0, 0.0, 1.5])
    pos = pos + 0.01 * rng.standard_normal(pos.shape)
    offset = 0.2468
    other = dataclasses.replace(rec, positions_m=pos, time_s=rec.time_s + offset)
    est = estimate_offset_between(rec, other)
    assert est.trustworthy, est.reason
    assert abs(est.offset_s - offset) < 1 / 30


# ------------------------------------------------------------------ the search window
@pytest.mark.parametrize("true_offset", [0.31, 0.36, -0.33])
def test_offset_beyond_the_window_is_not_found(rng, true_offset):
    """+309.5 ms came back from a ±0.3 s window. A true offset beyond the window
    puts the best correlation on the window's edge: reported as not found, never an edge
    value (nor anything outside the window)."""
    t_ref, p_ref, t_cam, p_cam = _two_clocks(rng, true_offset, noise_m=0.005)
    est = estimate_offset(t_ref, motion_signal(p_ref, NAMES, t_ref),
                          t_cam, motion_signal(p_cam, NAMES, t_cam), max_lag_s=0.3)
    assert not est.found
    assert not est.trustworthy
    assert np.isnan(est.offset_s)
    assert "edge" in est.reason and "not found" in est.reason


@pytest.mark.parametrize("true_offset", [0.5, -0.45, 0.8])
def test_offset_far_beyond_the_window_is_never_trusted(rng, true_offset):
    """Far beyond the window the curve may have a weak interior bump: never trusted, and
    inside the window when reported."""
    t_ref, p_ref, t_cam, p_cam = _two_clocks(rng, true_offset, noise_m=0.005)
    est = estimate_offset(t_ref, motion_signal(p_ref, NAMES, t_ref),
                          t_cam, motion_signal(p_cam, NAMES, t_cam), max_lag_s=0.3)
    assert not est.trustworthy
    assert np.isnan(est.offset_s) or abs(est.offset_s) <= 0.3


def test_estimate_is_always_inside_its_window(rng):
    """Whatever the signals (random, unrelated, shifted), a found estimate and its interval
    lie within ±max_lag_s."""
    for _ in range(12):
        w = float(rng.uniform(0.1, 0.4))
        t = np.arange(0.0, 12.0, 1 / 30)
        s_ref = rng.standard_normal(t.size).cumsum()
        tc = np.arange(0.5, 11.5, 1 / 30) + rng.uniform(0, 1 / 30)
        s_cam = (np.interp(tc - rng.uniform(-0.6, 0.6), t, s_ref)
                 + rng.uniform(0, 3) * rng.standard_normal(tc.size))
        est = estimate_offset(t, s_ref, tc, s_cam, max_lag_s=w, n_boot=50)
        if est.found:
            assert -w <= est.offset_s <= w
            assert -w <= est.ci_low_s <= est.offset_s <= est.ci_high_s <= w
        else:
            assert np.isnan(est.offset_s) and not est.trustworthy


def test_offset_just_inside_the_window_is_found(rng):
    t_ref, p_ref, t_cam, p_cam = _two_clocks(rng, 0.26, noise_m=0.005)
    est = estimate_offset(t_ref, motion_signal(p_ref, NAMES, t_ref),
                          t_cam, motion_signal(p_cam, NAMES, t_cam), max_lag_s=0.3)
    assert est.found and est.trustworthy, est.reason
    assert abs(est.offset_s - 0.26) < 0.005
