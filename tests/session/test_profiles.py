"""Stress profiles and the simulator features they use: swaps, bias frames, pelvis errors,
bursts of lost frames, field of view, placements off the fitted ones."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import KinectEvalError, ManifestError
from kinect_eval.io.toml_out import dumps_toml
from kinect_eval.session.manifest_file import load_session
from kinect_eval.session.profiles import apply_profile
from kinect_eval.session.protocol_file import (
    known_profiles,
    load_profile,
    read_protocol_table,
)
from kinect_eval.simulate.api import simulate_session, temporary_session
from kinect_eval.simulate.fit import camera_canonical
from kinect_eval.simulate.protocol import (
    SensorSpec,
    SimulationProtocol,
    load_simulation_protocol,
    parse_protocol,
)
from kinect_eval.simulate.recordings import simulate_arrays
from kinect_eval.simulate.sensors import CameraPose, outside_fov
from kinect_eval.simulate.truth import TRUTH_JOINTS, pose_at

REQUIRED = {"hip_errors", "bias_camera", "bias_world", "bias_body", "near_1m5", "far_4m",
            "short_subject", "tall_subject", "loss_bursts", "swaps", "placements_45",
            "placements_100"}


def _sim(profile: str) -> SimulationProtocol:
    """The shipped protocol with a stress profile merged in."""
    return load_simulation_protocol("colombel2020", profile)


def test_the_issue_s_profiles_are_shipped_and_each_parses() -> None:
    assert REQUIRED <= set(known_profiles())
    base = load_simulation_protocol("colombel2020")
    for name in known_profiles():
        p = _sim(name)
        assert p.profile == name
        assert p.table["profile"]["description"] and p.table["profile"]["breaks"]
        assert p.table != base.table
    assert _sim("placements_45").fusion["placements_deg"] == [-45, 45]
    assert {s.placement_deg for s in _sim("placements_100").sensors} \
        == {0.0, -100.0, 100.0}
    assert _sim("tall_subject").subject["stature_mean_m"] == 1.95
    assert _sim("far_4m").cameras["distance_m"] == 4.0
    assert _sim("bias_camera").models["azure_kinect"].bias_frame \
        == "camera"


def test_a_misspelt_override_key_is_an_error_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "typo.toml"
    bad.write_text('name = "typo"\n[override.sensor_models.kinect2]\nswap_rate_per_mn = 3.0\n')
    with pytest.raises(ManifestError, match=r"typo\.toml.*swap_rate_per_mn"):
        _sim(bad)
    with pytest.raises(KinectEvalError, match="unknown stress profile 'nope'.*swaps"):
        load_profile("nope")
    bad.write_text('name = "x"\n[override.sensor_models.kinect2]\nbias_frame = "moon"\n')
    with pytest.raises(ManifestError, match="bias_frame must be one of"):
        _sim(bad)


def test_merge_replaces_scalars_and_arrays_and_keeps_the_rest() -> None:
    _, base = read_protocol_table("colombel2020")
    prof = {"name": "t", "override": {"cameras": {"distance_m": 3.0},
                                      "sensors": [{"id": "a", "model": "kinect2",
                                                   "placement_deg": 10.0}]}}
    out = apply_profile(base, prof)
    assert out["cameras"]["distance_m"] == 3.0
    assert out["cameras"]["height_m"] == base["cameras"]["height_m"]
    assert out["sensors"] == [{"id": "a", "model": "kinect2", "placement_deg": 10.0}]
    assert base["cameras"]["distance_m"] == 2.5           # the input is not modified


def test_dumps_toml_round_trips_through_tomllib() -> None:
    for name in ("placements_45", "swaps"):
        d = _sim(name).table
        assert tomllib.loads(dumps_toml(d)) == d


def test_a_profile_session_carries_its_merged_protocol(tmp_path: Path) -> None:
    s = simulate_session(tmp_path / "S", seed=1, tasks=["squat"], repetitions=1,
                         profile="placements_45", true_offsets=True)
    assert s.profile == "placements_45"
    sess = load_session(s.root)
    assert sess.protocol_path == (s.root / "protocol.toml").resolve() or \
        sess.protocol_path.name == "protocol.toml"
    written = tomllib.loads((s.root / "protocol.toml").read_text())
    assert written["fusion"]["placements_deg"] == [-45, 45]
    assert written["profile"]["name"] == "placements_45"
    assert {x.id for x in sess.sensors} == {"k2_0", "k2_m45", "k2_p45", "az_0", "az_m45",
                                            "az_p45"}
    offs = sess.trials[0].time_offsets_s
    assert offs["k2_m45"] == pytest.approx(s.time_offsets_s["squat"]["k2_m45"])


def test_temporary_session_is_removed_on_exit() -> None:
    with temporary_session("colombel2020", "swaps", seed=2, tasks=["squat"],
                           repetitions=1) as s:
        root = s.root
        assert (root / "session.toml").is_file()
    assert not root.exists()


# ----------------------------------------------------------------------------- swaps
def _side_protocol(rate: float, placement: float = 90.0):
    proto = load_simulation_protocol("colombel2020")
    m = dataclasses.replace(proto.models["kinect2"], swap_rate_per_min=rate)
    return dataclasses.replace(proto, models={**proto.models, "kinect2": m},
                               sensors=(SensorSpec("k2_side", "kinect2", placement),))


def test_swap_episodes_exchange_a_chain_exactly_and_flag_it_tracked() -> None:
    # swaps draw from their own random stream: the same session without them is identical
    # outside the episodes and has the two chains exchanged inside
    with_sw = simulate_arrays(_side_protocol(30.0), 0, tasks=["stepping"], repetitions=8,
                              with_markers=False).trials[0].cameras["k2_side"]
    without = simulate_arrays(_side_protocol(0.0), 0, tasks=["stepping"], repetitions=8,
                              with_markers=False).trials[0].cameras["k2_side"]
    assert len(with_sw.swap_episodes) >= 3
    np.testing.assert_array_equal(with_sw.instant_s, without.instant_s)
    lay = with_sw.layout
    inside = np.zeros(with_sw.instant_s.size, dtype=bool)
    kinds = set()
    for a, b, kind in with_sw.swap_episodes:
        kinds.add(kind)
        assert 0.3 - 0.04 <= b - a <= 1.0 + 0.04
        sel = (with_sw.instant_s >= a - 1e-9) & (with_sw.instant_s <= b + 1e-9)
        inside |= sel
        chain = ("hip", "knee", "ankle", "foot") if kind == "leg" else (
            "shoulder", "elbow", "wrist")
        for j in chain:
            il, ir = lay.canonical_index(f"{j}_l"), lay.canonical_index(f"{j}_r")
            np.testing.assert_array_equal(with_sw.positions_m[sel, il],
                                          without.positions_m[sel, ir])
            np.testing.assert_array_equal(with_sw.positions_m[sel, ir],
                                          without.positions_m[sel, il])
            assert np.all(with_sw.state[sel, il] == 2) and np.all(with_sw.state[sel, ir] == 2)
    assert kinds == {"leg", "arm"}
    np.testing.assert_array_equal(with_sw.positions_m[~inside], without.positions_m[~inside])


def test_swap_rate_follows_the_view_factor() -> None:
    # Poisson count of episodes: about rate x side-on minutes (minus the episodes' own time)
    side = simulate_arrays(_side_protocol(6.0), 7, with_markers=False)
    n = sum(len(t.cameras["k2_side"].swap_episodes) for t in side.trials)
    minutes = sum(t.timing.duration_s for t in side.trials) / 60.0
    expected = 6.0 * minutes * (1 - 6.0 / 60 * 0.65)      # the factor is ~1 at 90°
    assert abs(n - expected) < 4 * np.sqrt(expected) + 1, (n, expected)
    front = simulate_arrays(_side_protocol(6.0, 0.0), 7, with_markers=False)
    assert sum(len(t.cameras["k2_side"].swap_episodes) for t in front.trials) == 0


def test_the_default_protocol_swaps_the_side_kinect2_only() -> None:
    proto = load_simulation_protocol("colombel2020")
    assert proto.models["kinect2"].swap_rate_per_min > 0
    assert proto.models["azure_kinect"].swap_rate_per_min == 0
    arr = simulate_arrays(proto, 0, with_markers=False)
    eps = {sid: sum(len(t.cameras[sid].swap_episodes) for t in arr.trials)
           for sid in ("k2_0", "k2_m80", "k2_p80", "az_m80", "az_p80")}
    assert eps["k2_0"] == eps["az_m80"] == eps["az_p80"] == 0
    assert eps["k2_m80"] + eps["k2_p80"] > 0


# ----------------------------------------------------------------------------- biases
def _bias_only(frame: str):
    """Only the joints' systematic biases (no slow error, jitter, glitches, swaps)."""
    proto = load_simulation_protocol("colombel2020")
    m = dataclasses.replace(
        proto.models["kinect2"], bias_frame=frame, toward_camera_weight=0.0,
        other_bias_m=0.15, other_slow_m=0.0, white_sd_m=np.zeros(3), glitch_probability=0.0,
        swap_rate_per_min=0.0, frame_loss_probability=0.0)
    return dataclasses.replace(proto, models={**proto.models, "kinect2": m},
                               sensors=(SensorSpec("k2_m80", "kinect2", -80.0),
                                        SensorSpec("k2_p80", "kinect2", 80.0)))


@pytest.mark.parametrize("frame", ["camera", "world", "body", "segment"])
def test_a_bias_is_fixed_in_the_frame_it_is_declared_in(frame: str) -> None:
    arr = simulate_arrays(_bias_only(frame), 3, tasks=["tilt"], repetitions=2,
                          with_markers=False)
    tr = arr.trials[0]
    head = TRUTH_JOINTS.index("head")                     # no length imposed on the head
    errs = {}
    for sid in ("k2_m80", "k2_p80"):
        ct, cam = tr.cameras[sid], arr.cameras[sid]
        est = camera_canonical(ct.positions_m, ct.layout, TRUTH_JOINTS)[:, head]
        err_lab = est @ cam.rotation.T + cam.position_m - ct.truth_m[:, head]
        pelvis = pose_at(arr.subject, tr.timing, ct.instant_s).frames["pelvis"]
        norm = np.linalg.norm(err_lab, axis=1)
        assert norm.min() > 0.01 and np.ptp(norm) < 1e-9   # a bias of constant size
        errs[sid] = {"camera": err_lab @ cam.rotation, "world": err_lab,
                     "body": np.einsum("nji,nj->ni", pelvis, err_lab)}
    for sid, by_frame in errs.items():
        for name, e in by_frame.items():
            spread = np.ptp(e, axis=0).max()
            # a camera is static: fixed in its axes is fixed in the lab too
            fixed = name == frame or {name, frame} == {"camera", "world"}
            assert (spread < 1e-9) if fixed else (spread > 5e-3), (sid, name, spread)
    a, b = errs["k2_m80"], errs["k2_p80"]
    if frame in ("camera", "world"):      # one direction for the model, in those axes
        np.testing.assert_allclose(a[frame][0], b[frame][0], atol=1e-12)
        other = "world" if frame == "camera" else "camera"
        assert np.abs(a[other][0] - b[other][0]).max() > 5e-3
    else:                                 # each camera its own direction
        assert np.abs(a["body"][0] - b["body"][0]).max() > 5e-3


def test_pelvis_errors_make_the_hips_as_bad_as_the_other_joints() -> None:
    def hip_err(profile: str | None) -> float:
        p = _sim(profile)
        arr = simulate_arrays(p, 4, tasks=["squat"], repetitions=2, with_markers=False)
        ct, cam = arr.trials[0].cameras["k2_m80"], arr.cameras["k2_m80"]
        j = [TRUTH_JOINTS.index(n) for n in ("hip_l", "hip_r", "spine_base")]
        est = camera_canonical(ct.positions_m, ct.layout, TRUTH_JOINTS)[:, j]
        return float(np.linalg.norm(est @ cam.rotation.T + cam.position_m
                                    - ct.truth_m[:, j], axis=2).mean())

    base, stressed = hip_err(None), hip_err("hip_errors")
    assert base < 0.04 and stressed > 0.05 and stressed > 1.8 * base


# ----------------------------------------------------------------------------- other
def test_loss_bursts_drop_runs_of_frames() -> None:
    base = simulate_arrays(load_simulation_protocol("colombel2020"), 6, tasks=["waving"],
                           with_markers=False).trials[0].cameras["az_m80"]
    burst = simulate_arrays(_sim("loss_bursts"), 6, tasks=["waving"],
                            with_markers=False).trials[0].cameras["az_m80"]
    assert burst.n_burst_lost > 0 and base.n_burst_lost == 0
    assert burst.n_lost == base.n_lost + burst.n_burst_lost
    gaps = np.diff(burst.instant_s) * 30.0
    assert gaps.max() >= 0.2 * 30 and np.diff(base.instant_s).max() * 30 < 4


def test_field_of_view_marks_points_outside_it() -> None:
    cam = CameraPose("c", "kinect2", 0.0, np.zeros(3), np.eye(3))   # camera axes = lab axes
    pts = np.array([[[0.0, 0.0, 2.0], [np.tan(np.radians(34)) * 2, 0.0, 2.0],
                     [np.tan(np.radians(36)) * 2, 0.0, 2.0], [0.0, np.tan(np.radians(31)) * 2,
                                                               2.0], [0.0, 0.0, -1.0]]])
    np.testing.assert_array_equal(outside_fov(cam, pts, (70.0, 60.0))[0],
                                  [False, False, True, True, True])
    near = simulate_arrays(_sim("near_1m5"), 1, tasks=["squat"],
                           repetitions=1, with_markers=False).trials[0].cameras["k2_0"]
    foot = near.layout.canonical_index("foot_l")
    assert np.mean(near.state[:, foot] == 1) > 0.5        # feet out of view: Inferred


def test_unfitted_placements_interpolate_the_fitted_tables() -> None:
    m = load_simulation_protocol("colombel2020").models["kinect2"]
    mid = m.joint_error_at(-40.0)
    a, b = m.joint_error["raw_0"]["knee_l"], m.joint_error["raw_m80"]["knee_l"]
    assert mid["knee_l"] == pytest.approx(tuple((x + y) / 2 for x, y in zip(a, b, strict=True)))
    assert m.joint_error_at(-100.0) == m.joint_error["raw_m80"]
    assert m.joint_error_at(100.0) == m.joint_error["raw_p80"]
    assert m.joint_error_at(80.0) == m.joint_error["raw_p80"]


def test_parse_protocol_of_a_merged_table_equals_load_protocol() -> None:
    path, d = read_protocol_table("colombel2020", "far_4m")
    assert parse_protocol(path, d).cameras == _sim("far_4m").cameras
