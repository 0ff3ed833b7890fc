"""Clock offsets on short, single-repetition episodes (2-3 s: one squat, one step, one arm
raise), each device's stream cut on its own (stress profile ``short_episodes``)."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.alignment.timealign import (
    ANGLE_CHANNELS,
    FEATURE_CHANNELS,
    estimate_offset_between,
    motion_features,
)
from kinect_eval.recordings import JointCentres, SkeletonRecording

FRAME_S = 1 / 30


@pytest.fixture(scope="module")
def episodes():
    """Seeds 1 and 2 of the profile in memory: per trial the true joint centres at the mocap
    instants (the reference) and every camera's recording with its true offset."""
    from kinect_eval.simulate.protocol import load_simulation_protocol
    from kinect_eval.simulate.recordings import simulate_arrays
    from kinect_eval.simulate.truth import TRUTH_JOINTS

    proto = load_simulation_protocol("colombel2020", "short_episodes")
    out = []
    for seed in (1, 2):
        for tr in simulate_arrays(proto, seed, with_markers=False).trials:
            ref = JointCentres(names=tuple(TRUTH_JOINTS), time_s=tr.mocap_time_s,
                               positions_m=tr.truth.joints_m, frame="mocap", source="truth")
            for s in proto.sensors:
                ct = tr.cameras[s.id]
                rec = SkeletonRecording(sensor_model=s.model, layout=ct.layout,
                                        time_s=ct.time_s, positions_m=ct.positions_m,
                                        state=ct.state,
                                        has_state=proto.models[s.model].has_state)
                out.append((tr.timing, s.id, ref, rec, ct.offset_s))
    return out


def test_the_profile_makes_short_single_repetition_episodes(episodes):
    offsets = [e[4] for e in episodes]
    for timing, *_ in episodes:
        assert timing.n_repetitions == 1 and 2.0 <= timing.duration_s <= 3.2
    assert max(np.abs(offsets)) <= 0.5 and max(np.abs(offsets)) > 0.3  # some beyond ±0.3 s


def test_offsets_up_to_a_widened_window_are_found_and_trusted_ones_are_right(episodes):
    """Within ±0.6 s (the protocol's ±0.3 s widened, as --max-offset-s does) every offset is
    found; nearly all are within a frame, and every trusted one is."""
    errs, trusted = [], []
    for _timing, _sid, ref, rec, true_s in episodes:
        est = estimate_offset_between(ref, rec, max_lag_s=0.6)
        assert est.found, est.reason
        assert est.ci_low_s <= est.offset_s <= est.ci_high_s
        errs.append(abs(est.offset_s - true_s))
        if est.trustworthy:
            trusted.append(abs(est.offset_s - true_s))
    errs_a = np.array(errs)
    assert np.mean(errs_a <= FRAME_S) >= 0.95, np.sort(errs_a)[-5:]
    assert len(trusted) >= 0.2 * len(errs)
    assert max(trusted) <= FRAME_S


def test_an_offset_beyond_the_window_is_not_found_and_the_reason_says_widen(episodes):
    beyond = [e for e in episodes if 0.35 < abs(e[4]) < 0.5]
    assert beyond
    for _timing, _sid, ref, rec, true_s in beyond:
        est = estimate_offset_between(ref, rec, max_lag_s=0.3)
        if est.found:  # an interior bump: never trusted
            assert not est.trustworthy
            continue
        assert "widen it" in est.reason and "--max-offset-s" in est.reason
        wide = estimate_offset_between(ref, rec, max_lag_s=0.6)
        assert wide.found and abs(wide.offset_s - true_s) <= 2 * FRAME_S


def test_a_window_the_episode_cannot_fill_says_so(episodes):
    _timing, _sid, ref, rec, _ = episodes[0]
    span = float(rec.time_s[-1] - rec.time_s[0])
    est = estimate_offset_between(ref, rec, max_lag_s=5.0)
    if not est.found:
        assert "cannot help" in est.reason or "overlap" in est.reason, est.reason
    assert span < 5.0


def _leg(knee_deg: np.ndarray, elbow_deg: np.ndarray, hip_deg: np.ndarray
         ) -> tuple[np.ndarray, list[str]]:
    """A skeleton (N, J, 3) whose knee, elbow and hip-to-trunk angles are given (degrees,
    the same on both sides), built in the sagittal plane (y up, z forward) with random
    segment lengths; the trunk is vertical."""
    n = knee_deg.size
    names = ["spine_base", "neck", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r",
             "shoulder_l", "elbow_l", "wrist_l", "shoulder_r", "elbow_r", "wrist_r",
             "head"]
    p = np.zeros((n, len(names), 3))
    p[:, 1] = [0.0, 0.5, 0.0]
    p[:, 14] = [0.0, 0.7, 0.0]
    for side, x in ((0, 0.1), (1, -0.1)):
        hip = np.array([x, -0.05, 0.0])
        # thigh at hip_deg from the trunk's up direction: from straight down, forward
        th = np.radians(180.0 - hip_deg)
        knee = hip + 0.42 * np.stack([np.zeros(n), -np.cos(th), np.sin(th)], axis=1)
        # shank: the angle at the knee between (hip - knee) and (ankle - knee) is knee_deg
        up = (hip - knee) / 0.42
        ang = np.radians(knee_deg)
        rot = np.stack([np.zeros(n), up[:, 1] * np.cos(ang) - up[:, 2] * np.sin(ang),
                        up[:, 1] * np.sin(ang) + up[:, 2] * np.cos(ang)], axis=1)
        ankle = knee + 0.40 * rot
        j = 2 + 3 * side
        p[:, j], p[:, j + 1], p[:, j + 2] = hip, knee, ankle
        sh = np.array([x * 1.8, 0.45, 0.0])
        el = sh + [0.0, -0.30, 0.0]
        a = np.radians(elbow_deg)
        wr = el[None] + 0.25 * np.stack([np.zeros(n), np.cos(a), -np.sin(a)], axis=1)
        k = 8 + 3 * side
        p[:, k], p[:, k + 1], p[:, k + 2] = sh, el, wr
    return p, names


def test_angle_channels_are_the_joint_angles():
    """Constructed joint angles (degrees, both sides) come back in the angle channels
    (radians, left + right) and their speeds."""
    t = np.arange(90) / 30.0
    knee = 180.0 - 60.0 * np.sin(np.pi * t / 3.0) ** 2
    elbow = 170.0 - 80.0 * np.sin(np.pi * t / 3.0)
    hip = 170.0 - 50.0 * np.sin(np.pi * t / 3.0) ** 2
    p, names = _leg(knee, elbow, hip)
    f, chans = motion_features(p, names, t, smooth_s=2 / 30, angles=True)  # a frame each side
    def median3(x: np.ndarray) -> np.ndarray:  # the channels' running median, 3 samples
        pad = np.r_[np.nan, x, np.nan]  # NaN neighbours ignored, a NaN sample kept
        return np.array([np.nan if np.isnan(x[i]) else np.nanmedian(pad[i:i + 3])
                         for i in range(x.size)])

    for name, want in (("angle:knees", knee), ("angle:elbows", elbow), ("angle:hips", hip)):
        got = f[:, chans.index(name)]
        assert np.isfinite(got).all()
        np.testing.assert_allclose(got, median3(2 * np.radians(want)), atol=1e-9)
    speed = f[:, chans.index("angspeed:knees")]
    a = np.radians(knee)
    central = np.r_[np.nan, np.abs(a[2:] - a[:-2]) / (t[2:] - t[:-2]), np.nan]
    np.testing.assert_allclose(speed, median3(2 * central), atol=1e-9, equal_nan=True)
    assert {c[0] for c in ANGLE_CHANNELS} >= {"angle:knees", "angle:elbows", "angle:hips"}
    assert chans[:len(FEATURE_CHANNELS)] == tuple(c[0] for c in FEATURE_CHANNELS)
    _, plain = motion_features(p, names, t)
    assert plain == tuple(c[0] for c in FEATURE_CHANNELS if all(j in names for j in c[2]))


def test_angle_channels_ignore_a_left_right_swap():
    t = np.arange(60) / 30.0
    p, names = _leg(150 + 20 * np.sin(t), 120 + 30 * np.cos(t), 160 - 10 * np.sin(t))
    p[:, names.index("knee_l"), 0] += 0.02  # the sides differ a little
    swap = p.copy()
    for a, b in (("hip_l", "hip_r"), ("knee_l", "knee_r"), ("ankle_l", "ankle_r"),
                 ("shoulder_l", "shoulder_r"), ("elbow_l", "elbow_r"),
                 ("wrist_l", "wrist_r")):
        swap[:, [names.index(a), names.index(b)]] = p[:, [names.index(b), names.index(a)]]
    f, chans = motion_features(p, names, t, angles=True)
    g, _ = motion_features(swap, names, t, angles=True)
    for c in ("angle:knees", "angle:elbows", "angle:hips", "angspeed:knees"):
        np.testing.assert_allclose(f[:, chans.index(c)], g[:, chans.index(c)], equal_nan=True)
