import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.alignment.calibration import (
    apply_transform,
    calibrate_pooled,
    calibrate_skeletons,
    invert_transform,
    median_rule_weights,
    register_to_reference,
    rotation_angle,
    skeleton_pairs,
    weighted_procrustes,
)
from kinect_eval.errors import CalibrationError
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import JointCentres, SkeletonRecording

R_TRUE = Rotation.from_euler("xyz", [12.0, -80.0, 4.0], degrees=True).as_matrix()
T_TRUE = np.array([2.4, 0.15, 1.9])


# ------------------------------------------------------------------ Procrustes
def test_procrustes_recovers_known_transform_exactly(rng):
    b = rng.normal(size=(40, 3))
    a = apply_transform(b, R_TRUE, T_TRUE)
    r, t = weighted_procrustes(a, b, np.ones(40))
    np.testing.assert_allclose(r, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(t, T_TRUE, atol=1e-9)
    # (N, J, 3) input with non-uniform weights gives the same exact answer
    r2, t2 = weighted_procrustes(a.reshape(8, 5, 3), b.reshape(8, 5, 3),
                                 rng.uniform(0.1, 3.0, size=(8, 5)))
    np.testing.assert_allclose(r2, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(t2, T_TRUE, atol=1e-9)


def test_procrustes_with_outliers_when_weighted(rng):
    b = rng.normal(size=(60, 3))
    a = apply_transform(b, R_TRUE, T_TRUE)
    bad = rng.choice(60, 12, replace=False)
    a[bad] += rng.normal(scale=0.5, size=(12, 3))
    w = np.ones(60)
    w[bad] = 0.0
    r, t = weighted_procrustes(a, b, w)
    np.testing.assert_allclose(r, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(t, T_TRUE, atol=1e-9)
    r_unw, _ = weighted_procrustes(a, b, None)
    assert rotation_angle(r_unw.T @ R_TRUE) > 1e-3  # the outliers do spoil an unweighted fit


def test_procrustes_ignores_nan_rows(rng):
    b = rng.normal(size=(20, 3))
    a = apply_transform(b, R_TRUE, T_TRUE)
    a[3] = np.nan
    b[7, 1] = np.nan
    r, t = weighted_procrustes(a, b, np.ones(20))
    np.testing.assert_allclose(r, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(t, T_TRUE, atol=1e-9)


def test_procrustes_reflection_case_gives_a_rotation():
    # Planar points mirrored in y: the SVD alone proposes the reflection diag(1, -1, 1);
    # the best proper rotation maps them exactly: 180 degrees about x.
    b = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 3, 0], [-1, 2, 0]], dtype=float)
    a = b * np.array([1.0, -1.0, 1.0])
    r, t = weighted_procrustes(a, b, np.ones(5))
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r, np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    np.testing.assert_allclose(apply_transform(b, r, t), a, atol=1e-12)
    # a general 3-D reflection: still a proper rotation, orthonormal
    rng = np.random.default_rng(0)
    b3 = rng.normal(size=(30, 3))
    r3, _ = weighted_procrustes(-b3, b3, None)
    assert np.linalg.det(r3) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r3.T @ r3, np.eye(3), atol=1e-12)


def test_procrustes_degenerate_inputs():
    b = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=float)
    with pytest.raises(CalibrationError, match="undetermined"):
        weighted_procrustes(b + 1.0, b, None)
    with pytest.raises(CalibrationError, match="at least 3"):
        weighted_procrustes(b, b, np.array([1.0, 1.0, 0.0, 0.0]))


def test_invert_transform():
    ri, ti = invert_transform(R_TRUE, T_TRUE)
    p = np.array([[0.3, -0.2, 1.0]])
    np.testing.assert_allclose(apply_transform(apply_transform(p, R_TRUE, T_TRUE), ri, ti), p)


# ------------------------------------------------------------------ skeleton recordings
def _moving_body(rng, layout, n, rate=30.0):
    """Every SDK joint of ``layout``: a body-sized cloud moving smoothly (metres, frame A)."""
    j = layout.n_joints
    base = rng.normal(scale=[0.25, 0.45, 0.12], size=(j, 3)) + np.array([0.0, 0.0, 2.5])
    t = np.arange(n) / rate
    f = rng.uniform(0.2, 1.0, size=(j, 3))
    ph = rng.uniform(0, 2 * np.pi, size=(j, 3))
    p = base[None] + 0.12 * np.sin(2 * np.pi * f[None] * t[:, None, None] + ph[None])
    return t, p


def _rec(layout, t, p, state=None):
    model = layout.sensor_model
    if state is None:
        state = np.full(p.shape[:2], 2, dtype=np.int8)
    return SkeletonRecording(model, layout, np.asarray(t, float), p, state)


def _pair(rng, layout_name="kinect2_25", n=200, offset=0.0, noise=0.0):
    lay = load_layout(layout_name)
    t, pa = _moving_body(rng, lay, n)
    pb = apply_transform(pa, *invert_transform(R_TRUE, T_TRUE))  # p_B = R^T (p_A - t)
    if noise:
        pb = pb + noise * rng.standard_normal(pb.shape)
    return _rec(lay, t, pa), _rec(lay, t + offset, pb)


def test_calibrate_skeletons_exact_and_converged(rng):
    a, b = _pair(rng, offset=0.35)
    res = calibrate_skeletons(a, b, time_offset_b_s=0.35)
    np.testing.assert_allclose(res.rotation, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(res.translation_m, T_TRUE, atol=1e-9)
    assert res.residual_mm < 1e-6
    assert res.weighting == "state"
    assert res.frames_used == 200
    assert res.converged and res.converged_after_frames is not None
    assert res.converged_after_frames <= 200 - 30
    assert res.history.shape[1] == 3 and res.history.shape[0] == 199
    np.testing.assert_allclose(res.apply(b.positions_m), a.positions_m, atol=1e-9)


def test_kinect2_tracking_state_rejects_inferred_outliers(rng):
    a, b = _pair(rng)
    pb = b.positions_m.copy()
    st = b.state.copy()
    mask = rng.random(st.shape) < 0.15
    pb[mask] += rng.normal(scale=0.3, size=(int(mask.sum()), 3))
    st[mask] = 1  # Inferred
    b2 = dataclasses.replace(b, positions_m=pb, state=st)
    res = calibrate_skeletons(a, b2)
    np.testing.assert_allclose(res.rotation, R_TRUE, atol=1e-9)
    np.testing.assert_allclose(res.translation_m, T_TRUE, atol=1e-9)
    bad = calibrate_skeletons(a, b2, weighting="all", reject_k=None)
    assert rotation_angle(bad.rotation.T @ R_TRUE) > 1e-3


def test_azure_median_rule_is_robust_to_outliers(rng):
    a, b = _pair(rng, "azure_32", n=300, noise=0.005)
    pb = b.positions_m.copy()
    mask = rng.random(pb.shape[:2]) < 0.1
    pb[mask] += rng.normal(scale=0.3, size=(int(mask.sum()), 3))
    b2 = dataclasses.replace(b, positions_m=pb)
    res = calibrate_skeletons(a, b2)  # median rule, then outlier rejection
    assert res.weighting == "median"
    err = np.degrees(rotation_angle(res.rotation.T @ R_TRUE))
    assert err < 0.1
    assert np.linalg.norm(res.translation_m - T_TRUE) < 0.003
    # the median rule alone keeps few outliers, but those it keeps (displaced tangentially to
    # the spine base) bias the rotation: the rejection pass is what makes it robust
    paper = calibrate_skeletons(a, b2, reject_k=None)
    plain = calibrate_skeletons(a, b2, weighting="all", reject_k=None)
    err_paper = np.degrees(rotation_angle(paper.rotation.T @ R_TRUE))
    err_plain = np.degrees(rotation_angle(plain.rotation.T @ R_TRUE))
    assert err_paper > 3 * err
    assert err_plain > 3 * err
    # residual over the weighted points is about the noise (5 mm per coordinate)
    assert res.residual_weighted_mm < 12.0
    assert res.points_used < paper.points_used


def test_median_rule_keeps_half_best_agreeing():
    names = ["spine_base", "a", "b", "c", "d"]
    pa = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]]], dtype=float)
    pb = pa.copy()
    pb[0, 1] *= 1.5  # distance 1.5 vs 1
    pb[0, 3] *= 1.1  # 1.1 vs 1
    pb[0, 4] *= 1.01
    w = median_rule_weights(pa, pb, names)
    np.testing.assert_array_equal(w, [[0, 0, 1, 0, 1]])  # spine base: the anchor, not a candidate


def test_b_to_a_and_a_to_b_are_inverse(rng):
    a, b = _pair(rng, "azure_32", n=300, noise=0.01)
    ab = calibrate_skeletons(a, b)
    ba = calibrate_skeletons(b, a)
    comp_r = ab.rotation @ ba.rotation
    comp_t = ab.rotation @ ba.translation_m + ab.translation_m
    assert np.degrees(rotation_angle(comp_r)) < 0.05
    assert np.linalg.norm(comp_t) < 0.002
    inv_r, inv_t = ab.inverse()
    np.testing.assert_allclose(inv_r, ba.rotation, atol=2e-3)
    np.testing.assert_allclose(inv_t, ba.translation_m, atol=3e-3)


def test_not_converged_when_tolerance_unreachable(rng):
    a, b = _pair(rng, n=100, noise=0.01)
    res = calibrate_skeletons(a, b, tol=1e-12)
    assert not res.converged and res.converged_after_frames is None
    assert res.frames_used == 100


def test_stop_when_converged_uses_fewer_frames(rng):
    a, b = _pair(rng, n=400, noise=0.005)
    res = calibrate_skeletons(a, b, stop_when_converged=True, tol=1e-3, window=20)
    assert res.converged
    assert res.frames_used < 400
    assert res.frames_used == res.converged_after_frames + 20


def test_wrong_time_offset_leaves_too_few_frames(rng):
    a, b = _pair(rng, n=100, offset=10.0)
    with pytest.raises(CalibrationError, match="too few matched frames"):
        calibrate_skeletons(a, b)
    res = calibrate_skeletons(a, b, time_offset_b_s=10.0)
    np.testing.assert_allclose(res.rotation, R_TRUE, atol=1e-9)


def test_no_common_joints(rng):
    a, b = _pair(rng, n=50)
    with pytest.raises(CalibrationError, match="share 2 joint"):
        calibrate_skeletons(a, b, joints=["spine_base", "neck", "no_such_joint"])


def test_static_collinear_pose_is_undetermined(rng):
    lay = load_layout("azure_32")
    n = 60
    line = np.zeros((lay.n_joints, 3))
    line[:, 1] = np.linspace(-0.9, 0.8, lay.n_joints)  # every joint on a vertical line
    pa = np.repeat(line[None], n, axis=0) + np.array([0.0, 0.0, 2.5])
    pb = apply_transform(pa, *invert_transform(R_TRUE, T_TRUE))
    t = np.arange(n) / 30
    with pytest.raises(CalibrationError, match="undetermined"):
        calibrate_skeletons(_rec(lay, t, pa), _rec(lay, t, pb))


def test_register_to_reference_resamples_mocap(rng):
    """Camera at 30 Hz on its own clock, mocap at 120 Hz: p_mocap = R p_cam + t."""
    lay = load_layout("kinect2_25")
    names = ("spine_base", "neck", "head", "shoulder_l", "shoulder_r", "elbow_l", "elbow_r",
             "wrist_l", "wrist_r", "hip_l", "hip_r", "knee_l", "knee_r")
    t_m = np.arange(0, 8, 1 / 120)
    base = rng.normal(scale=[0.25, 0.45, 0.12], size=(len(names), 3))
    f = rng.uniform(0.1, 0.4, size=(len(names), 3))
    ph = rng.uniform(0, 2 * np.pi, size=(len(names), 3))

    def body(tt):
        return base[None] + 0.1 * np.sin(2 * np.pi * f[None] * tt[:, None, None] + ph[None])

    ref = JointCentres(names=names, time_s=t_m, positions_m=body(t_m))
    offset = 3.21
    t_cam_mocap = np.arange(0.5, 7.5, 1 / 30) + 0.004
    p_cam = np.full((t_cam_mocap.size, lay.n_joints, 3), np.nan)
    truth = apply_transform(body(t_cam_mocap), *invert_transform(R_TRUE, T_TRUE))
    for k, nm in enumerate(names):
        p_cam[:, lay.canonical_index(nm)] = truth[:, k]
    state = np.where(np.isfinite(p_cam).all(axis=2), 2, 0).astype(np.int8)
    rec = _rec(lay, t_cam_mocap + offset, p_cam, state)
    res = register_to_reference(rec, ref, time_offset_s=offset)
    # only linear-interpolation error of slow motion remains (sub-millimetre)
    assert np.degrees(rotation_angle(res.rotation.T @ R_TRUE)) < 0.01
    assert np.linalg.norm(res.translation_m - T_TRUE) < 5e-4
    assert res.residual_mm < 0.5
    assert set(res.joints) == set(names)
    with pytest.raises(CalibrationError, match="too few camera frames"):
        register_to_reference(rec, ref, time_offset_s=-5.0)


# ------------------------------------------------------------------ interpolated matching
def test_interpolate_frames_is_linear_never_bridges_a_gap_and_keeps_the_worse_state():
    from kinect_eval.alignment.calibration import interpolate_frames

    t = np.array([0.0, 1 / 30, 2 / 30, 6 / 30, 7 / 30])  # frames 3-5 lost
    p = np.zeros((5, 2, 3))
    p[:, 0, 0] = t * 3.0  # joint 0 moves at 3 m/s along x
    p[:, 1, 1] = 1.0
    p[1, 1] = np.nan
    trk = np.ones((5, 2), dtype=bool)
    trk[2, 0] = False
    q = np.array([0.5 / 30, 1.5 / 30, 4 / 30, 6 / 30, 7 / 30 + 1e-9, 8 / 30])
    out, tr, inside = interpolate_frames(t, p, trk, q, max_gap_s=2.5 / 30)
    np.testing.assert_array_equal(inside, [True, True, False, True, True, False])
    np.testing.assert_allclose(out[[0, 1, 3, 4], 0, 0], 3.0 * np.array([0.5, 1.5, 6, 7]) / 30)
    assert np.isnan(out[0, 1]).all() and np.isnan(out[1, 1]).all()  # a NaN neighbour
    assert tr[0, 0] and not tr[1, 0]  # frame 2 not tracked: its interval is not
    assert np.isnan(out[2]).all() and np.isnan(out[5]).all()


def test_calibrate_skeletons_interpolates_a_sub_frame_offset(rng):
    """B samples half a frame after A: interpolating B at A's frames recovers R, t from
    noise-free moving joints much better than pairing nearest frames."""
    lay = load_layout("kinect2_25")
    t = np.arange(150) / 30.0
    base = rng.normal(scale=[0.25, 0.45, 0.12], size=(lay.n_joints, 3)) + [0.0, 0.0, 2.5]
    f = rng.uniform(0.3, 1.0, size=(lay.n_joints, 3))

    def pose(tt):
        return base[None] + 0.15 * np.sin(2 * np.pi * f[None] * tt[:, None, None])

    r = Rotation.from_euler("y", 70, degrees=True).as_matrix()
    tr = np.array([1.0, 0.1, 2.0])
    tb = t + 1 / 60
    st = np.full((t.size, lay.n_joints), 2, dtype=np.int8)
    a = SkeletonRecording("kinect2", lay, t, pose(t), st)
    b = SkeletonRecording("kinect2", lay, tb + 0.2,
                          apply_transform(pose(tb), *invert_transform(r, tr)), st.copy())
    interp = calibrate_skeletons(a, b, time_offset_b_s=0.2)
    nearest = calibrate_skeletons(a, b, time_offset_b_s=0.2, match="nearest")
    assert interp.residual_mm < 0.25 * nearest.residual_mm
    assert np.degrees(rotation_angle(interp.rotation.T @ r)) < 0.5 * np.degrees(
        rotation_angle(nearest.rotation.T @ r)) + 1e-6


# ------------------------------------------------------------------ pooled over trials
def test_pooled_calibration_is_exact_on_noise_free_trials(rng):
    pairs = []
    for n in (60, 90):
        a, b = _pair(rng, n=n, offset=0.2)
        pairs.append(skeleton_pairs(a, b, time_offset_b_s=0.2).compact())
    assert pairs[0].pos_a_m.dtype == np.float32 and pairs[0].n_frames == 60
    res = calibrate_pooled(pairs)
    assert res.frames_used == 150
    # float32 storage: exact to its rounding (~1e-7 of 2.5 m)
    np.testing.assert_allclose(res.rotation, R_TRUE, atol=1e-6)
    np.testing.assert_allclose(res.translation_m, T_TRUE, atol=2e-6)


def test_pooling_rescues_a_trial_that_calibrates_poorly_on_its_own(rng):
    """Trial 2 barely moves and is short: on its own its rotation is poorly determined;
    pooled with a long trial of the same static cameras, it is as good as the long one."""
    lay = load_layout("kinect2_25")

    def trial(n, motion_m, noise_m):
        t, pa = _moving_body(rng, lay, n)
        mean = pa.mean(axis=0, keepdims=True)
        pa = mean + motion_m / 0.12 * (pa - mean)
        pb = apply_transform(pa, *invert_transform(R_TRUE, T_TRUE))
        pb = pb + noise_m * rng.standard_normal(pb.shape)
        return skeleton_pairs(_rec(lay, t, pa), _rec(lay, t, pb))

    def err_deg(res):
        return np.degrees(rotation_angle(res.rotation.T @ R_TRUE))

    long_, short = trial(300, 0.12, 0.01), trial(12, 0.01, 0.04)
    alone_long = calibrate_pooled([long_])
    alone_short = calibrate_pooled([short])
    pooled = calibrate_pooled([long_, short])
    assert err_deg(alone_short) > 3 * err_deg(alone_long)
    assert err_deg(pooled) < 0.5 * err_deg(alone_short)
    assert err_deg(pooled) < 1.5 * err_deg(alone_long)


def test_pooling_refuses_nothing_and_different_joints(rng):
    with pytest.raises(CalibrationError, match="no recordings"):
        calibrate_pooled([])
    a, b = _pair(rng, n=40)
    p = skeleton_pairs(a, b)
    q = skeleton_pairs(a, b, joints=list(p.joints[:5]))
    with pytest.raises(CalibrationError, match="different joints"):
        calibrate_pooled([p, q])
