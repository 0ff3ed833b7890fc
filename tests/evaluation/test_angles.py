"""Joint angles from joint centres (kinect_eval.evaluation.angles).

Skeletons are posed here with scipy's Rotation at angles chosen in advance (never with the
angle code), and must give those angles back; the reference angles of a simulated session
must match the simulator's driving angles within what the markers' own error allows.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.evaluation.angles import (
    ANGLES,
    angle_error_stats,
    angle_errors_deg,
    joint_angles,
    table2_frames,
)
from kinect_eval.joints import RETAINED_JOINTS

NAMES = ["spine_base", "neck", "hip_r", "hip_l", "knee_r", "knee_l", "ankle_r", "ankle_l",
         "shoulder_r", "shoulder_l", "elbow_r", "elbow_l", "wrist_r", "wrist_l"]
DOWN = np.array([0.0, -1.0, 0.0])  # body coordinates: x left, y up, z forward


def _rx(deg: np.ndarray) -> Rotation:
    return Rotation.from_euler("x", np.asarray(deg, dtype=float)[:, None], degrees=True)


def _ry(deg: np.ndarray) -> Rotation:
    return Rotation.from_euler("y", np.asarray(deg, dtype=float)[:, None], degrees=True)


def _rz(deg: np.ndarray) -> Rotation:
    return Rotation.from_euler("z", np.asarray(deg, dtype=float)[:, None], degrees=True)


def _posed(rng: np.random.Generator, n: int, *, neck_lateral_m: float = 0.0,
           trunk_tilt_deg: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``n`` skeletons posed at random known angles, in a Z-up lab frame; returns the
    ``(n, J, 3)`` positions and the angles they were built with (degrees).

    Body coordinates: x the subject's left, y up, z forward (so the body frame of the paper is
    the identity there: hips on the x axis, the neck above the spine base). The leg: thigh
    ``R_x(-hip flexion) R_z(abduction) R_y(axial rotation) · down`` (a forward flexion about
    the left axis, abduction and axial rotation that the sagittal hip flexion must ignore),
    shank ``R_thigh R_x(knee flexion) · down``. The arm: upper arm ``R_y(plane) R_x(-elevation)
    R_y(axial) · down`` (elevation in any vertical plane), forearm ``R_arm R_x(-elbow) · down``.
    The body is then tilted by ``trunk_tilt_deg`` about a random horizontal axis, turned about
    the vertical and moved: the trunk's inclination is the tilt, the other angles unchanged.
    """
    want: dict[str, np.ndarray] = {}
    pts = {j: np.zeros((n, 3)) for j in NAMES}
    pts["neck"] = np.column_stack([np.full(n, neck_lateral_m), np.full(n, 0.52), np.zeros(n)])
    for s, sign in (("r", -1.0), ("l", 1.0)):
        hip = np.array([sign * 0.09, -0.04, 0.0])
        pts[f"hip_{s}"] = np.tile(hip, (n, 1))
        flex = rng.uniform(-30.0, 120.0, n)
        flex[:3] = (0.0, -20.0, 45.0)  # standing, extension (knee behind), flexion
        knee = rng.uniform(0.0, 150.0, n)
        knee[0] = 0.0  # a straight leg
        thigh = _rx(-flex) * _rz(rng.uniform(-30, 30, n)) * _ry(rng.uniform(-40, 40, n))
        pts[f"knee_{s}"] = hip + 0.43 * thigh.apply(DOWN)
        pts[f"ankle_{s}"] = pts[f"knee_{s}"] + 0.41 * (thigh * _rx(knee)).apply(DOWN)
        want[f"hip_flexion_{s}"], want[f"knee_flexion_{s}"] = flex, knee
        shoulder = np.array([sign * 0.18, 0.47, -0.01])
        pts[f"shoulder_{s}"] = np.tile(shoulder, (n, 1))
        elev = rng.uniform(0.0, 175.0, n)
        elev[:2] = (0.0, 90.0)
        elbow = rng.uniform(0.0, 150.0, n)
        elbow[0] = 0.0
        arm = _ry(rng.uniform(-180, 180, n)) * _rx(-elev) * _ry(rng.uniform(-60, 60, n))
        pts[f"elbow_{s}"] = shoulder + 0.29 * arm.apply(DOWN)
        pts[f"wrist_{s}"] = pts[f"elbow_{s}"] + 0.25 * (arm * _rx(-elbow)).apply(DOWN)
        want[f"shoulder_elevation_{s}"], want[f"elbow_flexion_{s}"] = elev, elbow
    tilt = rng.uniform(0.0, 70.0, n) if trunk_tilt_deg is None else trunk_tilt_deg
    axis = rng.uniform(0, 2 * np.pi, n)
    horizontal = np.column_stack([np.cos(axis), np.sin(axis), np.zeros(n)])
    # body (x left, y up, z forward) -> lab (X forward, Y left, Z up), then tilt, turn
    upright = Rotation.from_matrix([[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    lab = (_rz(rng.uniform(-180, 180, n)) * Rotation.from_rotvec(
        horizontal * np.radians(tilt)[:, None]) * upright)
    move = rng.uniform(-2.0, 2.0, (n, 3))
    positions = np.stack([lab.apply(pts[j]) + move for j in NAMES], axis=1)
    want["trunk_inclination"] = tilt
    return positions, want


@pytest.mark.parametrize("neck_lateral_m", [0.0, 0.04])
def test_posed_skeletons_give_their_angles_back(neck_lateral_m: float) -> None:
    rng = np.random.default_rng(11)
    pos, want = _posed(rng, 400, neck_lateral_m=neck_lateral_m)
    got = joint_angles(pos, NAMES)
    assert got.shape == (400, len(ANGLES))
    for k, a in enumerate(ANGLES):
        if a == "trunk_inclination" and neck_lateral_m:
            continue  # the neck beside the trunk axis: the trunk vector is no longer it
        np.testing.assert_allclose(got[:, k], want[a], rtol=0, atol=1e-9, err_msg=a)


def test_hip_flexion_sign_and_trunk_inclination() -> None:
    """The knee in front of the trunk is positive hip flexion, behind it negative; the trunk
    tilted by 30° from the lab's vertical reads 30° whichever way it leans."""
    rng = np.random.default_rng(3)
    pos, want = _posed(rng, 8, trunk_tilt_deg=np.full(8, 30.0))
    got = joint_angles(pos, NAMES)
    hip_r = got[:, ANGLES.index("hip_flexion_r")]
    assert hip_r[1] == pytest.approx(-20.0, abs=1e-9) and hip_r[2] == pytest.approx(45.0,
                                                                                     abs=1e-9)
    assert abs(hip_r[0]) < 1e-9 and abs(got[0, ANGLES.index("knee_flexion_r")]) < 1e-9
    np.testing.assert_allclose(got[:, ANGLES.index("trunk_inclination")], 30.0, atol=1e-9)
    np.testing.assert_allclose(got[:, ANGLES.index("hip_flexion_l")], want["hip_flexion_l"],
                               atol=1e-9)
    # a vertical other than +Z: the same skeleton against the lab's X axis
    x_up = joint_angles(pos, NAMES, vertical=(2.0, 0.0, 0.0))[:, 0]
    trunk = pos[:, NAMES.index("neck")] - pos[:, NAMES.index("spine_base")]
    expected = np.degrees(np.arccos(trunk[:, 0] / np.linalg.norm(trunk, axis=1)))
    np.testing.assert_allclose(x_up, expected, atol=1e-7)


def test_nan_in_nan_out() -> None:
    rng = np.random.default_rng(4)
    pos, _ = _posed(rng, 10)
    pos[2, NAMES.index("knee_r")] = np.nan      # the right knee lost in frame 2
    pos[5, NAMES.index("hip_l")] = np.nan       # the body frame lost in frame 5
    pos[7, NAMES.index("neck"), 1] = np.nan     # one coordinate of the neck in frame 7
    got = joint_angles(pos, NAMES)
    nan = {a: np.flatnonzero(np.isnan(got[:, k])).tolist() for k, a in enumerate(ANGLES)}
    assert nan["knee_flexion_r"] == [2] and nan["hip_flexion_r"] == [2, 5, 7]
    assert nan["knee_flexion_l"] == [5] and nan["hip_flexion_l"] == [5, 7]
    assert nan["shoulder_elevation_r"] == [5, 7] and nan["shoulder_elevation_l"] == [5, 7]
    assert nan["elbow_flexion_r"] == [] and nan["elbow_flexion_l"] == []
    assert nan["trunk_inclination"] == [7]
    # a joint the skeleton does not have: its angles NaN throughout, the others computed
    drop = [n for n in NAMES if n != "wrist_l"]
    part = joint_angles(pos[:, [NAMES.index(n) for n in drop]], drop)
    assert np.isnan(part[:, ANGLES.index("elbow_flexion_l")]).all()
    np.testing.assert_array_equal(np.delete(part, ANGLES.index("elbow_flexion_l"), axis=1),
                                  np.delete(got, ANGLES.index("elbow_flexion_l"), axis=1))
    # coincident joints (a zero-length vector) are undefined, not 0 or 180
    pos[0, NAMES.index("ankle_r")] = pos[0, NAMES.index("knee_r")]
    assert np.isnan(joint_angles(pos, NAMES)[0, ANGLES.index("knee_flexion_r")])


def test_errors_are_estimate_minus_reference() -> None:
    rng = np.random.default_rng(8)
    ref, want = _posed(rng, 50)
    est, got = _posed(np.random.default_rng(9), 50)
    angles, err = angle_errors_deg(est, NAMES, ref, NAMES)
    for k, a in enumerate(ANGLES):
        np.testing.assert_allclose(angles[:, k], got[a], atol=1e-9)
        np.testing.assert_allclose(err[:, k], got[a] - want[a], atol=1e-9)


def test_table2_frames_and_statistics() -> None:
    """A frame counts for an angle only where Table 2 scored each of its retained joints;
    the statistics against numpy on the kept values."""
    n = 6
    joint_err = np.ones((n, len(RETAINED_JOINTS)))
    joint_err[1, RETAINED_JOINTS.index("ankle_r")] = np.nan
    joint_err[3, RETAINED_JOINTS.index("hip_l")] = np.nan
    mask = table2_frames(joint_err)
    dropped = {a: [] for a in ANGLES}
    dropped["knee_flexion_r"] = [1]                  # its ankle
    for a in ("shoulder_elevation_r", "shoulder_elevation_l", "hip_flexion_r",
              "hip_flexion_l"):
        dropped[a] = [3]                             # the left hip: no body frame
    dropped["knee_flexion_l"] = [3]
    for k, a in enumerate(ANGLES):
        assert np.flatnonzero(~mask[:, k]).tolist() == dropped[a], a
    e = np.array([[1.0, -2.0], [3.0, np.nan], [-4.0, np.nan], [np.nan, np.nan]])
    st = angle_error_stats(e)
    v = np.array([1.0, 3.0, -4.0])
    assert st["mean_deg"][0] == pytest.approx(v.mean())
    assert st["sd_deg"][0] == pytest.approx(v.std())
    assert st["rmse_deg"][0] == pytest.approx(np.sqrt((v ** 2).mean()))
    assert st["mean_abs_deg"][0] == pytest.approx(np.abs(v).mean())
    assert st["n_frames"].tolist() == [3, 1]
    assert st["sd_deg"][1] == 0.0 and st["rmse_deg"][1] == 2.0
    empty = angle_error_stats(np.full((3, 1), np.nan))
    assert np.isnan(empty["mean_deg"][0]) and empty["n_frames"][0] == 0


def _arc_bound_deg(err_a_m: np.ndarray, len_a_m: np.ndarray, err_b_m: np.ndarray,
                   len_b_m: np.ndarray) -> np.ndarray:
    """The most the angle between two vectors can move when their ends move by ``err_a`` and
    ``err_b`` (metres, summed over both ends of each): a vector of length L whose end moves by
    e turns by at most asin(e / L), and the angle between two vectors by at most the sum."""
    return np.degrees(np.arcsin(np.minimum(1.0, err_a_m / len_a_m))
                      + np.arcsin(np.minimum(1.0, err_b_m / len_b_m)))


def test_reference_angles_of_a_simulated_session_match_the_driving_angles() -> None:
    """The simulator drives each elbow and knee by a flexion angle (simulate/truth.py
    ``channels``: ``elbow_*``, ``knee_*``). The elbow's joint centres follow it exactly; the
    knee centre rolls back along the femur with flexion (by 0.0085 × stature ×
    clip(flexion / 90°, 0, 1.4)), which tilts the hip→knee line back by atan(roll / thigh),
    so the joint-centre knee flexion is the driving angle minus that tilt. The reference from
    the session's markers (soft-tissue artefact, noise, gaps) then matches the driving angle
    within what its joint-centre errors allow, frame by frame (:func:`_arc_bound_deg`);
    measured on this session: at most 1.3°, RMS 0.26-0.53° per angle and trial."""
    from kinect_eval.recordings import MarkerRecording
    from kinect_eval.reference.centres import reference_joint_centres
    from kinect_eval.simulate.protocol import load_simulation_protocol
    from kinect_eval.simulate.recordings import simulate_arrays
    from kinect_eval.simulate.truth import TRUTH_JOINTS

    proto = load_simulation_protocol("colombel2020")
    arrays = simulate_arrays(proto, 3, tasks=["squat", "waving"], repetitions=2)
    subject = arrays.subject
    worst = 0.0
    for trial in arrays.trials:
        ch = trial.truth.channels
        rec = MarkerRecording(labels=trial.marker_labels, rate_hz=arrays.mocap_rate_hz,
                              time_s=trial.mocap_time_s, positions_m=trial.markers_m,
                              valid=np.isfinite(trial.markers_m).all(axis=2))
        ref = reference_joint_centres(rec, proto.marker_set_definition())
        names = list(ref.names)
        truth = trial.truth.joints_m[:, [TRUTH_JOINTS.index(j) for j in names]]
        got = joint_angles(ref.positions_m, names)
        exact = joint_angles(truth, names)
        for s in "rl":
            roll_m = 0.0085 * subject.stature_m * np.clip(ch[f"knee_{s}"] / (np.pi / 2), 0, 1.4)
            drive = {f"knee_flexion_{s}": np.degrees(
                         ch[f"knee_{s}"] - np.arctan2(roll_m, subject.length("thigh", s))),
                     f"elbow_flexion_{s}": np.degrees(ch[f"elbow_{s}"])}
            chains = {f"knee_flexion_{s}": (f"hip_{s}", f"knee_{s}", f"ankle_{s}"),
                      f"elbow_flexion_{s}": (f"shoulder_{s}", f"elbow_{s}", f"wrist_{s}")}
            for a, (p, j, d) in chains.items():
                k = ANGLES.index(a)
                # the truth's joint centres give the driving angle back exactly
                np.testing.assert_allclose(exact[:, k], drive[a], atol=1e-9, err_msg=a)
                ix = [names.index(x) for x in (p, j, d)]
                e = np.linalg.norm(ref.positions_m[:, ix] - truth[:, ix], axis=2)
                bound = _arc_bound_deg(
                    e[:, 0] + e[:, 1], np.linalg.norm(truth[:, ix[0]] - truth[:, ix[1]], axis=1),
                    e[:, 1] + e[:, 2], np.linalg.norm(truth[:, ix[2]] - truth[:, ix[1]], axis=1))
                diff = np.abs(got[:, k] - drive[a])
                ok = np.isfinite(diff)
                assert ok.mean() > 0.95, a  # gaps are short and rare
                assert np.all(diff[ok] <= bound[ok]), (trial.id, a)
                assert np.sqrt(np.mean(diff[ok] ** 2)) < 0.8, (trial.id, a)
                worst = max(worst, float(diff[ok].max()))
    assert 0.1 < worst < 2.0  # the markers' error is there, and small
