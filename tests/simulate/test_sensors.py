"""Each sensor model's statistics, recovered from the written files, match its parameters."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.io.azure import load_azure_json
from kinect_eval.io.kinect2_csv import load_kinect2_csv
from kinect_eval.io.tables import read_joint_centres_csv
from kinect_eval.segments import segment_lengths
from kinect_eval.simulate.api import simulate_session
from kinect_eval.simulate.protocol import SensorSpec, load_simulation_protocol
from kinect_eval.simulate.recordings import simulate_arrays
from kinect_eval.simulate.truth import TRUTH_JOINTS
from kinect_eval.simulate.writer import write_session

NAMES = ("spine_base", "neck", "hip_l", "hip_r", "knee_l", "knee_r", "shoulder_l", "shoulder_r")


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "S"
    simulate_session(out, seed=11, tasks=["squat"], repetitions=2)
    return out


def _cams(session: Path) -> dict:
    return json.loads((session / "truth" / "cameras.json").read_text())


def _load(session: Path, sid: str):
    if sid.startswith("k2"):
        return load_kinect2_csv(session / "kinect2" / f"{sid}_squat.csv")
    return load_azure_json(session / "azure" / f"{sid}_squat.json")


def _rest_second_differences(rec, names) -> np.ndarray:
    """Second differences over consecutive frames during both rests, (K, n, 3) metres."""
    p = rec.canonical(list(names))
    t = rec.time_s
    rest = (t < t[0] + 1.2) | (t > t[-1] - 1.2)
    d = np.diff(t)
    ok = (np.abs(d[:-1] - 1 / 30) < 0.012) & (np.abs(d[1:] - 1 / 30) < 0.012) & rest[2:]
    dd = p[2:] - 2 * p[1:-1] + p[:-2]
    return dd[ok]


@pytest.mark.parametrize("sid", ["k2_0", "az_0"])
def test_white_jitter_sd_is_recovered_per_camera_axis(clean_session: Path, sid: str) -> None:
    rec = _load(clean_session, sid)
    dd = _rest_second_differences(rec, ("spine_base", "hip_l", "hip_r", "neck", "knee_l",
                                        "knee_r", "shoulder_l", "shoulder_r"))
    robust = 1.4826 * np.median(np.abs(dd.reshape(-1, 3)), axis=0) / np.sqrt(6.0)
    expected = np.array(_cams(clean_session)["sensors"][sid]["white_sd_m"])
    # white SD grows as (distance / 2.5 m)^2: the joints sit 2.5-2.6 m from the camera
    assert robust == pytest.approx(expected * 1.04, rel=0.15)


@pytest.mark.parametrize("sid", ["k2_0", "k2_m80", "az_p80"])
def test_clock_jitter_is_recovered_from_the_stamps(session: Path, sid: str) -> None:
    rec = _load(session, sid)
    d = np.diff(rec.time_s)
    d = d[np.abs(d - 1 / 30) < 0.5 / 30]            # drop the gaps of lost frames
    jitter = np.std(d - 1 / 30) / np.sqrt(2.0)
    expected = _cams(session)["sensors"][sid]["clock_jitter_sd_s"]
    assert jitter == pytest.approx(expected, rel=0.25)


def _estimate_offset(session: Path, sid: str) -> float:
    cams = _cams(session)
    rec = _load(session, sid)
    cam = cams["sensors"][sid]
    rot, pos = np.array(cam["rotation_cam_to_lab"]), np.array(cam["position_m"])
    p_lab = rec.canonical(list(NAMES)) @ rot.T + pos
    truth = read_joint_centres_csv(session / "truth" / "squat_joints.csv")
    ref = truth.select(list(NAMES))
    best, best_cost = 0.0, np.inf
    for off in np.arange(-0.15, 0.15, 0.001):
        t = rec.time_s - off
        inside = (t > truth.time_s[0]) & (t < truth.time_s[-1])
        r = np.stack([[np.interp(t[inside], truth.time_s, ref[:, j, a]) for a in range(3)]
                      for j in range(len(NAMES))], axis=0).transpose(2, 0, 1)
        res = p_lab[inside] - r
        res -= np.nanmean(res, axis=0)
        cost = float(np.nanmean(res ** 2))
        if cost < best_cost:
            best, best_cost = float(off), cost
    return best


@pytest.fixture(scope="module")
def clean_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The squat seen by error-free trackers (white jitter and clocks kept): the stamps alone
    must then explain the data."""
    proto = load_simulation_protocol("colombel2020")
    models = {}
    for name, m in proto.models.items():
        zero = {c: {j: (0.0, 0.0, 0.0) for j in cells} for c, cells in m.joint_error.items()}
        models[name] = dataclasses.replace(
            m, joint_error=zero, length_error={}, other_bias_m=0.0, other_slow_m=0.0,
            pelvis_slow_m=0.0, spine_base_offset_m=np.zeros(3), glitch_probability=0.0)
    proto = dataclasses.replace(proto, models=models)
    out = tmp_path_factory.mktemp("clean") / "S"
    write_session(simulate_arrays(proto, 4, tasks=["squat"], repetitions=2), out)
    return out


@pytest.mark.parametrize("sid", ["k2_0", "k2_p80", "az_m80"])
def test_clock_offset_is_recovered_from_the_motion(clean_session: Path, sid: str) -> None:
    true = _cams(clean_session)["trials"]["squat"][sid]["time_offset_s"]
    assert _estimate_offset(clean_session, sid) == pytest.approx(true, abs=0.003)


def test_clock_offset_is_large_for_kinect2_small_for_azure(session: Path) -> None:
    offs = _cams(session)["trials"]["squat"]
    assert abs(offs["az_0"]["time_offset_s"]) < 0.015
    assert max(abs(offs[k]["time_offset_s"]) for k in ("k2_0", "k2_m80", "k2_p80")) > 0.015


def test_kinect2_offsets_are_unsynchronised_azure_shared(session: Path) -> None:
    offs = {k: v["time_offset_s"] for k, v in _cams(session)["trials"]["squat"].items()}
    az = [offs["az_0"], offs["az_m80"], offs["az_p80"]]
    assert max(az) - min(az) < 0.001                     # daisy chain: sub-ms apart
    k2 = [offs["k2_0"], offs["k2_m80"], offs["k2_p80"]]
    assert max(k2) - min(k2) > 0.002                     # each its own clock


def test_far_side_joints_are_inferred_for_the_side_kinect2(session: Path) -> None:
    front = _load(session, "k2_0")
    left = _load(session, "k2_m80")                      # the subject's left side
    tr0 = front.canonical_tracked(["elbow_r", "knee_r", "elbow_l", "knee_l"]).mean(axis=0)
    tr = left.canonical_tracked(["elbow_r", "knee_r", "elbow_l", "knee_l"]).mean(axis=0)
    assert np.all(tr0 > 0.95)
    assert tr[1] < 0.3 and tr[3] > 0.9                   # far knee inferred, near knee not
    assert tr[0] < tr[2]
    az = _load(session, "az_m80")
    assert not az.has_state and np.all(az.state == -1)


def test_errors_are_mostly_systematic_and_grow_when_occluded(session: Path) -> None:
    proto = load_simulation_protocol("colombel2020")
    arr = simulate_arrays(proto, 11, tasks=["squat"], repetitions=2, with_markers=False)
    ct = arr.trials[0].cameras["k2_m80"]
    cam = arr.cameras["k2_m80"]

    def err(joint: str) -> np.ndarray:
        est = ct.positions_m[:, ct.layout.canonical_index(joint)] @ cam.rotation.T
        return est + cam.position_m - ct.truth_m[:, TRUTH_JOINTS.index(joint)]

    for joint in ("knee_r", "wrist_r", "elbow_l"):
        e = err(joint)
        e = e - e.mean(axis=0)
        lag = 10
        rho = np.sum(e[lag:] * e[:-lag]) / np.sum(e * e)
        assert rho > 0.5, joint                           # correlated over a third of a second
    neck = err("neck")
    assert np.linalg.norm(neck.mean(axis=0)) > 0.05       # the tracker's neck sits elsewhere
    assert np.linalg.norm(neck.mean(axis=0)) > 2 * neck.std(axis=0).max()


def test_occlusion_gain_scales_the_slow_error_of_occluded_joints() -> None:
    proto = load_simulation_protocol("colombel2020")
    out = {}
    for gain in (1.0, 2.0):
        m = proto.models["kinect2"]
        cells = {c: {j: (0.0, 0.05 if j == "wrist_r" else 0.0, 0.0) for j in v}
                 for c, v in m.joint_error.items()}
        m = dataclasses.replace(m, joint_error=cells, length_error={}, occlusion_gain=gain,
                                white_sd_m=np.zeros(3), glitch_probability=0.0)
        p = dataclasses.replace(proto, models={**proto.models, "kinect2": m},
                                sensors=(SensorSpec("k2_m80", "kinect2", -80.0),))
        arr = simulate_arrays(p, 3, tasks=["squat"], repetitions=2, with_markers=False)
        ct, cam = arr.trials[0].cameras["k2_m80"], arr.cameras["k2_m80"]
        est = ct.positions_m[:, ct.layout.canonical_index("wrist_r")] @ cam.rotation.T
        out[gain] = (np.linalg.norm(est + cam.position_m - ct.truth_m[:, TRUTH_JOINTS.index(
            "wrist_r")], axis=1), ct.occluded[:, TRUTH_JOINTS.index("wrist_r")])
    (e1, occ), (e2, _) = out[1.0], out[2.0]
    full, free = occ > 0.99, occ < 0.01
    assert full.sum() > 30 and free.sum() > 30
    assert np.median(e2[full] / e1[full]) == pytest.approx(2.0, rel=0.2)
    assert np.median(e2[free] / e1[free]) == pytest.approx(1.0, abs=0.02)


def test_kinect2_lengths_vary_more_than_azure_lengths(session: Path) -> None:
    names = list(TRUTH_JOINTS)
    sd = {}
    for sid in ("k2_0", "az_0"):
        seg = segment_lengths(_load(session, sid).canonical(names), names)
        sd[sid] = np.mean([np.nanstd(v) for v in seg.values()])
    assert sd["k2_0"] > 1.8 * sd["az_0"]


def test_camera_axes_follow_each_sdk(session: Path) -> None:
    k2 = _load(session, "k2_0").canonical(["head", "spine_base", "hip_l", "hip_r"])
    az = _load(session, "az_0").canonical(["head", "spine_base", "hip_l", "hip_r"])
    assert np.all(k2[:, 0, 1] > k2[:, 1, 1])             # Kinect 2: Y up
    assert np.all(az[:, 0, 1] < az[:, 1, 1])             # Azure: Y down
    assert np.median(k2[:, 1, 2]) == pytest.approx(2.5, abs=0.15)   # Z forward, ~2.5 m
    # facing the subject: its left hip is on the camera's right
    assert np.median(k2[:, 2, 0] - k2[:, 3, 0]) < 0       # Kinect 2 X = camera's left
    assert np.median(az[:, 2, 0] - az[:, 3, 0]) > 0       # Azure X = camera's right


def test_lost_frames_match_the_truth_file(session: Path) -> None:
    cams = _cams(session)["trials"]["squat"]
    for sid in ("k2_0", "az_m80"):
        rec = _load(session, sid)
        span = round((rec.time_s[-1] - rec.time_s[0]) * 30) + 1
        assert span - rec.n_frames == cams[sid]["n_lost"]
        assert rec.n_frames == cams[sid]["n_frames"]


def test_kinect2_seen_from_behind_swaps_left_and_right() -> None:
    proto = load_simulation_protocol("colombel2020")
    back = dataclasses.replace(proto, sensors=(
        SensorSpec(id="k2_back", model="kinect2", placement_deg=180.0),
        SensorSpec(id="az_back", model="azure_kinect", placement_deg=180.0)))
    arr = simulate_arrays(back, 2, tasks=["stepping"], repetitions=1, with_markers=False)
    k2 = arr.trials[0].cameras["k2_back"]
    az = arr.trials[0].cameras["az_back"]
    assert k2.n_swapped > 0.9 * k2.instant_s.size and az.n_swapped == 0
    cam = arr.cameras["k2_back"]
    hip_l = k2.positions_m[:, k2.layout.canonical_index("hip_l")] @ cam.rotation.T + cam.position_m
    truth_r = k2.truth_m[:, TRUTH_JOINTS.index("hip_r")]
    truth_l = k2.truth_m[:, TRUTH_JOINTS.index("hip_l")]
    assert np.median(np.linalg.norm(hip_l - truth_r, axis=1)) < np.median(
        np.linalg.norm(hip_l - truth_l, axis=1))
