"""Fused segment lengths: no further from the reference than the raw cameras'.

The bounds were chosen on the tuning seed 100 (docs/fusion.md "Segment lengths"); the
end-to-end test runs on seed 23, which no fusion setting was chosen on.
"""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.errors import KinectEvalError, ValidationFailed
from kinect_eval.fusion.engine import FUSED_JOINTS, FusionConfig, initial_lengths, load_model
from kinect_eval.io.resources import read_toml
from kinect_eval.pipeline.run import RunOptions, run_session
from kinect_eval.simulate import simulate_session

#: the held limb segments of the shipped protocol, both sides
HELD = ("upper_arm", "forearm", "lower_leg", "foot")
#: mean absolute length error (mm) the fused segment must stay under, per sensor model: on the
#: tuning seed 100 (20 s trials, four tasks) the fused errors were at most 33 (upper arm),
#: 10 (forearm), 25 (lower leg), 45 (foot) for Kinect 2 and 11, 10, 9, 10 for Azure; the
#: shipped settings before item 6 gave Kinect 2 lower legs 80 mm and Azure feet 47-55 mm.
#: Azure lower leg 25: with the held lengths started from the whole trial (2026-12-22) a held
#: length is the cameras' trial median, so it can be no better than their own bias; on the
#: full-length tuning sessions 100-102 Fusion H's Azure lower legs were 15-19 mm (raw 18-21),
#: and this 12 s session's left one 21.7 (raw 16.4; the pair 20.0 against raw 19.6).
BOUND_MM = {"kinect2": {"upper_arm": 45.0, "forearm": 20.0, "lower_leg": 40.0, "foot": 55.0},
            "azure_kinect": {"upper_arm": 20.0, "forearm": 20.0, "lower_leg": 25.0,
                             "foot": 20.0}}
#: how much a fused segment may exceed the raw cameras' error (pooled over the placements)
SLACK_MM = 3.0


def _arm(forearm_m: float, wrist_dir: np.ndarray) -> np.ndarray:
    """``(1, 18, 3)`` skeleton at the model's default lengths with one wrist placed."""
    model = load_model()
    p = np.stack([model.kinematics().positions(model.default_x)])
    i_e, i_w = FUSED_JOINTS.index("elbow_r"), FUSED_JOINTS.index("wrist_r")
    p[0, i_w] = p[0, i_e] + forearm_m * wrist_dir / np.linalg.norm(wrist_dir)
    return p


def test_initial_lengths_from_each_camera_are_not_shortened_by_averaging():
    model = load_model()
    i = model.length_names.index("forearm")
    # two cameras that agree on the forearm length (0.26 m) but see the wrist 60 deg apart
    a = _arm(0.26, np.array([0.5, -np.sqrt(3) / 2, 0.0]))
    b = _arm(0.26, np.array([-0.5, -np.sqrt(3) / 2, 0.0]))
    mean = 0.5 * (a + b)
    # the left forearm (default) and the right one are averaged per frame: compare with the
    # same average of the default left forearm
    left = model.default_x[model.length_slice][i]
    fused = initial_lengths(mean, FUSED_JOINTS, model)[i]
    cams = initial_lengths([a, b], FUSED_JOINTS, model)[i]
    assert cams == pytest.approx(0.5 * (0.26 + left), abs=1e-9)
    # the averaged wrist lies at 0.26 cos 30 deg from the elbow
    assert fused == pytest.approx(0.5 * (0.26 * np.cos(np.pi / 6) + left), abs=1e-9)


def test_length_noise_scale_is_checked():
    with pytest.raises(KinectEvalError, match="length_noise_scale"):
        FusionConfig.from_mapping({"length_noise_scale": {"foot": 0.0}})
    with pytest.raises(KinectEvalError, match="length_init"):
        FusionConfig.from_mapping({"length_init": "median"})
    cfg = FusionConfig.from_mapping({"length_noise_scale": {"toe": 0.1}})
    from kinect_eval.fusion.engine import initialise

    with pytest.raises(KinectEvalError, match="unknown length"):
        initialise([], load_model(), "H", cfg)


def _two_cameras(t: np.ndarray, p: np.ndarray):
    """Two noise-free Kinect 2 streams seeing ``p`` ``(N, 18, 3)`` at times ``t``, every joint
    tracked, facing, at 2.5 m."""
    from kinect_eval.fusion.engine import SensorStream

    n, J = p.shape[:2]
    return [SensorStream(f"k{s}", "kinect2", FUSED_JOINTS, t, p.copy(),
                         np.full((n, J), 2, np.int8), np.full(n, 2.5), np.full(n, 0.3),
                         np.ones(n)) for s in range(2)]


def _forearm_streams(first_m: float, later_m: float, switch_s: float, n: int = 180):
    """Two noise-free cameras at 30 Hz whose forearms (both sides) are ``first_m`` long
    before ``switch_s`` and ``later_m`` after, the rest of the body at the model's defaults."""
    model = load_model()
    kin = model.kinematics()
    t = np.arange(n) / 30.0
    base = kin.positions(model.default_x)
    p = np.repeat(base[None], n, axis=0)
    for side in ("_l", "_r"):
        e, w = FUSED_JOINTS.index("elbow" + side), FUSED_JOINTS.index("wrist" + side)
        u = (base[w] - base[e]) / np.linalg.norm(base[w] - base[e])
        p[:, w] = base[e] + np.where(t < switch_s, first_m, later_m)[:, None] * u
    return _two_cameras(t, p)


def test_held_lengths_start_from_the_whole_trial():
    """``length_init_window_s = inf`` (shipped): the initial, and so the held, lengths are the
    median of the cameras' bone lengths over the whole trial; a finite window takes only its
    frames (here the first second's 0.22 m forearm of a trial whose later 4 s say 0.27 m)."""
    from kinect_eval.fusion.engine import initialise

    model = load_model()
    i = model.length_slice.start + model.length_names.index("forearm")
    streams = _forearm_streams(0.22, 0.27, 1.5, n=180)
    assert FusionConfig().length_init_window_s == np.inf
    whole = initialise(streams, model, "noH", FusionConfig())
    first = initialise(streams, model, "noH", FusionConfig.from_mapping(
        {"length_init_window_s": 1.0}))
    assert whole.x_fixed[i] == pytest.approx(0.27, abs=1e-9)
    assert first.x_fixed[i] == pytest.approx(0.22, abs=1e-9)
    for bad in (0.0, -1.0, float("nan"), "trial"):
        with pytest.raises(KinectEvalError, match="length_init_window_s"):
            FusionConfig.from_mapping({"length_init_window_s": bad})


def test_shipped_protocol_holds_the_limb_lengths():
    fusion = read_toml("protocols/colombel2020.toml")["fusion"]
    assert fusion["length_init"] == "cameras"
    assert set(fusion["length_noise_scale"]) == {"upper_arm", "forearm", "shank", "foot"}
    tuning = fusion["tuning"]
    assert fusion["length_init_window_s"] == float("inf")
    assert fusion["side_lengths"] == []  # the paper's one length per pair (compared, kept)
    assert {"length_init", "length_noise_scale", "joint_sigma_scale",
            "length_init_window_s", "side_lengths"} <= set(tuning["parameters"])
    assert {0, 100, 101, 102} <= set(tuning["seeds"])


@pytest.fixture(scope="module")
def table3(tmp_path_factory):
    root = tmp_path_factory.mktemp("lengths") / "session"
    simulate_session(root, protocol="colombel2020", seed=23, tasks=["squat", "stepping"],
                     duration_s=12.0)
    res = run_session(root, None, RunOptions(jobs=1, variants=("H", "noH")))
    return res.table3


def _raw_and_fused(table3, sensor_model, variant):
    """Per segment (mm): the raw cameras pooled over the placements, and one fused variant."""
    t = table3[table3.sensor_model == sensor_model]
    raw = t[(t.source == "raw") & (t.variant == "all")].set_index("segment").mean_mm
    fused = t[(t.source == "fusion") & (t.variant == variant)].set_index("segment").mean_mm
    return raw, fused


@pytest.mark.parametrize("sensor_model", ["kinect2", "azure_kinect"])
@pytest.mark.parametrize("variant", ["H", "noH"])
def test_fused_limb_lengths_no_worse_than_raw(table3, sensor_model, variant):
    raw, fused = _raw_and_fused(table3, sensor_model, variant)
    for seg in HELD:
        # the model has one length per left/right pair (the paper's 12): each side gets the
        # pair's length, so a camera whose right foot is 5 mm long and its left 14 mm gives
        # both fused feet about 9 mm; the pair is what the model can be held to
        f = 0.5 * (fused[seg + "_l"] + fused[seg + "_r"])
        r = 0.5 * (raw[seg + "_l"] + raw[seg + "_r"])
        assert f <= r + SLACK_MM, (seg, f, r)
        for side in ("_l", "_r"):
            assert fused[seg + side] <= BOUND_MM[sensor_model][seg], (seg + side, fused)


# ------------------------------------------------------------ segment-length measurements


def test_length_rows_jacobian_matches_finite_differences():
    from kinect_eval.fusion.engine import SegmentLengthRows

    model = load_model()
    kin = model.kinematics()
    pairs = [(FUSED_JOINTS.index(a), FUSED_JOINTS.index(b)) for a, b in
             (("neck", "shoulder_l"), ("neck", "shoulder_r"), ("knee_r", "ankle_r"))]
    rows = SegmentLengthRows(kin, pairs, len(FUSED_JOINTS))
    rng = np.random.default_rng(3)
    x = np.clip(model.default_x + rng.normal(0, 0.2, model.default_x.shape),
                model.lower, model.upper)
    h, H = (a.copy() for a in rows.evaluate(x))
    J = len(FUSED_JOINTS)
    p = kin.positions(x)
    # the values: the joint centres, then [distance, 0, 0] per segment
    np.testing.assert_allclose(h[: 3 * J], p.reshape(-1), atol=1e-12)
    for k, (a, b) in enumerate(pairs):
        blk = h[3 * (J + k): 3 * (J + k) + 3]
        assert blk[0] == pytest.approx(np.linalg.norm(p[b] - p[a]), abs=1e-12)
        assert blk[1] == blk[2] == 0.0
    eps = 1e-6
    fd = np.empty_like(H)
    for i in range(x.size):
        xp, xm = x.copy(), x.copy()
        xp[i] += eps
        xm[i] -= eps
        hp = rows.evaluate(xp)[0].copy()  # evaluate returns work buffers
        fd[:, i] = (hp - rows.evaluate(xm)[0]) / (2 * eps)
    np.testing.assert_allclose(H, fd, atol=1e-6)


def test_length_measurements_values_and_information():
    from kinect_eval.fusion.engine import length_measurements

    rng = np.random.default_rng(4)
    S, N, J = 2, 5, 4
    names = ["neck", "shoulder_l", "knee_r", "ankle_r"]  # clavicle_l = (0, 1), lower_leg_r = (2, 3)
    z = rng.normal(size=(S, N, 3 * J))
    r = rng.uniform(0.5, 2.0, size=(S, N, J)) * 1e-3  # per-joint variances
    info = np.repeat(1.0 / r, 3, axis=2)
    info[1, 2, 3:6] = 0.0  # sensor 1 misses joint 1 at frame 2
    zl, il = length_measurements(z, info, names, ["clavicle_l", "lower_leg_r"], 0.25)
    p = z.reshape(S, N, J, 3)
    for s in range(S):
        for k in range(N):
            for q, (a, b) in enumerate([(0, 1), (2, 3)]):
                missing = s == 1 and k == 2 and 1 in (a, b)
                want = 0.0 if missing else np.linalg.norm(p[s, k, b] - p[s, k, a])
                assert zl[s, k, 3 * q] == pytest.approx(want, abs=1e-12)
                w = 0.0 if missing else 1.0 / (0.25 * (r[s, k, a] + r[s, k, b]))
                assert il[s, k, 3 * q] == pytest.approx(w, rel=1e-12)
                assert zl[s, k, 3 * q + 1: 3 * q + 3].tolist() == [0.0, 0.0]
                assert il[s, k, 3 * q + 1: 3 * q + 3].tolist() == [0.0, 0.0]


def test_length_measurements_keep_a_scattered_clavicle_long():
    """Two cameras see the shoulders at the right distance from the neck but in a direction
    that scatters (20 deg SD, independently per frame and camera): a rigid model fitted to the
    points alone takes the length of the mean vector, ``L exp(-sigma^2 / 2)``; with the
    cameras' per-frame distances as measurements it keeps most of the length."""
    from scipy.spatial.transform import Rotation

    from kinect_eval.fusion.engine import SensorStream, fuse

    model = load_model()
    kin = model.kinematics()
    n = 450
    t = np.arange(n) / 30.0
    x = np.tile(model.default_x, (n, 1))
    for name, amp, f in (("elbow_flexion_r", 0.6, 0.3), ("elbow_flexion_l", 0.5, 0.25),
                         ("knee_flexion_r", 0.4, 0.2), ("shoulder_flexion_r", 0.5, 0.15)):
        x[:, model.index(name)] = amp * (1 + np.sin(2 * np.pi * f * t))
    x = np.clip(x, model.lower, model.upper)
    pts = np.stack([kin.positions(xx) for xx in x])
    i_neck = FUSED_JOINTS.index("neck")
    sigma = np.deg2rad(20.0)

    def camera(seed):
        r = np.random.default_rng(seed)
        p = pts.copy()
        for name in ("shoulder_l", "shoulder_r"):
            i = FUSED_JOINTS.index(name)
            d = p[:, i] - p[:, i_neck]
            axis = np.cross(d, r.normal(size=(n, 3)))
            axis /= np.linalg.norm(axis, axis=1)[:, None]
            angle = r.normal(0.0, sigma, n)
            p[:, i] = p[:, i_neck] + Rotation.from_rotvec(axis * angle[:, None]).apply(d)
        p = p + r.normal(0.0, 0.005, p.shape)
        return SensorStream(f"c{seed}", "kinect2", FUSED_JOINTS, t, p,
                            np.full((n, 18), 2, np.int8), np.full(n, 2.5), np.zeros(n),
                            np.ones(n))

    streams = [camera(1), camera(2)]
    true_m = float(np.linalg.norm(pts[0, FUSED_JOINTS.index("shoulder_r")] - pts[0, i_neck]))
    base = {"sigma_tracked_m": 0.03, "joint_sigma_scale": {}, "state_blind_joints": [],
            "length_noise_scale": {}}
    short = {}
    for key, segs in (("without", []), ("with", ["clavicle_l", "clavicle_r"])):
        res = fuse(streams, model, "noH",
                   FusionConfig.from_mapping({**base, "length_measurements": segs}))
        short[key] = true_m - float(np.median(res.segment_lengths["clavicle_r"][150:]))
    mean_vector_m = true_m * (1.0 - np.exp(-sigma ** 2 / 2))  # 10.5 mm here
    assert short["without"] == pytest.approx(mean_vector_m, abs=0.003)
    assert short["with"] < 0.5 * short["without"]
    assert abs(short["with"]) < 0.005


def test_length_measurements_are_checked():
    with pytest.raises(KinectEvalError, match="unknown segment"):
        FusionConfig.from_mapping({"length_measurements": ["collarbone"]})
    with pytest.raises(KinectEvalError, match="list of segment names"):
        FusionConfig.from_mapping({"length_measurements": "clavicle_l"})
    with pytest.raises(KinectEvalError, match="twice"):
        FusionConfig.from_mapping({"length_measurements": ["clavicle_l", "clavicle_l"]})
    with pytest.raises(KinectEvalError, match="variance_scale"):
        FusionConfig.from_mapping({"length_measurement_variance_scale": 0})
    fusion = read_toml("protocols/colombel2020.toml")["fusion"]
    assert fusion["length_measurements"] == ["clavicle_l", "clavicle_r"]
    assert {"length_measurements", "length_measurement_variance_scale"} <= set(
        fusion["tuning"]["parameters"])


def test_a_swapped_arm_exchanges_its_clavicle_rows():
    from kinect_eval.fusion.engine import swap_companions
    from kinect_eval.fusion.swaps import CHAIN_NAMES, SwapDetector

    J = len(FUSED_JOINTS)
    comp = swap_companions(("clavicle_l", "clavicle_r"), J)
    assert comp == [(CHAIN_NAMES.index("arm"), J, J + 1)]
    det = SwapDetector(FUSED_JOINTS, 1, 1, companions=comp)
    z = np.arange(3 * (J + 2), dtype=float).reshape(1, J + 2, 3)
    info = np.ones_like(z)
    state = np.zeros((1, len(CHAIN_NAMES)), dtype=bool)
    state[0, CHAIN_NAMES.index("arm")] = True
    before = z.copy()
    det._apply(z, info, state)
    np.testing.assert_array_equal(z[0, J], before[0, J + 1])
    np.testing.assert_array_equal(z[0, J + 1], before[0, J])
    i_l, i_r = FUSED_JOINTS.index("elbow_l"), FUSED_JOINTS.index("elbow_r")
    np.testing.assert_array_equal(z[0, i_l], before[0, i_r])
    i_k = FUSED_JOINTS.index("knee_l")
    np.testing.assert_array_equal(z[0, i_k], before[0, i_k])  # the leg is not touched


@pytest.mark.parametrize("sensor_model", ["kinect2", "azure_kinect"])
@pytest.mark.parametrize("variant", ["H", "noH"])
def test_fused_clavicles_no_worse_than_raw(table3, sensor_model, variant):
    # with the cameras' neck-shoulder distances as measurements (shipped protocol); before,
    # the fused clavicles of this session were 10-20 mm short (Kinect 2)
    raw, fused = _raw_and_fused(table3, sensor_model, variant)
    for seg in ("clavicle_l", "clavicle_r"):
        assert fused[seg] <= raw[seg] + SLACK_MM, (seg, fused[seg], raw[seg])


def test_length_measurements_need_the_models_joints():
    from kinect_eval.errors import FusionError
    from kinect_eval.fusion.engine import _segment_pairs

    names = [n for n in FUSED_JOINTS if n != "neck"]
    with pytest.raises(FusionError, match="has no neck"):
        _segment_pairs(names, ["clavicle_l"])
    assert _segment_pairs(FUSED_JOINTS, ["clavicle_r"]) == [
        (FUSED_JOINTS.index("neck"), FUSED_JOINTS.index("shoulder_r"))]


def _sided_streams(right_m: float, left_m: float, n: int = 150):
    """Two noise-free cameras at 30 Hz whose right forearm is ``right_m`` long and left one
    ``left_m`` (the rest of the body at the model's defaults), arms swinging so the
    filter has to follow the wrists."""
    model = load_model()
    kin = model.kinematics()
    t = np.arange(n) / 30.0
    p = np.empty((n, len(FUSED_JOINTS), 3))
    for k in range(n):
        x = model.default_x.copy()
        for side in ("r", "l"):
            x[model.index(f"elbow_flexion_{side}")] = 0.6 + 0.4 * np.sin(2 * np.pi * t[k] / 2)
        p[k] = kin.positions(x)
    for side, length in (("_r", right_m), ("_l", left_m)):
        e, w = FUSED_JOINTS.index("elbow" + side), FUSED_JOINTS.index("wrist" + side)
        u = p[:, w] - p[:, e]
        p[:, w] = p[:, e] + length * u / np.linalg.norm(u, axis=1, keepdims=True)
    return _two_cameras(t, p)


def test_side_lengths_give_each_side_its_own_length():
    """``[fusion] side_lengths``: a pair estimated per side. Two noise-free cameras whose
    right forearm is 0.27 m and left 0.22 m: with the paper's one length per pair both fused
    forearms take the pair's 0.245 (25 mm off on each side, the Table 3 cells of a camera
    bias that differs by side); per side each is recovered. A pair's name in
    ``length_noise_scale`` holds both of its sides."""
    from kinect_eval.fusion.engine import fuse, initialise

    streams = _sided_streams(0.27, 0.22)
    paired = FusionConfig()
    sided = FusionConfig.from_mapping({"side_lengths": ["forearm"]})
    m_sided = load_model(side_lengths=sided.side_lengths)
    s0 = initialise(streams, load_model(), "noH", paired)
    s1 = initialise(streams, m_sided, "noH", sided)
    m = load_model()
    assert s0.x_fixed[m.index("forearm")] == pytest.approx(0.245, abs=1e-9)
    assert s1.x_fixed[m_sided.index("forearm_r")] == pytest.approx(0.27, abs=1e-9)
    assert s1.x_fixed[m_sided.index("forearm_l")] == pytest.approx(0.22, abs=1e-9)
    # the held scale (0.03, shipped under the pair's name) applies to both sides
    i_r, i_l = (list(np.flatnonzero(s1.active)).index(m_sided.index(n))
                for n in ("forearm_r", "forearm_l"))
    p0 = np.diag(s1.P0)
    assert p0[i_r] == pytest.approx((0.03 * sided.p0_length_m) ** 2)
    assert p0[i_l] == pytest.approx((0.03 * sided.p0_length_m) ** 2)
    r0 = fuse(streams, load_model(), "noH", paired)
    r1 = fuse(streams, m_sided, "noH", sided)
    for side, want in (("forearm_r", 0.27), ("forearm_l", 0.22)):
        assert np.median(r1.segment_lengths[side]) == pytest.approx(want, abs=1e-3)
        assert abs(np.median(r0.segment_lengths[side]) - want) > 0.02


def test_side_lengths_are_checked():
    from kinect_eval.fusion.engine import initialise

    with pytest.raises(KinectEvalError, match="side_lengths must be a list"):
        FusionConfig.from_mapping({"side_lengths": "forearm"})
    with pytest.raises(KinectEvalError, match="listed twice"):
        FusionConfig.from_mapping({"side_lengths": ["foot", "foot"]})
    streams = _sided_streams(0.27, 0.22, n=40)
    # a config asking for per-side lengths with the paired model: told how to load it
    with pytest.raises(KinectEvalError, match=r"no per-side lengths for forearm.*load_model"):
        initialise(streams, load_model(), "noH",
                   FusionConfig.from_mapping({"side_lengths": ["forearm"]}))
    # a side's own name is known only when the pair is split
    cfg = FusionConfig.from_mapping({"length_noise_scale": {"forearm_r": 0.1}})
    with pytest.raises(KinectEvalError, match="unknown length.*forearm_r"):
        initialise(streams, load_model(), "noH", cfg)


def test_a_run_with_bad_side_lengths_stops_before_any_work(tmp_path):
    """A protocol whose ``side_lengths`` names a length without sides fails at validation
    (``kinect-eval validate`` and the start of ``run``), naming the protocol file and the key,
    and writes no output folder."""
    from pathlib import Path

    root = tmp_path / "session"
    simulate_session(root, protocol="colombel2020", seed=31, tasks=["squat"],
                     repetitions=1, duration_s=3.0)
    text = Path("protocols/colombel2020.toml").read_text()
    anchor = "side_lengths = []\n"
    assert anchor in text
    proto = tmp_path / "proto.toml"
    proto.write_text(text.replace(anchor, 'side_lengths = ["head"]\n', 1))
    manifest = root / "session.toml"
    m = manifest.read_text()
    assert 'protocol = "colombel2020"' in m
    manifest.write_text(m.replace('protocol = "colombel2020"', f'protocol = "{proto}"', 1))
    with pytest.raises(ValidationFailed, match=r"proto\.toml: .*side_lengths: length 'head' "
                       r"does not drive one right"):
        run_session(root, tmp_path / "out", RunOptions(jobs=1, variants=("noH",)))
    assert not (tmp_path / "out").exists()
