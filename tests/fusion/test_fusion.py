"""Fusion of several skeleton streams: recovery, fusion gain, drop-outs, heuristics, gating,
smoothing, configuration and the stream builder."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.errors import FusionError, KinectEvalError
from kinect_eval.fusion import ekf
from kinect_eval.fusion.engine import (
    DEFAULT_VARIANTS,
    FUSED_JOINTS,
    FusionConfig,
    SensorStream,
    Variant,
    fuse,
    load_model,
    make_stream,
    parse_variant,
)
from kinect_eval.io.resources import load_layout
from kinect_eval.joints import SEGMENTS
from kinect_eval.recordings import SkeletonRecording

RATE = 30.0


@pytest.fixture(scope="module")
def model():
    return load_model()


def trajectory(model, n_frames, seed=0, amp=0.3):
    """A smooth synthetic motion made by the model itself: ``t``, ``x`` (N, 46), points."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / RATE
    x = np.tile(model.default_x, (n_frames, 1))
    for i in range(model.n_root, model.n_root + model.n_angles):
        if model.observable[i]:
            f, ph = rng.uniform(0.1, 0.5), rng.uniform(0, 2 * np.pi)
            x[:, i] = amp * np.sin(2 * np.pi * f * t + ph)
    for name in ("knee_flexion_r", "knee_flexion_l", "elbow_flexion_r", "elbow_flexion_l"):
        x[:, model.index(name)] = 0.7 + 0.4 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6))
    for name in ("ankle_flexion_r", "ankle_flexion_l"):
        x[:, model.index(name)] -= 0.3
    # the body turns and walks a little in a frame that is not the model's
    x[:, model.index("pelvis_rotation")] += 0.4 * t / t[-1]
    x[:, 0] = 0.2 * np.sin(2 * np.pi * 0.2 * t)
    x[:, 2] = 0.3 * t / t[-1]
    x = np.clip(x, model.lower, model.upper)
    kin = model.kinematics()
    pts = np.stack([kin.positions(xx) for xx in x])
    # common frame: Z up (as a motion-capture lab), 2 m away from the origin
    R = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).T
    R = R @ np.array([[np.cos(0.7), 0, np.sin(0.7)], [0, 1, 0], [-np.sin(0.7), 0, np.cos(0.7)]])
    pts = pts @ R.T + np.array([2.0, -1.0, 0.9])
    return t, x, pts


def stream(sid, t, pts, noise=0.0, rng=None, depth=2.5, theta=0.0, model="kinect2"):
    p = pts.copy()
    if noise:
        p = p + rng.normal(0.0, noise, p.shape)
    n = len(t)
    return SensorStream(sid, model, FUSED_JOINTS, np.asarray(t, float), p,
                        np.full((n, 18), 2, np.int8), np.full(n, depth), np.full(n, theta),
                        np.ones(n))


def err(res, pts, start=60):
    return np.linalg.norm(res.positions_m - pts, axis=2)[start:]


def test_noise_free_recovery(model, uniform):
    # slow enough that one linearisation per frame leaves well under a millimetre
    t, x, pts = trajectory(model, 450, amp=0.15)
    cfg = uniform(sigma_tracked_m=0.0002, q_length_m_per_sqrt_s=1e-4)
    res = fuse([stream("a", t, pts)], model, "noH", cfg)
    assert err(res, pts).max() < 1e-3  # joint centres below 1 mm after 2 s
    L = model.length_slice
    np.testing.assert_allclose(res.x[-1, L], x[-1, L], atol=1e-3)
    skip = {"pelvis_rotation", "pelvis_tilt", "pelvis_list"}  # root: working frame
    idx = [i for i, nm in enumerate(model.state_names)
           if model.angle_slice.start <= i < model.angle_slice.stop and nm not in skip]
    np.testing.assert_allclose(res.x[60:, idx], x[60:, idx], atol=0.02)
    # the constant-velocity option recovers the same motion
    res_cv = fuse([stream("a", t, pts)], model, "noH_cv", cfg)
    assert err(res_cv, pts).max() < 1e-3


def test_result_layout(model):
    t, x, pts = trajectory(model, 90)
    rng = np.random.default_rng(1)
    res = fuse([stream("a", t, pts, 0.02, rng), stream("b", t, pts, 0.02, rng)], model, "H")
    N = len(t)
    assert res.names == FUSED_JOINTS and res.positions_m.shape == (N, 18, 3)
    assert res.x.shape == (N, 46) and res.state_names == model.state_names
    assert set(res.lengths_m) == set(model.length_names)
    assert set(res.segment_lengths) == set(SEGMENTS)
    assert res.weights.shape == (N, 2) and res.gated.shape == (N, 2, 18)
    assert res.nis.shape == (N,) and np.isfinite(res.nis).all()
    assert res.variant == "H" and res.sensor_ids == ("a", "b")
    np.testing.assert_allclose(res.time_s, t)
    jc = res.joint_centres()
    assert jc.positions_m is res.positions_m


def test_two_sensors_beat_each_alone(model, uniform):
    t, x, pts = trajectory(model, 450, seed=2)
    rng = np.random.default_rng(2)
    a = stream("a", t, pts, 0.03, rng)
    b = stream("b", t, pts, 0.03, rng)
    cfg = uniform(sigma_tracked_m=0.03)  # R matched to this noise, alike on every joint
    ea = err(fuse([a], model, "noH", cfg), pts).mean()
    eb = err(fuse([b], model, "noH", cfg), pts).mean()
    eab = err(fuse([a, b], model, "noH", cfg), pts).mean()
    assert eab < 0.9 * min(ea, eb)
    # and the fused result is better than the raw measurements
    assert eab < np.linalg.norm(a.positions_m - pts, axis=2).mean()


def test_measurement_fusion_equals_stacked_update(rng):
    """Eq. 7-9 with diagonal R and identical H: one fused update = the stacked update."""
    n, m = 5, 6
    x = rng.normal(size=n)
    P = np.eye(n) * 0.5
    H = rng.normal(size=(m, n))
    z = rng.normal(size=(2, m))
    info = rng.uniform(0.5, 4.0, (2, m))
    info[1, :2] = 0.0  # sensor 2 misses two rows
    zf, tot = ekf.combine(z, info)
    x1, P1, _ = ekf.update(x, P, zf - H @ x, H, 1.0 / tot)
    keep = info.reshape(-1) > 0
    Hs = np.vstack([H, H])[keep]
    x2, P2, _ = ekf.update(x, P, z.reshape(-1)[keep] - Hs @ x, Hs, 1.0 / info.reshape(-1)[keep])
    np.testing.assert_allclose(x1, x2, atol=1e-12)
    np.testing.assert_allclose(P1, P2, atol=1e-12)


def test_dropouts_do_not_break_the_run(model, uniform):
    t, x, pts = trajectory(model, 600, seed=3)
    rng = np.random.default_rng(3)
    a = stream("a", t, pts, 0.02, rng)
    # sensor b stops recording half way; knee_l is missing in both for one second
    half = 300
    b = stream("b", t[:half], pts[:half], 0.02, rng)
    knee = FUSED_JOINTS.index("knee_l")
    for s in (a, b):
        s.positions_m[120:150, knee] = np.nan
    # sensor a loses tracking of every joint for 10 frames (state NotTracked)
    a.level[400:410] = 0
    res = fuse([a, b], model, "noH_gate", uniform())
    assert np.isfinite(res.positions_m).all()
    assert np.all(res.weights[half + 2 :, 1] == 0) and np.all(res.weights[:half, 1] > 0)
    assert np.all(res.n_rows[400:410] == 0) and np.isnan(res.nis[400:410]).all()
    assert np.all(res.n_rows[120:150] == 51)
    assert err(res, pts).mean() < 0.03
    # without the knee, the leg may swing about the hip-ankle line: bounded, then recovered
    e_knee = np.linalg.norm(res.positions_m[:, knee] - pts[:, knee], axis=1)
    assert e_knee[120:150].max() < 0.2 and e_knee[160:200].max() < 0.03
    np.testing.assert_array_equal(res.P_final, res.P_final.T)
    assert np.linalg.eigvalsh(res.P_final).min() > -1e-12


def test_covariance_spd_after_long_noisy_run(model, uniform):
    t, x, pts = trajectory(model, 900, seed=4, amp=0.5)
    rng = np.random.default_rng(4)
    streams = [stream(s, t, pts, 0.05, rng) for s in ("a", "b", "c")]
    for v in ("noH", "H_gate_cv"):
        res = fuse(streams, model, v, uniform())
        P = res.P_final
        np.testing.assert_array_equal(P, P.T)
        ev = np.linalg.eigvalsh(P)
        assert ev.min() > -1e-12 * ev.max()  # PSD; PD but along a bound just projected on
        free = np.diag(P) > 0
        np.linalg.cholesky(P[np.ix_(free, free)])
        assert np.isfinite(res.x).all()
        assert np.all(res.x >= model.lower - 1e-12) and np.all(res.x <= model.upper + 1e-12)


def test_heuristics_favour_the_better_placed_sensor(model, uniform):
    t, x, pts = trajectory(model, 450, seed=5)
    rng = np.random.default_rng(5)
    good = stream("near", t, pts, 0.02, rng, depth=2.5, theta=0.1)
    bad = stream("far", t, pts, 0.10, rng, depth=5.0, theta=1.4)  # far and side on
    eh = err(fuse([good, bad], model, "H", uniform()), pts).mean()
    enh = err(fuse([good, bad], model, "noH", uniform()), pts).mean()
    assert eh < 0.8 * enh
    res = fuse([good, bad], model, "H", uniform())
    w = res.weights[10]
    np.testing.assert_allclose(w[0], 1.0 * (1 - 0.2 / np.pi), rtol=1e-9)
    np.testing.assert_allclose(w[1], 0.1 * (1 - 2.8 / np.pi), rtol=1e-9)
    # no heuristics: every present sensor gets weight 1
    assert np.all(fuse([good, bad], model, "noH", uniform()).weights == 1.0)


def test_heuristic_set_per_sensor_model(model, uniform):
    t, x, pts = trajectory(model, 60, seed=6)
    rng = np.random.default_rng(6)
    k2 = stream("k2", t, pts, 0.02, rng, depth=4.0, theta=0.0, model="kinect2")
    az = stream("az", t, pts, 0.02, rng, depth=4.0, theta=0.0, model="azure_kinect")
    cfg = uniform(heuristics={"azure_kinect": ["rotation"]})
    res = fuse([k2, az], model, "H", cfg)
    np.testing.assert_allclose(res.weights[5], [0.5, 1.0])


def test_gating_rejects_a_left_right_swap(model, uniform):
    t, x, pts = trajectory(model, 450, seed=7)
    rng = np.random.default_rng(7)
    a = stream("a", t, pts, 0.01, rng)
    b = stream("b", t, pts, 0.01, rng)
    swap = slice(200, 230)
    pairs = [(f"{j}_l", f"{j}_r") for j in ("hip", "knee", "ankle", "foot")]
    for left, right in pairs:
        il, ir = FUSED_JOINTS.index(left), FUSED_JOINTS.index(right)
        b.positions_m[swap, [il, ir]] = b.positions_m[swap, [ir, il]]
    cfg = uniform(sigma_tracked_m=0.02)
    plain = fuse([a, b], model, "noH", cfg)
    gated = fuse([a, b], model, "noH_gate", cfg)
    legs = [FUSED_JOINTS.index(j) for p in pairs for j in p]
    e_plain = np.linalg.norm(plain.positions_m[swap, legs] - pts[swap, legs], axis=2).mean()
    e_gate = np.linalg.norm(gated.positions_m[swap, legs] - pts[swap, legs], axis=2).mean()
    assert e_gate < 0.5 * e_plain
    knees = [FUSED_JOINTS.index("knee_l"), FUSED_JOINTS.index("knee_r")]
    assert gated.gated[swap, 1][:, knees].mean() > 0.9  # swapped knees of b left out
    assert gated.gated[swap, 0].mean() < 0.05  # the good sensor is kept
    assert gated.n_gated == int(gated.gated.sum()) and plain.n_gated == 0


def test_gating_does_not_lock_out_a_real_jump(model, uniform):
    """A single camera whose subject really moves 0.5 m at once: the gate rejects the first
    frames, the predicted covariance grows, and the filter re-acquires within 0.5 s."""
    t, x, pts = trajectory(model, 300, seed=11)
    pts = pts.copy()
    pts[150:] += np.array([0.5, 0.0, 0.0])
    rng = np.random.default_rng(11)
    res = fuse([stream("a", t, pts, 0.02, rng)], model, "noH_gate", uniform())
    assert res.n_gated > 0
    e = np.linalg.norm(res.positions_m - pts, axis=2).mean(axis=1)
    assert e[165:].max() < 0.05


def test_rts_reduces_error(model, uniform):
    t, x, pts = trajectory(model, 450, seed=8)
    rng = np.random.default_rng(8)
    streams = [stream("a", t, pts, 0.04, rng), stream("b", t, pts, 0.04, rng)]
    e = err(fuse(streams, model, "noH", uniform()), pts).mean()
    es = err(fuse(streams, model, "noH_rts", uniform()), pts).mean()
    assert es < 0.9 * e


def test_variants_sharing_a_forward_filter_equal_separate_runs(model, uniform):
    """fuse_variants runs the forward filter once for variants that differ only by _rts
    (the swap detector and the gate included): each result equals fuse() of that variant
    alone, array for array; variants with different forward filters are refused."""
    from kinect_eval.errors import KinectEvalError
    from kinect_eval.fusion.engine import fuse_variants

    t, x, pts = trajectory(model, 240, seed=9)
    rng = np.random.default_rng(9)
    streams = [stream("a", t, pts, 0.03, rng), stream("b", t, pts, 0.05, rng, theta=0.6)]
    cfg = uniform()
    pair = fuse_variants(streams, model, ("noH_swap_gate", "noH_swap_gate_rts"), cfg)
    for got in pair:
        alone = fuse(streams, model, got.variant, cfg)
        np.testing.assert_array_equal(got.positions_m, alone.positions_m)
        np.testing.assert_array_equal(got.x, alone.x)
        np.testing.assert_array_equal(got.sensor_nis, alone.sensor_nis)
        assert got.swaps == alone.swaps
    assert [r.variant for r in pair] == ["noH_swap_gate", "noH_swap_gate_rts"]
    assert not np.array_equal(pair[0].positions_m, pair[1].positions_m)  # smoothed
    with pytest.raises(KinectEvalError, match="differ only by _rts"):
        fuse_variants(streams, model, ("H", "noH_rts"), cfg)


def test_output_timeline_and_time_matching(model, uniform):
    t, x, pts = trajectory(model, 120, seed=9)
    rng = np.random.default_rng(9)
    a = stream("a", t, pts, 0.01, rng)
    b = stream("b", t + 0.01, pts, 0.01, rng)  # 10 ms late
    cfg = uniform(delta_max_s=0.02)
    res = fuse([a, b], model, "H", cfg, time_s=t[:-1] + 0.002)
    assert res.positions_m.shape[0] == len(t) - 1
    # w_time only (depth 2.5 -> 1, theta 0 -> 1, all tracked -> 1)
    np.testing.assert_allclose(res.weights[5], [1 - 0.75 * 0.1, 1 - 0.75 * 0.4])
    res = fuse([a, b], model, "H", uniform(delta_max_s=0.005), time_s=t)
    np.testing.assert_allclose(res.weights[5], [1.0, 0.0])


def test_fuse_errors(model, uniform):
    t, x, pts = trajectory(model, 30)
    a = stream("a", t, pts)
    with pytest.raises(FusionError, match="no sensor"):
        fuse([], model)
    with pytest.raises(FusionError, match="unique"):
        fuse([a, a], model)
    nan = stream("n", t, np.full_like(pts, np.nan))
    with pytest.raises(FusionError, match="nothing to fuse"):
        fuse([nan], model)
    with pytest.raises(FusionError, match="increasing"):
        fuse([a], model, time_s=t[::-1])
    with pytest.raises(KinectEvalError, match="variant"):
        fuse([a], model, "Hx", uniform())


def test_variant_names():
    assert parse_variant("H") == Variant(True)
    assert parse_variant("!H") == Variant(False)
    v = parse_variant("noH_rts_gate")
    assert v == Variant(False, gate=True, rts=True) and v.name == "noH_gate_rts"
    assert parse_variant("H_gate_rts_cv").name == "H_gate_rts_cv"
    for bad in ("h", "noH_gate_gate", "H_fast", ""):
        with pytest.raises(KinectEvalError):
            parse_variant(bad)
    assert {"H", "noH"} <= set(DEFAULT_VARIANTS)
    assert all(parse_variant(v).name == v for v in DEFAULT_VARIANTS)


def test_config_from_mapping():
    d = {"placements_deg": [-80, 80], "delta_max_s": 0.03, "w_theta_min": 0.2,
         "gate_probability": 0.99, "sigma_tracked_m": 0.04, "sigma_inferred_m": 0.2,
         "q_angle_rad_per_sqrt_s": 2.0, "q_length_m_per_sqrt_s": 0.001,
         "q_root_m_per_sqrt_s": 0.4,
         "heuristics": {"kinect2": ["depth", "rotation", "skeleton", "time"],
                        "azure_kinect": ["time"]}}
    c = FusionConfig.from_mapping(d)
    assert c.placements_deg == (-80.0, 80.0) and c.delta_max_s == 0.03
    assert c.heuristics["azure_kinect"] == ("time",)
    assert FusionConfig.from_mapping(None) == FusionConfig()
    with pytest.raises(KinectEvalError, match="'sigma_m'"):
        FusionConfig.from_mapping({"sigma_m": 0.1})
    with pytest.raises(KinectEvalError, match="'kinect1'"):
        FusionConfig.from_mapping({"heuristics": {"kinect1": []}})
    with pytest.raises(KinectEvalError, match="'speed'"):
        FusionConfig.from_mapping({"heuristics": {"kinect2": ["speed"]}})
    with pytest.raises(KinectEvalError, match="delta_max_s"):
        FusionConfig.from_mapping({"delta_max_s": -1})
    with pytest.raises(KinectEvalError, match="gate_probability"):
        FusionConfig.from_mapping({"gate_probability": 1.0})


def _kinect2_recording(model, t, pts_body, state_value=2):
    """A Kinect 2 recording of a body facing the camera 2.5 m away (camera frame)."""
    lay = load_layout("kinect2_25")
    # body X anterior -> camera -Z, Y up -> camera +Y, Z right -> camera +X (X = sensor's left)
    A = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    cam = pts_body @ A.T + np.array([0.0, 0.0, 2.5])
    pos = np.full((len(t), lay.n_joints, 3), np.nan)
    state = np.zeros((len(t), lay.n_joints), np.int8)
    for j, name in enumerate(FUSED_JOINTS):
        idx = lay.canonical_index(name)
        if idx is not None:
            pos[:, idx] = cam[:, j]
            state[:, idx] = state_value
    # joints the model lacks (SpineShoulder, hands, thumbs) sit at the neck, inferred
    rest = np.isnan(pos[0, :, 0])
    pos[:, rest] = cam[:, FUSED_JOINTS.index("neck")][:, None, :]
    state[:, rest] = 1
    return SkeletonRecording("kinect2", lay, np.asarray(t, float), pos, state)


def test_make_stream_from_a_recording(model, uniform):
    kin = model.kinematics()
    t = np.arange(40) / RATE + 5.0
    body = np.stack([kin.positions(model.default_x)] * len(t))
    rec = _kinect2_recording(model, t, body)
    rec.state[10:, lay_index("ElbowLeft")] = 1  # inferred
    rec.state[20:, lay_index("KneeLeft")] = 0  # not tracked
    rec.positions_m[30:, lay_index("Head")] = np.nan
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    tr = np.array([1.0, 2.0, 3.0])
    st = make_stream(rec, sensor_id="k2_0", rotation=R, translation_m=tr, time_offset_s=0.5)
    np.testing.assert_allclose(st.time_s, t - 0.5)
    cam = rec.canonical(FUSED_JOINTS)
    np.testing.assert_allclose(st.positions_m, cam @ R.T + tr)
    np.testing.assert_allclose(st.depth_m, 2.5)  # spine base along +Z of the camera
    np.testing.assert_allclose(st.theta_y_rad, 0.0, atol=1e-12)  # facing the camera
    e_l, k_l, h = (FUSED_JOINTS.index(n) for n in ("elbow_l", "knee_l", "head"))
    assert st.level[0, e_l] == 2 and st.level[10, e_l] == 1
    assert st.level[19, k_l] == 2 and st.level[20, k_l] == 0
    assert st.level[30, h] == 0
    # 18 of the 25 Kinect 2 joints are given tracked (SpineShoulder, hands... are NaN)
    n_tr = rec.tracked().sum(axis=1)
    np.testing.assert_allclose(st.tracked_share, n_tr / 25.0)
    assert st.tracked_share[0] == 18 / 25
    with pytest.raises(FusionError, match="rotation"):
        make_stream(rec, sensor_id="x", rotation=2 * np.eye(3))
    # a fused recording of this stream runs end to end
    res = fuse([st], model, "H", uniform())
    assert np.isfinite(res.positions_m).all()


def lay_index(name):
    return load_layout("kinect2_25").index_of(name)


def test_cli_fuse(model, tmp_path, capsys):
    from kinect_eval.cli.main import main
    from kinect_eval.io.kinect2_csv import write_kinect2_csv
    from kinect_eval.io.tables import read_joint_centres_csv, read_segment_lengths_csv

    t, x, pts = trajectory(model, 90, seed=10, amp=0.1)
    body = (pts - pts[0, 0]) @ np.linalg.qr(np.ones((3, 3)) + np.eye(3))[0]  # any frame
    rng = np.random.default_rng(10)
    files = []
    for i in range(2):
        rec = _kinect2_recording(model, t, body + rng.normal(0, 0.01, body.shape))
        f = tmp_path / f"k2_{i}.csv"
        write_kinect2_csv(f, rec)
        files.append(str(f))
    out = tmp_path / "fused.csv"
    lengths = tmp_path / "lengths.csv"
    code = main(["fuse", *files, "--assume-same-frame", "-o", str(out), "--variant", "noH_rts",
                 "--protocol", "colombel2020", "--lengths", str(lengths)])
    assert code == 0, capsys.readouterr().err
    jc = read_joint_centres_csv(out)
    assert jc.names == FUSED_JOINTS and jc.n_frames == len(t)
    truth = body @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]).T \
        + np.array([0.0, 0.0, 2.5])
    assert np.linalg.norm(jc.positions_m[30:] - truth[30:], axis=2).mean() < 0.02
    _, seg = read_segment_lengths_csv(lengths)
    assert set(seg) == set(SEGMENTS)
    assert main(["fuse", *files, "-o", str(out), "--variant", "bogus"]) == 1
    assert "variant" in capsys.readouterr().err


def test_joint_sigma_scale_weights_a_joint_between_sensors(model, uniform):
    """A joint whose R is scaled down in one sensor only is pulled toward that sensor."""
    t, x, pts = trajectory(model, 120, seed=8)
    rng = np.random.default_rng(8)
    a = stream("a", t, pts, 0.0, rng)
    b = stream("b", t, pts, 0.0, rng)
    k = FUSED_JOINTS.index("hip_l")
    b.positions_m[:, k, 0] += 0.05  # b disagrees on the left hip by 5 cm
    plain = fuse([a, b], model, "noH", uniform())
    cfg = uniform(joint_sigma_scale={"hip_l": 0.2})
    scaled = fuse([a, b], model, "noH", cfg)
    # same scale on both sensors: the fused measurement is still the midpoint, but the
    # hip now dominates the fit, so the model's hip moves toward that midpoint
    mid = pts[60:, k] + np.array([0.025, 0.0, 0.0])
    d_plain = np.linalg.norm(plain.positions_m[60:, k] - mid, axis=1).mean()
    d_scaled = np.linalg.norm(scaled.positions_m[60:, k] - mid, axis=1).mean()
    # size, not only direction: R of the hip 25 x smaller leaves the model's hip a tenth as
    # far from the measured midpoint (measured 8.8 -> 0.9 mm)
    assert d_plain > 0.005 and d_scaled < 0.2 * d_plain, (d_plain, d_scaled)
    with pytest.raises(KinectEvalError, match="unknown joint"):
        FusionConfig.from_mapping({"joint_sigma_scale": {"hip_left": 0.2}})
    with pytest.raises(KinectEvalError, match="positive"):
        FusionConfig.from_mapping({"joint_sigma_scale": {"hip_l": 0.0}})


def test_state_blind_joints_count_inferred_as_tracked(model, uniform):
    """With the state, the sensor whose hip is Inferred hardly counts; state-blind, both do."""
    t, x, pts = trajectory(model, 90, seed=9)
    rng = np.random.default_rng(9)
    a = stream("a", t, pts, 0.0, rng)
    b = stream("b", t, pts, 0.0, rng)
    k = FUSED_JOINTS.index("hip_r")
    b.positions_m[:, k, 2] += 0.04
    a.level[:, k] = 1  # a: right hip Inferred
    with_state = fuse([a, b], model, "noH", uniform())
    blind = fuse([a, b], model, "noH",
                 uniform(state_blind_joints=["hip_r"]))
    # b's shifted hip wins when a's is Inferred; state-blind, the two are averaged
    off_state = (with_state.positions_m[45:, k, 2] - pts[45:, k, 2]).mean()
    off_blind = (blind.positions_m[45:, k, 2] - pts[45:, k, 2]).mean()
    # size: with the state, b's hip has 9 x a's weight (sigma 0.05 vs 0.15 m), so the fused
    # measurement sits at 0.9 x 40 mm; state-blind, at the midpoint (20 mm): a ratio of 0.56
    # before the model's other joints pull both back (measured 24.0 and 15.3 mm: 0.64)
    assert off_state > 0.015 and 0.5 < off_blind / off_state < 0.75, (off_state, off_blind)
    with pytest.raises(KinectEvalError, match="unknown joint"):
        FusionConfig.from_mapping({"state_blind_joints": ["pelvis"]})


def _swap_rows(a, rows_l, rows_r):
    a[..., rows_l + rows_r] = a[..., rows_r + rows_l]


class _SwapBack:
    """A hook that exchanges the legs of one sensor back on given frames (a swap corrector)."""

    def __init__(self, sensor, frames, rows_l, rows_r):
        self.sensor, self.frames = sensor, set(frames)
        self.rows_l, self.rows_r = rows_l, rows_r
        self.seen = []

    def before_update(self, frame):
        # the hook sees the prediction and the innovations of every sensor
        np.testing.assert_array_equal(frame.innovations(), frame.z - frame.h)
        assert frame.joint_covariance().shape == (18, 3, 3)
        if frame.k in self.frames:
            _swap_rows(frame.z[self.sensor], self.rows_l, self.rows_r)
            _swap_rows(frame.info[self.sensor], self.rows_l, self.rows_r)
            self.seen.append(frame.k)

    def after_update(self, frame):
        assert frame.x_post.shape == frame.x.shape


def test_hook_exchanges_a_swapped_chain_back(model, uniform):
    """A hook that undoes a left/right leg swap of one sensor gives the fusion of the
    unswapped data (to rounding): the hook's z/info are what the update uses."""
    t, x, pts = trajectory(model, 240, seed=12)
    rng = np.random.default_rng(12)
    a = stream("a", t, pts, 0.01, rng)
    b = stream("b", t, pts, 0.01, rng)
    swapped = stream("b", t, b.positions_m.copy())
    swap = range(100, 140)
    rows_l, rows_r = [], []
    for j in ("hip", "knee", "ankle", "foot"):
        il, ir = FUSED_JOINTS.index(f"{j}_l"), FUSED_JOINTS.index(f"{j}_r")
        swapped.positions_m[100:140, [il, ir]] = swapped.positions_m[100:140, [ir, il]]
        rows_l += [3 * il, 3 * il + 1, 3 * il + 2]
        rows_r += [3 * ir, 3 * ir + 1, 3 * ir + 2]
    ref = fuse([a, b], model, "noH", uniform())
    bad = fuse([a, swapped], model, "noH", uniform())
    hook = _SwapBack(1, swap, rows_l, rows_r)
    fixed = fuse([a, swapped], model, "noH", uniform(), hooks=[hook])
    assert hook.seen == list(swap)
    assert np.abs(bad.positions_m - ref.positions_m).max() > 0.01
    np.testing.assert_allclose(fixed.positions_m, ref.positions_m, atol=1e-12)
    np.testing.assert_allclose(fixed.nis, ref.nis, rtol=1e-9)


def test_hook_information_drops_a_sensor(model, uniform):
    """Setting a sensor's information to 0 in a hook equals that sensor being absent; an
    identity hook changes nothing."""
    t, x, pts = trajectory(model, 150, seed=13)
    rng = np.random.default_rng(13)
    a = stream("a", t, pts, 0.02, rng)
    b = stream("b", t, pts, 0.02, rng)
    gone = stream("b", t, b.positions_m)
    gone.level[90:] = 0

    class Drop:
        def before_update(self, frame):
            if frame.k >= 90:
                frame.info[1] = 0.0

    class Same:
        def before_update(self, frame):
            frame.info *= 1.0

    for v in ("noH", "noH_gate"):
        ref = fuse([a, gone], model, v, uniform())
        got = fuse([a, b], model, v, uniform(), hooks=[Drop()])
        np.testing.assert_allclose(got.positions_m, ref.positions_m, atol=1e-12)
        np.testing.assert_array_equal(got.n_rows, ref.n_rows)
        plain = fuse([a, b], model, v, uniform())
        same = fuse([a, b], model, v, uniform(), hooks=[Same()])
        np.testing.assert_allclose(same.positions_m, plain.positions_m, atol=1e-12)


_THREADS_SCRIPT = r"""
import json, sys
import numpy as np
from threadpoolctl import threadpool_info
from kinect_eval.fusion.engine import FUSED_JOINTS, SensorStream, fuse, load_model

def blas_threads():
    return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]

class Probe:
    seen = []
    def before_update(self, frame):
        if frame.k % 10 == 0:
            self.seen.extend(blas_threads())

model = load_model()
kin = model.kinematics()
t = np.arange(30) / 30.0
pts = np.stack([kin.positions(model.default_x)] * t.size)
n = t.size
st = SensorStream("a", "kinect2", FUSED_JOINTS, t, pts, np.full((n, 18), 2, np.int8),
                  np.full(n, 2.5), np.zeros(n), np.ones(n))
outside = blas_threads()
fuse([st], model, "noH", hooks=[Probe()])
print(json.dumps({"outside": outside, "inside": Probe.seen, "after": blas_threads()}))
"""


def test_filter_runs_with_one_blas_thread_whatever_the_environment_asks():
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2",
           "MKL_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", _THREADS_SCRIPT], env=env, check=True,
                         capture_output=True, text=True, timeout=300).stdout
    got = json.loads(out.strip().splitlines()[-1])
    assert got["outside"] and all(n == 2 for n in got["outside"])  # the environment's ask
    assert got["inside"] and all(n == 1 for n in got["inside"])  # during the filter loop
    assert got["after"] == got["outside"]  # restored for the caller


def test_nis_summary_consistent_and_the_heuristics_shrink_it(model, uniform):
    """On data from the filter's own model (random walk with the filter's Q, noise = R, bounds
    far away) Fusion !H's mean NIS per row lies in its 95 % interval, fused and per sensor.
    Fusion H on the same data divides R by the skeleton weight (tracked share 18/25 = 0.72
    for an 18-joint stream of a 25-joint layout): its NIS falls to ~0.72 (the 0.70 once
    measured on a run)."""
    import dataclasses

    wide = dataclasses.replace(model, lower=np.full(model.n_state, -1e9),
                               upper=np.full(model.n_state, 1e9))
    cfg = uniform(q_angle_rad_per_sqrt_s=0.05)
    rng = np.random.default_rng(21)
    N, dt = 240, 1 / RATE
    act = model.observable
    kind = np.array([d.kind for d in model.dof_table])
    q = np.where(kind == "root", cfg.q_root_m_per_sqrt_s ** 2,
                 np.where(kind == "angle", cfg.q_angle_rad_per_sqrt_s ** 2,
                          cfg.q_length_m_per_sqrt_s ** 2)) * dt * act
    x = model.default_x.copy()
    for name in ("knee_flexion_r", "knee_flexion_l", "elbow_flexion_r", "elbow_flexion_l"):
        x[model.index(name)] = 0.6
    kin = model.kinematics()
    pts = np.zeros((N, 18, 3))
    for k in range(N):
        if k:
            x = x + rng.normal(0, np.sqrt(q))
        pts[k] = kin.positions(x)
    t = np.arange(N) * dt
    streams = [SensorStream(sid, "kinect2", FUSED_JOINTS, t,
                            pts + rng.normal(0, cfg.sigma_tracked_m, pts.shape),
                            np.full((N, 18), 2, np.int8), np.full(N, 2.5), np.zeros(N),
                            np.full(N, 18 / 25)) for sid in ("a", "b")]
    summ = fuse(streams, wide, "noH", cfg).nis_summary()
    assert set(summ) == {"fused", "a", "b"}
    for v in summ.values():
        assert v["rows"] == N * 54
        assert v["interval_low"] < v["mean_nis_per_row"] < v["interval_high"], summ
    h = fuse(streams, wide, "H", cfg).nis_summary()["fused"]
    assert 0.65 < h["mean_nis_per_row"] < 0.8 and h["mean_nis_per_row"] < h["interval_low"]
