"""The second camera error model (``error_model = "literature"``): each term measured in the
simulated output against its parameter, determinism, the parsing of its keys, its profiles.

Every expectation is computed here from the parameters and from geometry this file works out
itself (depths, view angles and segment frames from the truth and the camera poses), never
from the model's own functions.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kinect_eval.errors import KinectEvalError, ManifestError
from kinect_eval.io.kinect2_csv import load_kinect2_csv
from kinect_eval.session.protocol_file import profiles_dir
from kinect_eval.simulate.api import simulate_session
from kinect_eval.simulate.protocol import (
    SensorSpec,
    SimulationProtocol,
    load_simulation_protocol,
)
from kinect_eval.simulate.recordings import SessionArrays, simulate_arrays
from kinect_eval.simulate.truth import TRUTH_JOINTS, pose_at

PROFILES = ("literature", "literature_far_side_3x", "literature_unequal",
            "literature_heavy_tails")
#: what each variant changes in the literature table of both models (the rest must be equal)
VARIANT_CHANGES: dict[str, dict[str, Any]] = {
    "literature_far_side_3x": {"far_side_gain": 3.0, "far_side_inferred_share": 0.5},
    "literature_heavy_tails": {"tail_dof": 3.0, "outlier_probability": 0.01,
                               "outlier_sd_mm": 250.0},
    "literature_unequal": {"camera_quality": {"kinect2": {"k2_p80": 2.0},
                                              "azure_kinect": {"az_p80": 2.0}}},
}
LIMBS = ("shoulder", "elbow", "wrist", "knee", "ankle", "foot")
DEG = np.pi / 180


def _protocol(sensors: list[tuple[str, float]], *, model: str = "kinect2",
              cameras: dict[str, Any] | None = None, **lit: Any) -> SimulationProtocol:
    """The literature profile with only ``sensors`` (id, placement) of ``model``, the camera
    settings ``cameras`` and the literature parameters ``lit`` replaced (``sd_m`` / ``offset_m``
    given as one value for every class)."""
    proto = load_simulation_protocol("colombel2020", "literature")
    m = proto.models[model]
    assert m.literature is not None and m.error_model == "literature"
    for key in ("sd_m", "offset_m"):
        if key in lit and not isinstance(lit[key], dict):
            lit[key] = {c: lit[key] for c in m.literature.sd_m}
    m = dataclasses.replace(m, literature=dataclasses.replace(m.literature, **lit))
    cams = {**proto.cameras, "pose_jitter_deg": 0.0, **(cameras or {})}
    return dataclasses.replace(proto, models={**proto.models, model: m}, cameras=cams,
                               sensors=tuple(SensorSpec(i, model, p) for i, p in sensors))


def _quiet(**lit: Any) -> dict[str, Any]:
    """Every term off (no offsets, noise, outliers, losses, modulations) but those in ``lit``."""
    base: dict[str, Any] = dict(
        offset_m=np.zeros(3), sd_m=(0.0, 0.0, 0.0), outlier_probability=0.0,
        lost_frame_probability=0.0, loss_burst_rate_per_min=0.0, quality_log_sd=0.0,
        depth_exponent=0.0, angle_gain=0.0, far_side_gain=1.0, depth_axis_ratio=1.0,
        tail_dof=np.inf, visible_inferred_share=0.0, flag_tau_s=0.0)
    return {**base, **lit}


def _simulate(proto: SimulationProtocol, seed: int = 5, tasks: list[str] | None = None,
              repetitions: int = 3) -> SessionArrays:
    return simulate_arrays(proto, seed, tasks=tasks or ["squat", "tilt"],
                           repetitions=repetitions, with_markers=False)


def _errors(arr: SessionArrays, sid: str, joints: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Per joint ``(K, 3)``: estimate minus truth in the camera's axes, pooled over trials."""
    cam = arr.cameras[sid]
    out: dict[str, list[np.ndarray]] = {j: [] for j in joints}
    for tr in arr.trials:
        ct = tr.cameras[sid]
        truth_cam = (ct.truth_m - cam.position_m) @ cam.rotation
        for j in joints:
            i = ct.layout.canonical_index(j)
            assert i is not None
            out[j].append(ct.positions_m[:, i] - truth_cam[:, TRUTH_JOINTS.index(j)])
    return {j: np.concatenate(v) for j, v in out.items()}


def _pooled(arr: SessionArrays, what: str, sid: str) -> np.ndarray:
    return np.concatenate([getattr(tr.cameras[sid], what) for tr in arr.trials])


def _view_cos(arr: SessionArrays, sid: str) -> np.ndarray:
    """(K,) cosine of the horizontal angle between the pelvis forward axis and the direction
    from the pelvis to the camera, computed from the truth."""
    out = []
    for tr in arr.trials:
        ct = tr.cameras[sid]
        pose = pose_at(arr.subject, tr.timing, ct.instant_s)
        fwd = pose.frames["pelvis"][:, :2, 0]
        to_cam = arr.cameras[sid].position_m[:2] - pose.joint("spine_base")[:, :2]
        out.append(np.sum(fwd * to_cam, axis=1)
                   / np.linalg.norm(fwd, axis=1) / np.linalg.norm(to_cam, axis=1))
    return np.concatenate(out)


# ----------------------------------------------------------------------------- noise terms
def test_noise_sd_grows_with_depth_as_the_power_law_says() -> None:
    sd, p, ref = 0.005, 2.0, 2.5
    depths, lateral, along = [], [], []
    for dist in (1.5, 4.0):
        proto = _protocol([("c", 0.0)], cameras={"distance_m": dist},
                          **_quiet(sd_m=(0.0, 0.0, sd), depth_exponent=p,
                                   reference_depth_m=ref, depth_axis_ratio=1.5))
        arr = _simulate(proto)
        cam = arr.cameras["c"]
        fwd = cam.rotation[:, 2]                       # Kinect 2: z forward
        for j, e in _errors(arr, "c", ("neck", "hip_l", "knee_r", "wrist_l")).items():
            truth = np.concatenate([t.cameras["c"].truth_m[:, TRUTH_JOINTS.index(j)]
                                    for t in arr.trials])
            depths.append((truth - cam.position_m) @ fwd)
            lateral.append(e[:, :2])
            along.append(e[:, 2])
    z = np.concatenate(depths)
    lat = np.concatenate(lateral)
    ax = np.concatenate(along)
    edges = np.quantile(z, np.linspace(0, 1, 7))
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (z >= a) & (z <= b)
        expected = sd * np.sqrt(np.mean((z[sel] / ref) ** (2 * p)))
        n = sel.sum() * 2
        measured = np.sqrt(np.mean(lat[sel] ** 2))
        assert abs(measured / expected - 1) < 4 / np.sqrt(2 * n) + 0.01, (a, b, measured)
        along_sd = np.sqrt(np.mean(ax[sel] ** 2))
        assert along_sd / expected == pytest.approx(1.5, rel=0.05)
    # the depth range spans both distances: the SD of the far camera is (4.0/1.5)^2 x more
    assert z.min() < 1.6 and z.max() > 3.9


def test_noise_sd_grows_with_the_view_angle() -> None:
    gain, sd = 1.0, 0.004
    proto = _protocol([("front", 0.0), ("side", -90.0)],
                      **_quiet(sd_m=(0.0, 0.0, sd), angle_gain=gain))
    arr = _simulate(proto)
    joints = ("neck", "hip_l", "knee_l", "knee_r", "elbow_r")
    rms = {}
    for sid in ("front", "side"):
        f = 1 + gain * (1 - _view_cos(arr, sid))
        e = np.concatenate([v / f[:, None] for v in _errors(arr, sid, joints).values()])
        rms[sid] = np.sqrt(np.mean(e ** 2))
        n = e.size
        assert rms[sid] / sd == pytest.approx(1.0, abs=4 / np.sqrt(2 * n) + 0.005)
    # side on (a pelvis yawing and pitching by a few degrees), the SD about twice the frontal
    assert np.all(np.abs(_view_cos(arr, "side")) < 0.2)
    assert np.all(_view_cos(arr, "front") > 0.98)


def test_far_side_joints_are_noisier_by_the_gain() -> None:
    proto = _protocol([("left", -90.0)], **_quiet(sd_m=(0.0, 0.0, 0.004), far_side_gain=3.0))
    arr = _simulate(proto)
    names = tuple(f"{c}_{s}" for c in LIMBS for s in "lr") + ("neck", "spine_base")
    e = _errors(arr, "left", names)
    rms = {j: np.sqrt(np.mean(v ** 2)) for j, v in e.items()}
    n = e["neck"].size
    tol = 4 * np.sqrt(2) / np.sqrt(2 * n)
    for c in LIMBS:            # camera on the subject's left: the right side is the far side
        assert rms[f"{c}_r"] / rms[f"{c}_l"] == pytest.approx(3.0, rel=tol + 0.01), c
        assert rms[f"{c}_l"] / 0.004 == pytest.approx(1.0, rel=tol + 0.01), c
    assert rms["neck"] / 0.004 == pytest.approx(1.0, rel=tol + 0.01)
    occ = _pooled(arr, "occluded", "left")
    assert np.all(occ[:, TRUTH_JOINTS.index("knee_r")] == 1.0)
    assert np.all(occ[:, TRUTH_JOINTS.index("knee_l")] == 0.0)


@pytest.mark.parametrize("share", [0.5, 0.7])
def test_the_share_of_occluded_samples_flagged_tracked_matches(share: float) -> None:
    proto = _protocol([("left", -90.0), ("front", 0.0)],
                      **_quiet(far_side_inferred_share=share, visible_inferred_share=0.05))
    arr = _simulate(proto)
    lay = arr.trials[0].cameras["left"].layout
    state = _pooled(arr, "state", "left")
    far = [lay.canonical_index(f"{c}_r") for c in LIMBS]
    near = [lay.canonical_index(f"{c}_l") for c in LIMBS]
    for idx, p_inferred in ((far, share), (near, 0.05)):
        s = state[:, idx].ravel()
        n = s.size
        bound = 4 * np.sqrt(p_inferred * (1 - p_inferred) / n)
        assert set(np.unique(s)) <= {1, 2}
        assert abs(np.mean(s == 2) - (1 - p_inferred)) < bound, (np.mean(s == 2), n)
    front = _pooled(arr, "state", "front")[:, far].ravel()
    assert abs(np.mean(front == 1) - 0.05) < 4 * np.sqrt(0.05 * 0.95 / front.size)


def test_flags_come_in_runs_with_flag_tau() -> None:
    proto = _protocol([("left", -90.0)], **_quiet(far_side_inferred_share=0.5, flag_tau_s=0.5))
    arr = _simulate(proto)
    lay = arr.trials[0].cameras["left"].layout
    s = np.concatenate([tr.cameras["left"].state[:, lay.canonical_index("knee_r")]
                        for tr in arr.trials])
    changes = np.count_nonzero(np.diff(s))
    assert len(s) / max(changes, 1) > 5          # independent flags: a change every 2 frames
    assert abs(np.mean(s == 2) - 0.5) < 0.15     # correlated samples: a looser bound


def test_the_white_part_has_student_t_tails() -> None:
    def kurtosis(dof: float) -> float:
        proto = _protocol([("c", 0.0)], **_quiet(sd_m=(0.0, 0.0, 0.004), tail_dof=dof))
        e = np.concatenate(list(_errors(_simulate(proto), "c", (
            "neck", "hip_l", "hip_r", "knee_l", "knee_r", "elbow_l", "elbow_r")).values()))
        x = e.ravel() / 0.004
        if dof > 4:                                   # a finite kurtosis: a stable variance
            assert np.mean(x ** 2) == pytest.approx(1.0, abs=0.05)     # unit variance
        return float(np.mean(x ** 4) / np.mean(x ** 2) ** 2)

    assert kurtosis(np.inf) == pytest.approx(3.0, abs=0.12)
    assert kurtosis(10.0) == pytest.approx(3 + 6 / (10 - 4), abs=0.35)
    assert kurtosis(3.0) > 6.0


def test_outliers_occur_at_their_probability_and_size() -> None:
    p, size = 0.02, 0.3
    proto = _protocol([("c", 0.0)], **_quiet(outlier_probability=p, outlier_sd_m=size))
    arr = _simulate(proto)
    e = np.concatenate(list(_errors(arr, "c", ("neck", "knee_l", "wrist_r")).values()))
    jumped = np.linalg.norm(e, axis=1) > 1e-9
    n = jumped.size
    assert abs(jumped.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
    assert np.sqrt(np.mean(e[jumped] ** 2)) == pytest.approx(size, rel=0.1)
    assert sum(tr.cameras["c"].n_glitches for tr in arr.trials) > 0


def test_the_correlated_part_is_ar1_with_its_time_constant() -> None:
    tau_s, rate = 0.3, 30.0
    proto = _protocol([("c", 0.0)], **_quiet(sd_m=(0.0, 0.02, 0.0), correlated_tau_s=tau_s))
    arr = _simulate(proto)
    series = []
    for tr in arr.trials:
        ct = tr.cameras["c"]
        assert np.allclose(np.diff(ct.instant_s), 1 / rate)       # no frame lost
        sub = dataclasses.replace(arr, trials=(tr,))
        series += [v for v in _errors(sub, "c", ("neck", "knee_l", "wrist_r", "hip_r")).values()]
    for lag in (1, 3, 9):
        a = np.concatenate([s[:-lag].ravel() for s in series])
        b = np.concatenate([s[lag:].ravel() for s in series])
        assert np.corrcoef(a, b)[0, 1] == pytest.approx(np.exp(-lag / (tau_s * rate)),
                                                        abs=0.04), lag
    allv = np.concatenate([s.ravel() for s in series])
    assert np.std(allv) == pytest.approx(0.02, rel=0.1)


def test_offsets_are_fixed_in_the_segment_and_mirrored() -> None:
    off = {c: np.zeros(3) for c in ("spine", "neck", "head", "clavicle", "shoulder", "elbow",
                                    "wrist", "hand", "hip", "knee", "ankle", "foot")}
    off["knee"] = np.array([0.03, 0.01, 0.02])
    off["elbow"] = np.array([0.0, 0.02, -0.01])
    proto = _protocol([("a", -80.0), ("b", 80.0)], **_quiet(offset_m=off))
    arr = _simulate(proto, tasks=["squat", "waving"], repetitions=2)
    frames = {"knee": "thigh", "elbow": "humerus"}
    for sid in ("a", "b"):
        cam = arr.cameras[sid]
        for c, seg in frames.items():
            for s, mirror in (("l", 1.0), ("r", -1.0)):
                j = f"{c}_{s}"
                lab = []
                for tr in arr.trials:
                    ct = tr.cameras[sid]
                    i = ct.layout.canonical_index(j)
                    est = ct.positions_m[:, i] @ cam.rotation.T + cam.position_m
                    err = est - ct.truth_m[:, TRUTH_JOINTS.index(j)]
                    rot = pose_at(arr.subject, tr.timing, ct.instant_s).frames[f"{seg}_{s}"]
                    local = np.einsum("nji,nj->ni", rot, err)
                    np.testing.assert_allclose(local, np.broadcast_to(
                        off[c] * [1.0, mirror, 1.0], local.shape), atol=1e-9)
                    lab.append(err)
                # fixed in the segment, it moves in the lab (squat: the thighs, waving: the arms)
                assert np.ptp(np.concatenate(lab), axis=0).max() > 5e-3, j


def test_each_camera_has_its_own_random_offset_the_same_in_every_trial() -> None:
    proto = _protocol([("a", 0.0), ("b", 0.0)], **_quiet(sd_m=(0.03, 0.0, 0.0)))
    arr = _simulate(proto, tasks=["squat", "tilt"], repetitions=1)
    hip = TRUTH_JOINTS.index("hip_l")
    local = {}
    for sid in ("a", "b"):
        cam = arr.cameras[sid]
        per_trial = []
        for tr in arr.trials:
            ct = tr.cameras[sid]
            est = ct.positions_m[:, ct.layout.canonical_index("hip_l")] @ cam.rotation.T \
                + cam.position_m
            rot = pose_at(arr.subject, tr.timing, ct.instant_s).frames["pelvis"]
            v = np.einsum("nji,nj->ni", rot, est - ct.truth_m[:, hip])
            assert np.ptp(v, axis=0).max() < 1e-9
            per_trial.append(v[0])
        np.testing.assert_allclose(per_trial[0], per_trial[1], atol=1e-12)
        local[sid] = per_trial[0]
    assert np.linalg.norm(local["a"] - local["b"]) > 1e-3


def test_the_two_cameras_error_sds_have_the_quality_ratio() -> None:
    proto = load_simulation_protocol("colombel2020", "literature")
    lit = proto.models["kinect2"].literature
    assert lit is not None
    # the random terms only (the SDK's offsets are the same for every camera; each camera's own
    # offsets, 3 numbers per joint, would make a noisy ratio of a few draws)
    proto = _protocol([("good", 0.0), ("bad", 0.0)], camera_quality={"bad": 2.5},
                      quality_log_sd=0.0, offset_m={c: np.zeros(3) for c in lit.offset_m},
                      sd_m={c: (0.0, v[1], v[2]) for c, v in lit.sd_m.items()})
    arr = _simulate(proto, tasks=["squat", "stepping", "tilt", "waving"], repetitions=2)
    joints = ("neck", "shoulder_l", "elbow_r", "wrist_l", "hip_r", "knee_l", "ankle_r")
    rms = {}
    for sid in ("good", "bad"):
        e = np.concatenate(list(_errors(arr, sid, joints).values()))
        rms[sid] = np.sqrt(np.mean(e ** 2))
    assert rms["bad"] / rms["good"] == pytest.approx(2.5, rel=0.06)


def test_lost_frames_are_dropped_at_their_rate() -> None:
    p = 0.05
    proto = _protocol([("c", 0.0)], **_quiet(lost_frame_probability=p))
    arr = _simulate(proto, tasks=["squat", "stepping", "tilt", "waving"])
    lost = sum(tr.cameras["c"].n_lost for tr in arr.trials)
    kept = sum(tr.cameras["c"].instant_s.size for tr in arr.trials)
    n = lost + kept
    assert abs(lost / n - p) < 4 * np.sqrt(p * (1 - p) / n)
    gaps = np.concatenate([np.diff(tr.cameras["c"].instant_s) for tr in arr.trials]) * 30
    assert np.allclose(gaps, np.round(gaps)) and gaps.max() >= 2
    burst = _protocol([("c", 0.0)], **_quiet(loss_burst_rate_per_min=6.0,
                                             loss_burst_s=(0.5, 0.5)))
    arr = _simulate(burst, tasks=["squat", "stepping", "tilt", "waving"])
    assert sum(tr.cameras["c"].n_burst_lost for tr in arr.trials) > 0
    gaps = np.concatenate([np.diff(tr.cameras["c"].instant_s) for tr in arr.trials]) * 30
    assert gaps.max() >= 14


# ----------------------------------------------------------------------------- interface
def test_same_seed_same_arrays_and_shapes_of_the_first_model() -> None:
    proto = load_simulation_protocol("colombel2020", "literature")
    a = simulate_arrays(proto, 3, tasks=["squat"], repetitions=1, with_markers=False)
    b = simulate_arrays(proto, 3, tasks=["squat"], repetitions=1, with_markers=False)
    c = simulate_arrays(proto, 4, tasks=["squat"], repetitions=1, with_markers=False)
    first = simulate_arrays(load_simulation_protocol("colombel2020"), 3, tasks=["squat"],
                            repetitions=1, with_markers=False)
    for sid, ct in a.trials[0].cameras.items():
        other = b.trials[0].cameras[sid]
        for f in ("time_s", "instant_s", "positions_m", "state", "truth_m", "occluded"):
            np.testing.assert_array_equal(getattr(ct, f), getattr(other, f))
        assert not np.array_equal(ct.positions_m[:50], c.trials[0].cameras[sid].positions_m[:50])
        ref = first.trials[0].cameras[sid]
        k = ct.time_s.size
        assert ct.positions_m.shape == (k, *ref.positions_m.shape[1:])
        assert ct.state.shape == (k, ref.state.shape[1]) and ct.state.dtype == ref.state.dtype
        assert ct.truth_m.shape == (k, *ref.truth_m.shape[1:])
        assert ct.occluded.shape == (k, ref.occluded.shape[1])
        assert np.all(np.diff(ct.time_s) > 0) and np.isfinite(ct.positions_m).all()
        if sid.startswith("k2"):                           # Tracked / Inferred
            assert set(np.unique(ct.state)) <= {1, 2} and np.any(ct.state == 2)
        else:                                              # SDK 0.9.2: no confidence
            assert set(np.unique(ct.state)) == set(np.unique(ref.state)) == {-1}
    assert all(m.error_model == "fitted" for m in first.protocol.models.values())


def test_a_literature_session_is_written_and_loads(tmp_path: Path) -> None:
    s = simulate_session(tmp_path / "S", seed=2, tasks=["squat"], repetitions=1,
                         profile="literature_far_side_3x", true_offsets=True)
    rec = load_kinect2_csv(s.root / "kinect2" / "k2_m80_squat.csv")
    knee_r = rec.layout.canonical_index("knee_r")
    states = np.unique(rec.state[:, knee_r])
    assert set(states) == {1, 2}                       # far side: half Tracked, half Inferred
    written = tomllib.loads((s.root / "protocol.toml").read_text())
    assert written["sensor_models"]["kinect2"]["error_model"] == "literature"
    assert written["sensor_models"]["kinect2"]["literature"]["far_side_gain"] == 3.0


# ----------------------------------------------------------------------------- parsing
def _profile(tmp_path: Path, body: str) -> Path:
    """The literature profile with ``body`` appended to the Kinect 2 literature table."""
    text = (profiles_dir() / "literature.toml").read_text()
    tag = "[override.sensor_models.kinect2.literature]\n"
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(tag, tag + body).replace('name = "literature"', 'name = "bad"'))
    return p


@pytest.mark.parametrize("body, message", [
    ("far_side_gian = 3.0\n", r"colombel2020\.toml with stress profile 'bad': unknown key "
                               r"\[sensor_models\.kinect2\.literature\]\.far_side_gian"),
    ("", None),
])
def test_an_unknown_literature_key_names_the_key(tmp_path: Path, body: str,
                                                 message: str | None) -> None:
    p = _profile(tmp_path, body)
    if message is None:
        assert load_simulation_protocol("colombel2020", p).models["kinect2"].literature
        return
    with pytest.raises(ManifestError, match=message):
        load_simulation_protocol("colombel2020", p)


def test_bad_literature_values_name_the_key(tmp_path: Path) -> None:
    text = (profiles_dir() / "literature.toml").read_text().replace('name = "literature"',
                                                                    'name = "bad"')
    cases = [
        (("tail_dof = 5.0", "tail_dof = 2.0"), r"literature\]\.tail_dof must be above 2"),
        (("far_side_inferred_share = 0.7     # occluded",
          "far_side_inferred_share = 1.7     # occluded"), r"far_side_inferred_share is a share"),
        (("angle_gain = 0.8", 'angle_gain = "big"'), r"literature\]\.angle_gain must be a number"),
        (("reference_depth_m = 2.5", "# reference_depth_m = 2.5"),
         r"missing key \[sensor_models\.kinect2\.literature\]\.reference_depth_m"),
        (('"hand", "hip", "knee"', '"hand", "hips", "knee"'), r"far_side_joints: 'hips'"),
        (("knee = [30.0, 0.0, 20.0]", "knees = [30.0, 0.0, 20.0]"),
         r"offset_mm\.knees: not a joint class"),
        (("foot = [40.0, 40.0, 8.0]", "foot = [40.0, 40.0]"), r"sd_mm\.foot must be 3"),
        (('error_model = "literature"', 'error_model = "literatur"'),
         r"\[sensor_models\.kinect2\]\.error_model must be one of fitted, literature"),
        (("# sensor id = factor on every random error term of that camera (1 when not listed)",
          "k2_p90 = 2.0"),
         r"camera_quality\.k2_p90: no sensor 'k2_p90' of model 'kinect2'"),
    ]
    for (old, new), message in cases:
        assert old in text, old
        p = tmp_path / "bad.toml"
        p.write_text(text.replace(old, new, 1))
        with pytest.raises(KinectEvalError, match=message) as err:
            load_simulation_protocol("colombel2020", p)
        assert "colombel2020.toml with stress profile 'bad'" in str(err.value)


def test_selecting_the_model_without_its_table_is_an_error(tmp_path: Path) -> None:
    p = tmp_path / "none.toml"
    p.write_text('name = "none"\n[override.sensor_models.kinect2]\nerror_model = "literature"\n')
    with pytest.raises(ManifestError, match=r"profile 'none': missing table \[sensor_models\."
                                            r"kinect2\.literature\]"):
        load_simulation_protocol("colombel2020", p)


# ----------------------------------------------------------------------------- profiles
def test_the_profiles_are_shipped_and_select_the_model() -> None:
    for name in PROFILES:
        proto = load_simulation_protocol("colombel2020", name)
        for m in proto.models.values():
            assert m.error_model == "literature" and m.literature is not None
    unequal = load_simulation_protocol("colombel2020", "literature_unequal")
    lit = unequal.models["kinect2"].literature
    assert lit is not None and lit.quality("k2_p80") == 2.0 and lit.quality("k2_m80") == 1.0


@pytest.mark.parametrize("name", sorted(VARIANT_CHANGES))
def test_each_variant_changes_only_what_it_says(name: str) -> None:
    base = tomllib.loads((profiles_dir() / "literature.toml").read_text())["override"]
    var = tomllib.loads((profiles_dir() / f"{name}.toml").read_text())["override"]
    assert set(var) == set(base) == {"sensor_models"}
    for model in ("kinect2", "azure_kinect"):
        b = base["sensor_models"][model]["literature"]
        v = var["sensor_models"][model]["literature"]
        changes = VARIANT_CHANGES[name]
        for k in set(b) | set(v):
            if k not in changes:
                assert v[k] == b[k], (name, model, k)
            elif k == "camera_quality":
                assert v[k] == changes[k][model]
            else:
                assert v[k] == changes[k], (name, model, k)
