"""Reference joint centres: each rule inverted on random bodies, invariances, NaN, real files."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.errors import KinectEvalError, MarkerSetError
from kinect_eval.recordings import MarkerRecording
from kinect_eval.reference.centres import (
    REFERENCE_JOINTS,
    MarkerSet,
    elbow_no_medial,
    hip_bell,
    hip_harrington,
    pelvic_frame,
    reference_joint_centres,
    shoulder_rab,
)
from kinect_eval.reference.markersets import load_marker_set
from kinect_eval.segments import segment_lengths

RATE = 100.0


# ------------------------------------------------------------------------------------------
# A synthetic body: joint centres first, then markers placed by inverting each rule
# ------------------------------------------------------------------------------------------


def _rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3, 3) uniformly random rotations (columns = axes)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)], axis=1),
        np.stack([2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)], axis=1),
        np.stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)], axis=1),
    ], axis=2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rand_unit(rng: np.random.Generator, n: int) -> np.ndarray:
    return _unit(rng.normal(size=(n, 3)))


def _perp_unit(rng: np.random.Generator, axis: np.ndarray) -> np.ndarray:
    """Random unit vectors perpendicular to each row of ``axis``."""
    r = rng.normal(size=axis.shape)
    a = _unit(axis)
    return _unit(r - np.sum(r * a, axis=1, keepdims=True) * a)


def make_body(
    rng: np.random.Generator,
    n: int,
    marker_set: MarkerSet,
    *,
    hip_method: str = "bell",
    widths_mm: dict[str, float] | None = None,
) -> tuple[MarkerRecording, dict[str, np.ndarray]]:
    """Random postures and body sizes: ``(markers, true joint centres)``, metres.

    Every frame has its own pelvis pose, body scale and limb directions. The markers the set
    names are placed so that each rule gives back the chosen centre: Bell/Harrington written
    out here from the published coefficients, Rab's shoulder, midpoints, and the Plug-in Gait
    chord construction when the set has no medial markers.
    """
    w = {"marker_diameter_mm": 14.0, "elbow_width_mm": 70.0, "knee_width_mm": 100.0,
         "ankle_width_mm": 70.0, **(widths_mm or {})}
    scale = rng.uniform(0.8, 1.25, size=(n, 1))
    rp = _rotations(rng, n)
    x, y, z = rp[:, :, 0], rp[:, :, 1], rp[:, :, 2]
    origin = rng.uniform(-2, 2, size=(n, 3)) + np.array([0, 0, 1.0])
    d = 0.24 * scale * rng.uniform(0.9, 1.1, size=(n, 1))
    depth = 0.16 * scale * rng.uniform(0.85, 1.15, size=(n, 1))
    m: dict[str, np.ndarray] = {}
    m["asis_l"], m["asis_r"] = origin - 0.5 * d * z, origin + 0.5 * d * z
    # mid-PSIS behind mid-ASIS along -x, any sideways offset (removed by the orthogonalisation)
    psis_mid = origin - depth * x + rng.uniform(-0.02, 0.02, size=(n, 1)) * z
    half = rng.uniform(0.03, 0.05, size=(n, 1))
    m["psis_l"], m["psis_r"] = psis_mid - half * z, psis_mid + half * z
    m["sacrum"] = psis_mid
    t: dict[str, np.ndarray] = {}
    if hip_method == "bell":
        base = origin + d * (-0.19 * x - 0.30 * y)
        lat = 0.36 * d * z
    else:
        pd = np.linalg.norm(origin - psis_mid, axis=1, keepdims=True)
        base = origin + (-0.24 * pd - 0.0099) * x + (-0.30 * d - 0.0109) * y
        lat = (0.33 * d + 0.0073) * z
    t["hip_l"], t["hip_r"] = base - lat, base + lat
    t["spine_base"] = 0.5 * (t["hip_l"] + t["hip_r"])

    # trunk: its own orientation
    rt = _rotations(rng, n)
    v, fwd, side = rt[:, :, 1], rt[:, :, 0], rt[:, :, 2]
    t["neck"] = t["spine_base"] + 0.5 * scale * v + 0.05 * rng.normal(size=(n, 3))
    q = 0.02 * rng.normal(size=(n, 3))
    m["c7"], m["clav"] = t["neck"] - 0.06 * fwd + q, t["neck"] + 0.06 * fwd - q
    low = t["neck"] - rng.uniform(0.2, 0.35, size=(n, 1)) * scale * v
    q2 = 0.02 * rng.normal(size=(n, 3))
    m["t10"], m["strn"] = low - 0.1 * fwd + q2, low + 0.1 * fwd - q2
    t["shoulder_l"] = t["neck"] - 0.18 * scale * side + 0.02 * rng.normal(size=(n, 3))
    t["shoulder_r"] = t["neck"] + 0.18 * scale * side + 0.02 * rng.normal(size=(n, 3))
    biac = np.linalg.norm(t["shoulder_r"] - t["shoulder_l"], axis=1, keepdims=True)
    m["acromion_l"] = t["shoulder_l"] + 0.17 * biac * v
    m["acromion_r"] = t["shoulder_r"] + 0.17 * biac * v
    head = t["neck"] + 0.2 * scale * v
    t["head"] = head
    offs = 0.08 * rng.normal(size=(n, 3, 3))
    m["head_front_l"], m["head_front_r"], m["head_back_l"] = (head + offs[:, i] for i in range(3))
    m["head_back_r"] = head - offs.sum(axis=1)

    dia = w["marker_diameter_mm"]
    for s in ("l", "r"):
        sh = t[f"shoulder_{s}"]
        upper = _rand_unit(rng, n)
        elbow = sh + 0.29 * scale * upper
        # forearm at 25..150 degrees of flexion from straight, so the arm plane is defined
        perp = _perp_unit(rng, upper)
        ang = rng.uniform(np.radians(25), np.radians(150), size=(n, 1))
        fore = np.cos(ang) * upper + np.sin(ang) * perp
        wrist = elbow + 0.26 * scale * fore
        t[f"elbow_{s}"], t[f"wrist_{s}"] = elbow, wrist
        e2 = _rand_unit(rng, n)
        m[f"wrist_radial_{s}"] = wrist + 0.03 * e2
        m[f"wrist_ulnar_{s}"] = wrist - 0.03 * e2
        knee = t[f"hip_{s}"] + 0.42 * scale * _rand_unit(rng, n)
        ankle = knee + 0.40 * scale * _rand_unit(rng, n)
        t[f"knee_{s}"], t[f"ankle_{s}"] = knee, ankle
        t[f"foot_{s}"] = ankle + 0.15 * scale * _rand_unit(rng, n)
        m[f"toe_{s}"] = t[f"foot_{s}"]
        m[f"heel_{s}"] = ankle - 0.05 * _rand_unit(rng, n)
        for joint, centre, prox, wand in (
            ("knee", knee, t[f"hip_{s}"], "thigh"),
            ("ankle", ankle, knee, "tibia"),
        ):
            if marker_set.has_medial_for(joint):
                e = _rand_unit(rng, n)
                half_w = rng.uniform(0.03, 0.06, size=(n, 1))
                m[f"{joint}_lat_{s}"] = centre + half_w * e
                m[f"{joint}_med_{s}"] = centre - half_w * e
            else:  # chord construction: marker perpendicular to the segment, wand beyond it
                delta = (w[f"{joint}_width_mm"] + dia) / 2000.0
                e = _perp_unit(rng, prox - centre)
                m[f"{joint}_lat_{s}"] = centre + delta * e
                tau = rng.uniform(0.3, 0.7, size=(n, 1))
                lam = tau * delta + rng.uniform(0.02, 0.08, size=(n, 1))
                m[f"{wand}_{s}"] = prox + tau * (centre - prox) + lam * e
        if marker_set.has_medial_for("elbow"):
            e = _rand_unit(rng, n)
            m[f"elbow_lat_{s}"] = elbow + 0.035 * e
            m[f"elbow_med_{s}"] = elbow - 0.035 * e
        else:  # solve elbow_no_medial(sh, ELB, wrist) = elbow for ELB by fixed-point iteration
            delta = (w["elbow_width_mm"] + dia) / 2000.0
            sgn = 1.0 if s == "r" else -1.0
            medial = sgn * _unit(np.cross(sh - elbow, wrist - elbow))
            elb = elbow - delta * medial
            for _ in range(80):
                elb = elb + (elbow - elbow_no_medial(sh, elb, wrist, delta, s))
            m[f"elbow_lat_{s}"] = elb
    for k in ("thigh", "tibia"):
        for s in ("l", "r"):
            m.setdefault(f"{k}_{s}", t[f"knee_{s}"] + 0.1)  # unused with medial markers
    labels = tuple(marker_set.labels[k] for k in marker_set.labels if k in m)
    pos = np.stack([m[k] for k in marker_set.labels if k in m], axis=1)
    rec = MarkerRecording(
        labels=labels, rate_hz=RATE, time_s=np.arange(n) / RATE, positions_m=pos,
        valid=np.isfinite(pos).all(axis=2),
    )
    return rec, t


def _with(rec: MarkerRecording, positions: np.ndarray) -> MarkerRecording:
    return MarkerRecording(
        labels=rec.labels, rate_hz=rec.rate_hz, time_s=rec.time_s, positions_m=positions,
        valid=np.isfinite(positions).all(axis=2),
    )


def _err(jc, truth: dict[str, np.ndarray]) -> float:
    return max(float(np.max(np.abs(jc.joint(j) - truth[j]))) for j in REFERENCE_JOINTS)


# ------------------------------------------------------------------------------------------
# Rules recover known centres
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("set_name", ["plugin_gait_medial", "plugin_gait", "plugin_gait_sacr"])
@pytest.mark.parametrize("hip_method", ["bell", "harrington"])
def test_inverted_rules_give_back_centres(rng, set_name, hip_method):
    ms = load_marker_set(set_name)
    widths = {"knee_width_mm": 112.0, "ankle_width_mm": 74.0, "elbow_width_mm": 66.0,
              "marker_diameter_mm": 9.5}
    rec, truth = make_body(rng, 200, ms, hip_method=hip_method, widths_mm=widths)
    jc = reference_joint_centres(rec, ms, hip_method=hip_method, measurements=widths)
    assert jc.names == REFERENCE_JOINTS and jc.positions_m.shape == (200, 17, 3)
    assert np.isfinite(jc.positions_m).all()
    assert _err(jc, truth) < 1e-9
    if ms.has_medial:
        assert jc.notes == ()
    else:
        assert any("medial markers are missing" in note for note in jc.notes)
        # the widths given are used (and not the defaults)
        assert "knee width 112 mm" in " ".join(jc.notes)


def test_fallback_uses_defaults_and_says_so(rng):
    ms = load_marker_set("plugin_gait")
    rec, truth = make_body(rng, 30, ms)  # built with the default widths
    jc = reference_joint_centres(rec, ms)
    assert _err(jc, truth) < 1e-9
    note = " ".join(jc.notes)
    assert "knee width 100 mm (default)" in note and "marker diameter 14 mm (default)" in note
    # another knee width: the centre is (120 + 14) / 2 mm from KNE, at a right angle to the thigh
    jc2 = reference_joint_centres(rec, ms, measurements={"knee_width_mm": 120.0})
    kne = rec.marker("RKNE")
    knee2 = jc2.joint("knee_r")
    np.testing.assert_allclose(np.linalg.norm(knee2 - kne, axis=1), 0.067, atol=1e-12)
    np.testing.assert_allclose(
        np.sum((jc2.joint("hip_r") - knee2) * (kne - knee2), axis=1), 0.0, atol=1e-12)
    assert np.all(np.linalg.norm(knee2 - jc.joint("knee_r"), axis=1) > 0.009)


def test_bell_published_numbers():
    # pelvis aligned with the lab axes: x anterior, y superior, z right; inter-ASIS 0.25 m
    lasi, rasi = np.array([[0.0, 0.0, -0.125]]), np.array([[0.0, 0.0, 0.125]])
    psis = np.array([[-0.16, 0.03, 0.0]])  # a PSIS higher than the ASIS tilts the frame
    o, x, y, z = pelvic_frame(lasi, rasi, np.array([[-0.16, 0.0, 0.01]]))
    np.testing.assert_allclose(np.vstack([x, y, z]), np.eye(3), atol=1e-15)
    hl, hr = hip_bell(lasi, rasi, np.array([[-0.16, 0.0, 0.01]]))
    # 19 % posterior, 30 % inferior (not 19 %), 36 % lateral of 0.25 m
    np.testing.assert_allclose(hr[0], [-0.0475, -0.075, 0.09], atol=1e-15)
    np.testing.assert_allclose(hl[0], [-0.0475, -0.075, -0.09], atol=1e-15)
    # with a tilted PSIS line the offsets follow the pelvic frame, not the lab
    _, x2, y2, _ = pelvic_frame(lasi, rasi, psis)
    hl2, hr2 = hip_bell(lasi, rasi, psis)
    np.testing.assert_allclose(hr2[0], 0.25 * (-0.19 * x2[0] - 0.30 * y2[0]) + [0, 0, 0.09])


def test_harrington_published_numbers():
    lasi, rasi = np.array([[0.0, 0.0, -0.125]]), np.array([[0.0, 0.0, 0.125]])
    psis_mid = np.array([[-0.16, 0.0, 0.0]])  # PD = 160 mm, PW = 250 mm
    hl, hr = hip_harrington(lasi, rasi, psis_mid)
    # x = -0.24*160 - 9.9 = -48.3 mm; y = -0.30*250 - 10.9 = -85.9 mm; z = 0.33*250 + 7.3
    np.testing.assert_allclose(hr[0], [-0.0483, -0.0859, 0.0898], atol=1e-12)
    np.testing.assert_allclose(hl[0], [-0.0483, -0.0859, -0.0898], atol=1e-12)


def test_rab_shoulder_numbers():
    lsho, rsho = np.array([[-0.2, 1.5, 0.0]]), np.array([[0.2, 1.5, 0.0]])
    c7, clav = np.array([[0.0, 1.55, -0.08]]), np.array([[0.0, 1.45, 0.08]])
    t10, strn = np.array([[0.0, 1.25, -0.1]]), np.array([[0.0, 1.15, 0.1]])
    sl, sr = shoulder_rab(lsho, rsho, c7, clav, t10, strn)
    # trunk axis is +y, 17 % of 0.4 m = 0.068 m below each acromion
    np.testing.assert_allclose(sl[0], [-0.2, 1.432, 0.0], atol=1e-15)
    np.testing.assert_allclose(sr[0], [0.2, 1.432, 0.0], atol=1e-15)


def test_elbow_fallback_is_medial_and_nan_when_collinear():
    # right-handed lab, x = subject's left, y up, z forward (Kinect 2 like); forearm forward
    sh_r = np.array([[-0.2, 1.4, 0.0], [-0.2, 1.4, 0.0]])
    elb_r = np.array([[-0.245, 1.1, 0.0], [-0.2, 1.1, 0.0]])  # lateral = -x for the right arm
    wrist_r = np.array([[-0.2, 1.1, 0.25], [-0.2, 0.85, 0.0]])  # flexed; collinear
    j = elbow_no_medial(sh_r, elb_r, wrist_r, 0.042, "r")
    assert j[0, 0] > elb_r[0, 0] + 0.03  # moved medially (+x)
    assert abs(np.linalg.norm(j[0] - elb_r[0]) - 0.042) < 1e-12
    assert abs(np.dot(sh_r[0] - j[0], elb_r[0] - j[0])) < 1e-12  # right angle at the centre
    assert np.isnan(j[1]).all()
    sh_l, elb_l = sh_r * [-1, 1, 1], elb_r * [-1, 1, 1]
    jl = elbow_no_medial(sh_l, elb_l, wrist_r * [-1, 1, 1], 0.042, "l")
    assert jl[0, 0] < elb_l[0, 0] - 0.03  # left arm: medial is -x
    assert np.isnan(jl[1]).all()


# ------------------------------------------------------------------------------------------
# Invariances
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("set_name", ["plugin_gait_medial", "plugin_gait"])
@pytest.mark.parametrize("hip_method", ["bell", "harrington"])
def test_rigid_motion_invariance(rng, set_name, hip_method):
    ms = load_marker_set(set_name)
    rec, _ = make_body(rng, 40, ms, hip_method=hip_method)
    jc = reference_joint_centres(rec, ms, hip_method=hip_method)
    rot = _rotations(rng, 1)[0]
    shift = rng.uniform(-5, 5, size=3)
    moved = _with(rec, rec.positions_m @ rot.T + shift)
    jc2 = reference_joint_centres(moved, ms, hip_method=hip_method)
    np.testing.assert_allclose(jc2.positions_m, jc.positions_m @ rot.T + shift, atol=1e-9)


@pytest.mark.parametrize("set_name", ["plugin_gait_medial", "plugin_gait"])
@pytest.mark.parametrize("hip_method", ["bell", "harrington"])
def test_units_invariance(rng, set_name, hip_method):
    ms = load_marker_set(set_name)
    rec, _ = make_body(rng, 40, ms, hip_method=hip_method)
    jc = reference_joint_centres(rec, ms, hip_method=hip_method)
    in_mm = np.round(rec.positions_m * 1000.0, 6)  # what a file in mm would hold
    from_mm = _with(rec, in_mm / 1000.0)
    from_m = _with(rec, np.round(rec.positions_m, 9))
    a = reference_joint_centres(from_mm, ms, hip_method=hip_method).positions_m
    b = reference_joint_centres(from_m, ms, hip_method=hip_method).positions_m
    np.testing.assert_allclose(a, b, atol=1e-8)
    np.testing.assert_allclose(a, jc.positions_m, atol=1e-8)


# ------------------------------------------------------------------------------------------
# NaN propagation and gap filling
# ------------------------------------------------------------------------------------------

#: joint -> landmarks it needs (written independently of the implementation)
DEPENDS_MEDIAL = {
    "hip_l": "asis_l asis_r psis_l psis_r", "hip_r": "asis_l asis_r psis_l psis_r",
    "spine_base": "asis_l asis_r psis_l psis_r", "neck": "c7 clav",
    "head": "head_front_l head_front_r head_back_l head_back_r",
    "shoulder_l": "acromion_l acromion_r c7 clav t10 strn",
    "shoulder_r": "acromion_l acromion_r c7 clav t10 strn",
    "elbow_l": "elbow_lat_l elbow_med_l", "elbow_r": "elbow_lat_r elbow_med_r",
    "wrist_l": "wrist_radial_l wrist_ulnar_l", "wrist_r": "wrist_radial_r wrist_ulnar_r",
    "knee_l": "knee_lat_l knee_med_l", "knee_r": "knee_lat_r knee_med_r",
    "ankle_l": "ankle_lat_l ankle_med_l", "ankle_r": "ankle_lat_r ankle_med_r",
    "foot_l": "toe_l", "foot_r": "toe_r",
}
PELVIS = "asis_l asis_r psis_l psis_r"
TRUNK = "acromion_l acromion_r c7 clav t10 strn"
DEPENDS_PLAIN = {
    **DEPENDS_MEDIAL,
    "elbow_l": f"elbow_lat_l wrist_radial_l wrist_ulnar_l {TRUNK}",
    "elbow_r": f"elbow_lat_r wrist_radial_r wrist_ulnar_r {TRUNK}",
    "knee_l": f"knee_lat_l thigh_l {PELVIS}", "knee_r": f"knee_lat_r thigh_r {PELVIS}",
    "ankle_l": f"ankle_lat_l tibia_l knee_lat_l thigh_l {PELVIS}",
    "ankle_r": f"ankle_lat_r tibia_r knee_lat_r thigh_r {PELVIS}",
}


@pytest.mark.parametrize("set_name", ["plugin_gait_medial", "plugin_gait"])
def test_nan_exactly_where_markers_are_missing(rng, set_name):
    ms = load_marker_set(set_name)
    depends = DEPENDS_MEDIAL if ms.has_medial else DEPENDS_PLAIN
    n = 60
    rec, _ = make_body(rng, n, ms)
    pos = rec.positions_m.copy()
    gone: dict[str, np.ndarray] = {}
    for k in ms.required_landmarks():
        frames = rng.choice(n, size=2, replace=False)
        pos[frames, rec.labels.index(ms.labels[k]), :] = np.nan
        gone[k] = np.zeros(n, dtype=bool)
        gone[k][frames] = True
    jc = reference_joint_centres(_with(rec, pos), ms)
    for j in REFERENCE_JOINTS:
        expected = np.zeros(n, dtype=bool)
        for k in depends[j].split():
            expected |= gone[k]
        got = np.isnan(jc.joint(j))
        assert (got.any(axis=1) == expected).all(), j
        assert (got.all(axis=1) == expected).all(), j


def test_invalid_flag_counts_as_missing(rng):
    ms = load_marker_set("plugin_gait_medial")
    rec, _ = make_body(rng, 10, ms)
    valid = rec.valid.copy()
    valid[4, rec.labels.index("LTOE")] = False
    rec2 = MarkerRecording(labels=rec.labels, rate_hz=RATE, time_s=rec.time_s,
                           positions_m=rec.positions_m, valid=valid)
    foot_l = reference_joint_centres(rec2, ms).joint("foot_l")
    assert np.isnan(foot_l[4]).all() and np.isfinite(np.delete(foot_l, 4, axis=0)).all()


def test_gap_filling_short_gaps_only(rng):
    ms = load_marker_set("plugin_gait_medial")
    n = 200
    # smooth motion: a fixed body translating along a cubic path
    rec, _ = make_body(rng, 1, ms)
    tt = np.arange(n) / RATE
    path = np.stack([0.3 * tt ** 3 - 0.2 * tt, 0.05 * tt ** 2, 0.1 * tt], axis=1)
    pos = rec.positions_m[0][None, :, :] + path[:, None, :]
    full = _with(MarkerRecording(labels=rec.labels, rate_hz=RATE, time_s=tt,
                                 positions_m=pos, valid=np.ones(pos.shape[:2], bool)), pos)
    ref = reference_joint_centres(full, ms).joint("knee_l")
    holed = pos.copy()
    i = rec.labels.index("LKNM")
    holed[50:58, i] = np.nan   # 0.08 s: filled
    holed[100:125, i] = np.nan  # 0.25 s: left as NaN
    rec_h = _with(full, holed)
    plain = reference_joint_centres(rec_h, ms)
    assert np.isnan(plain.joint("knee_l")[50:58]).all()
    jc = reference_joint_centres(rec_h, ms, fill_gaps_max_s=0.1)
    k = jc.joint("knee_l")
    np.testing.assert_allclose(k[50:58], ref[50:58], atol=1e-9)  # a cubic is reproduced
    assert np.isnan(k[100:125]).all() and np.isfinite(np.delete(k, range(100, 125), 0)).all()
    share = 8 / (n * len(ms.required_landmarks()))
    assert any(f"{100 * share:.2f} %" in note for note in jc.notes)


# ------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------


def test_missing_label_error_names_landmark_label_and_file_labels(rng):
    ms = load_marker_set("plugin_gait_medial")
    rec, _ = make_body(rng, 5, ms)
    keep = [i for i, lab in enumerate(rec.labels) if lab != "LKNM"]
    labels = tuple(rec.labels[i] for i in keep)
    bad = MarkerRecording(labels=labels, rate_hz=RATE, time_s=rec.time_s,
                          positions_m=rec.positions_m[:, keep], valid=rec.valid[:, keep])
    with pytest.raises(MarkerSetError) as exc:
        reference_joint_centres(bad, ms)
    msg = str(exc.value)
    assert "'knee_med_l'" in msg and "'LKNM'" in msg and "RKNM" in msg and "LASI" in msg
    assert "plugin_gait_medial" in msg


def test_renamed_label_suggests_close_match(rng):
    ms = load_marker_set("plugin_gait")
    rec, _ = make_body(rng, 5, ms)
    labels = tuple("L_ASI" if lab == "LASI" else lab for lab in rec.labels)
    bad = MarkerRecording(labels=labels, rate_hz=RATE, time_s=rec.time_s,
                          positions_m=rec.positions_m, valid=rec.valid)
    with pytest.raises(MarkerSetError, match=r"'asis_l' looks for label 'LASI' \(close: L_ASI"):
        ms.check(bad)


def test_bad_options(rng):
    ms = load_marker_set("plugin_gait")
    rec, _ = make_body(rng, 5, ms)
    with pytest.raises(KinectEvalError, match="hip method"):
        reference_joint_centres(rec, ms, hip_method="davis")
    with pytest.raises(KinectEvalError, match="knee_width_mm"):
        reference_joint_centres(rec, ms, measurements={"knee_width_mm": -3})


def test_set_without_head_gives_nan_head_and_a_note(rng):
    full = load_marker_set("plugin_gait_medial")
    labels = {k: v for k, v in full.labels.items() if not k.startswith("head_")}
    ms = MarkerSet(name="nohead", labels=labels)
    rec, truth = make_body(rng, 5, full)
    jc = reference_joint_centres(rec, ms)
    assert np.isnan(jc.joint("head")).all()
    np.testing.assert_allclose(jc.joint("neck"), truth["neck"], atol=1e-12)
    assert any("head" in note and "NaN" in note for note in jc.notes)


# ------------------------------------------------------------------------------------------
# Real recordings from other labs
# ------------------------------------------------------------------------------------------

REAL = [
    ("pycgm/Movement_trial.c3d", "plugin_gait", None),
    ("gaitalytics/test_small.c3d", "plugin_gait_sacr", None),
    ("kineticstoolkit/kinematics_tennis_serve.c3d", "plugin_gait", "Derrick"),
]


@pytest.mark.parametrize(("rel", "set_name", "subject"), REAL)
@pytest.mark.parametrize("hip_method", ["bell", "harrington"])
def test_real_files_adult_ranges(real_data, rel, set_name, subject, hip_method):
    from kinect_eval.io.c3d import load_c3d

    rec = load_c3d(real_data / rel, subject=subject)
    ms = load_marker_set(set_name)
    jc = reference_joint_centres(rec, ms, hip_method=hip_method)
    assert any("medial markers are missing" in note for note in jc.notes)
    seg = segment_lengths(jc.positions_m, jc.names)
    inter_hip = np.nanmedian(np.linalg.norm(jc.joint("hip_r") - jc.joint("hip_l"), axis=1))
    assert 0.12 < inter_hip < 0.25
    for s in ("l", "r"):
        assert 0.33 < np.nanmedian(seg[f"upper_leg_{s}"]) < 0.55
        assert 0.30 < np.nanmedian(seg[f"lower_leg_{s}"]) < 0.50
        assert 0.20 < np.nanmedian(seg[f"upper_arm_{s}"]) < 0.40
        assert 0.18 < np.nanmedian(seg[f"forearm_{s}"]) < 0.35
    # hips below and behind mid-ASIS, each on its own side, in the pelvic frame
    lab = {k: rec.marker(ms.labels[k]) for k in ms.required_landmarks()}
    mid_psis = (0.5 * (lab["psis_l"] + lab["psis_r"]) if ms.has_psis else lab["sacrum"])
    o, x, y, z = pelvic_frame(lab["asis_l"], lab["asis_r"], mid_psis)
    for s, sign in (("l", -1.0), ("r", 1.0)):
        rel_hip = jc.joint(f"hip_{s}") - o
        assert np.nanmedian(np.sum(rel_hip * x, axis=1)) < -0.02  # posterior
        assert np.nanmedian(np.sum(rel_hip * y, axis=1)) < -0.04  # inferior
        assert sign * np.nanmedian(np.sum(rel_hip * z, axis=1)) > 0.05  # lateral, own side
    # knees below hips and ankles below knees: trunk axis up, in the lab
    up = np.nanmedian(jc.joint("neck") - jc.joint("spine_base"), axis=0)
    up /= np.linalg.norm(up)
    for s in ("l", "r"):
        assert np.nanmedian((jc.joint(f"hip_{s}") - jc.joint(f"knee_{s}")) @ up) > 0.25
        assert np.nanmedian((jc.joint(f"knee_{s}") - jc.joint(f"ankle_{s}")) @ up) > 0.25


def test_fallback_matches_vicon_plugin_gait(real_data):
    """Movement_trial.c3d holds Vicon's own Plug-in Gait outputs: femur/tibia/humerus origins
    (FEO = knee centre, TIO = ankle centre, HUO = elbow centre) and the proximal centres
    (FEP = hip, HUP = shoulder), with the subject's widths in PROCESSING. Fed with Vicon's
    proximal centres and widths, the fallback rules must give Vicon's centres."""
    import ezc3d

    from kinect_eval.reference.centres import (
        ankle_no_medial,
        knee_no_medial,
        midpoint,
        plugin_gait_offset_m,
    )

    c = ezc3d.c3d(str(real_data / "pycgm" / "Movement_trial.c3d"))
    labels = list(c["parameters"]["POINT"]["LABELS"]["value"])
    pts = c["data"]["points"][:3].transpose(2, 1, 0) / 1000.0

    def g(name: str) -> np.ndarray:
        return pts[:, labels.index(name), :]

    proc = c["parameters"]["PROCESSING"]

    def width(name: str) -> float:
        return float(proc[name]["value"][0])

    for s, side in (("L", "l"), ("R", "r")):
        knee = knee_no_medial(g(f"{s}FEP"), g(f"{s}KNE"), g(f"{s}THI"),
                              plugin_gait_offset_m(width(f"{s}KneeWidth"), 14.0))
        ankle = ankle_no_medial(g(f"{s}FEO"), g(f"{s}ANK"), g(f"{s}TIB"),
                                plugin_gait_offset_m(width(f"{s}AnkleWidth"), 14.0))
        wrist = midpoint(g(f"{s}WRA"), g(f"{s}WRB"))
        elbow = elbow_no_medial(g(f"{s}HUP"), g(f"{s}ELB"), wrist,
                                plugin_gait_offset_m(width(f"{s}ElbowWidth"), 14.0), side)
        for mine, vicon in ((knee, "FEO"), (ankle, "TIO"), (elbow, "HUO")):
            d = np.linalg.norm(mine - g(f"{s}{vicon}"), axis=1)
            assert np.nanmax(d) < 1e-5, (s, vicon, np.nanmax(d))  # 0.01 mm (float32 file)


def test_real_gaps_give_nan_exactly_there(real_data):
    from kinect_eval.io.c3d import load_c3d

    rec = load_c3d(real_data / "kineticstoolkit" / "kinematics_tennis_serve_nan.c3d",
                   subject="Derrick")
    ms = load_marker_set("plugin_gait")
    jc = reference_joint_centres(rec, ms)

    def gone(*landmarks: str) -> np.ndarray:
        return np.any([~np.isfinite(rec.marker(ms.labels[k])).all(axis=1) for k in landmarks],
                      axis=0)

    assert gone("acromion_r").any()  # the file's gaps are on RSHO
    for joint in REFERENCE_JOINTS:
        exp = gone(*DEPENDS_PLAIN[joint].split())
        np.testing.assert_array_equal(np.isnan(jc.joint(joint)).any(axis=1), exp, joint)
    assert np.isnan(jc.joint("elbow_l")).any() and not np.isnan(jc.joint("knee_l")).any()
    filled = reference_joint_centres(rec, ms, fill_gaps_max_s=0.1)
    assert np.isnan(filled.positions_m).sum() < np.isnan(jc.positions_m).sum()
    assert any(note.startswith("gap filling") for note in filled.notes)


# ------------------------------------------------------------------------------------------
# Partial and unilateral marker sets, virtual landmarks
# ------------------------------------------------------------------------------------------


def _subset(full: MarkerSet, keys: list[str], **virtual: tuple[str, ...]) -> MarkerSet:
    return MarkerSet(name="partial", labels={k: full.labels[k] for k in keys},
                     virtual=dict(virtual))


def test_one_acromion_shoulder_is_rab_s_on_a_symmetric_trunk():
    from kinect_eval.reference.centres import shoulder_one_acromion

    lsho, rsho = np.array([[-0.2, 1.5, 0.0]]), np.array([[0.2, 1.5, 0.0]])
    c7, clav = np.array([[0.0, 1.55, -0.08]]), np.array([[0.0, 1.45, 0.08]])
    t10, strn = np.array([[0.0, 1.25, -0.1]]), np.array([[0.0, 1.15, 0.1]])
    # 17 % of the 0.4 m bi-acromial width (twice 0.2 m from the trunk axis) = 0.068 m
    np.testing.assert_allclose(shoulder_one_acromion(rsho, c7, clav, t10, strn)[0],
                               [0.2, 1.432, 0.0], atol=1e-15)
    np.testing.assert_allclose(shoulder_one_acromion(lsho, c7, clav, t10, strn),
                               shoulder_rab(lsho, rsho, c7, clav, t10, strn)[0], atol=1e-15)


def test_a_right_arm_set_gives_the_right_arm_and_nothing_else(rng):
    full = load_marker_set("plugin_gait_medial")
    rec, truth = make_body(rng, 40, full)
    arm = ["acromion_r", "elbow_lat_r", "elbow_med_r", "wrist_radial_r", "wrist_ulnar_r",
           "c7", "clav", "t10", "strn"]
    jc = reference_joint_centres(rec, _subset(full, arm))
    for j in ("elbow_r", "wrist_r", "neck"):
        np.testing.assert_allclose(jc.joint(j), truth[j], atol=1e-12)
    assert np.isfinite(jc.joint("shoulder_r")).all()
    for j in ("shoulder_l", "elbow_l", "wrist_l", "hip_l", "hip_r", "spine_base", "knee_r"):
        assert np.isnan(jc.joint(j)).all(), j
    text = " ".join(jc.notes)
    assert "one acromion" in text and "hip_l" in text and "elbow_l" in text
    # without the medial marker, the elbow comes from this side's shoulder and wrist
    lateral_only = _subset(full, [k for k in arm if k != "elbow_med_r"])
    jc2 = reference_joint_centres(rec, lateral_only)
    assert np.isfinite(jc2.joint("elbow_r")).mean() > 0.9


def test_a_lower_limb_set_says_nothing_about_arms(rng):
    full = load_marker_set("plugin_gait_medial")
    rec, truth = make_body(rng, 30, full)
    legs = ["asis_l", "asis_r", "psis_l", "psis_r", "toe_l", "toe_r"] + [
        f"{j}_{m}_{s}" for j in ("knee", "ankle") for m in ("lat", "med") for s in "lr"]
    jc = reference_joint_centres(rec, _subset(full, legs))
    for j in ("hip_l", "hip_r", "spine_base", "knee_l", "knee_r", "ankle_l", "ankle_r",
              "foot_l", "foot_r"):
        np.testing.assert_allclose(jc.joint(j), truth[j], atol=1e-12)
    assert not any("medial markers are missing" in n for n in jc.notes)
    assert np.isnan(jc.joint("elbow_r")).all()


def test_a_virtual_landmark_is_the_mean_of_its_markers(rng):
    full = load_marker_set("plugin_gait_medial")
    rec, truth = make_body(rng, 20, full)
    # two markers placed 3 cm either side of the true toe: the virtual toe is their midpoint
    toe = rec.marker(full.labels["toe_l"])
    off = np.array([0.03, 0.0, 0.0])
    two = MarkerRecording(labels=(*rec.labels, "LFM1", "LFM5"), rate_hz=rec.rate_hz,
                          time_s=rec.time_s,
                          positions_m=np.concatenate([rec.positions_m, (toe + off)[:, None],
                                                      (toe - off)[:, None]], axis=1),
                          valid=np.ones((rec.n_frames, len(rec.labels) + 2), bool))
    keys = [k for k in full.labels if k != "toe_l"]
    jc = reference_joint_centres(two, _subset(full, keys, toe_l=("LFM1", "LFM5")))
    np.testing.assert_allclose(jc.joint("foot_l"), truth["foot_l"], atol=1e-12)
    with pytest.raises(MarkerSetError, match="both a label and virtual"):
        _subset(full, ["toe_l"], toe_l=("LFM1", "LFM5"))
