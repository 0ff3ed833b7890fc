"""A simulated session folder: complete, deterministic, loadable, accepted by validate."""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.cli.main import main
from kinect_eval.errors import KinectEvalError, OutputError
from kinect_eval.io.c3d import load_c3d
from kinect_eval.io.detect import load_any
from kinect_eval.io.tables import read_joint_centres_csv, read_segment_lengths_csv
from kinect_eval.joints import SEGMENTS
from kinect_eval.recordings import MarkerRecording, SkeletonRecording
from kinect_eval.reference.centres import REFERENCE_JOINTS
from kinect_eval.session.manifest_file import load_session
from kinect_eval.simulate import simulate_session

SENSORS = ("k2_0", "k2_m80", "k2_p80", "az_0", "az_m80", "az_p80")
PLACEMENTS = {"k2_0": 0.0, "k2_m80": -80.0, "k2_p80": 80.0, "az_0": 0.0, "az_m80": -80.0,
              "az_p80": 80.0}


def _hashes(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tiny") / "S"
    simulate_session(out, seed=0, tasks=["squat"], repetitions=2)
    return out


def test_same_seed_same_bytes_other_seed_other_bytes(tiny: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    simulate_session(again, seed=0, tasks=["squat"], repetitions=2)
    h0, h1 = _hashes(tiny), _hashes(again)
    assert h0 == h1
    assert len(h0) == 1 + 1 + 6 + 3          # manifest, c3d, 6 cameras, 3 truth files
    other = tmp_path / "other"
    simulate_session(other, seed=1, tasks=["squat"], repetitions=2)
    h2 = _hashes(other)
    assert all(h2[k] != h0[k] for k in h0 if not k.endswith("session.toml"))


def test_manifest_follows_the_schema(tiny: Path) -> None:
    s = load_session(tiny)
    assert s.marker_set == "plugin_gait_medial"
    assert s.protocol_path.name == "colombel2020.toml"
    assert [x.id for x in s.sensors] == list(SENSORS)
    assert {x.id: x.placement_deg for x in s.sensors} == PLACEMENTS
    assert {x.id: x.model for x in s.sensors}["az_m80"] == "azure_kinect"
    assert {x.id: x.sdk_version for x in s.sensors}["az_0"] == "0.9.2"
    (trial,) = s.trials
    assert trial.id == "squat" and trial.task == "squat"
    assert set(trial.recordings) == set(SENSORS)
    assert trial.time_offsets_s == {}                # the pipeline estimates them
    raw = tomllib.loads((tiny / "session.toml").read_text())
    assert "time_offsets_s" not in raw["trials"][0]
    assert raw["subject_measurements"]["marker_diameter_mm"] == 2.5


def test_every_file_loads_through_the_normal_loaders(tiny: Path) -> None:
    s = load_session(tiny)
    trial = s.trials[0]
    mk = load_any(trial.c3d)
    assert isinstance(mk, MarkerRecording) and len(mk.labels) == 45
    assert mk.units_in_file == "mm" and mk.rate_hz == 30.0
    for sid, path in trial.recordings.items():
        rec = load_any(path)
        assert isinstance(rec, SkeletonRecording)
        assert rec.sensor_model == ("kinect2" if sid.startswith("k2") else "azure_kinect")
        assert rec.layout.name == ("kinect2_25" if sid.startswith("k2") else "azure_26")
        assert rec.rate_hz == pytest.approx(30.0, rel=0.02)
        assert np.isfinite(rec.positions_m).all()
    truth = read_joint_centres_csv(tiny / "truth" / "squat_joints.csv")
    assert truth.names[:len(REFERENCE_JOINTS)] == REFERENCE_JOINTS
    assert np.allclose(truth.time_s, mk.time_s)
    t, lengths = read_segment_lengths_csv(tiny / "truth" / "squat_segments.csv")
    assert list(lengths) == list(SEGMENTS) and np.allclose(t, mk.time_s)
    cams = json.loads((tiny / "truth" / "cameras.json").read_text())
    assert set(cams["sensors"]) == set(SENSORS)
    assert set(cams["trials"]["squat"]) == set(SENSORS)
    for c in cams["sensors"].values():
        r = np.array(c["rotation_cam_to_lab"])
        assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.linalg.det(r) == pytest.approx(1)
        pos = np.array(c["position_m"])
        assert np.hypot(pos[0], pos[1]) == pytest.approx(2.5, abs=0.2)
        # -80 is the subject's left: lab +Y (the subject faces +X)
        assert np.sign(pos[1]) == {0.0: np.sign(pos[1]), -80.0: 1.0, 80.0: -1.0}[
            c["placement_deg"]]


def test_validate_accepts_the_session(tiny: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(tiny)]) == 0
    assert "no problems found" in capsys.readouterr().out


def test_cli_writes_refuses_and_forces(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    args = ["simulate", str(out), "--protocol", "colombel2020", "--seed", "3", "--tasks",
            "waving", "--duration-s", "8"]
    assert main(args) == 0
    assert "wrote" in capsys.readouterr().out
    first = _hashes(out)
    assert main(args) == 1                                  # not empty, no --force
    assert "not empty" in capsys.readouterr().err
    assert _hashes(out) == first
    assert main([*args, "--seed", "4", "--force"]) == 0
    assert _hashes(out) != first
    assert load_c3d(out / "mocap" / "waving.c3d").time_s[-1] <= 9.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]   # no temporary folder left


def test_nothing_is_written_on_a_bad_request(tmp_path: Path) -> None:
    out = tmp_path / "s"
    with pytest.raises(KinectEvalError, match="no task 'jumping'"):
        simulate_session(out, tasks=["squat", "jumping"])
    with pytest.raises(KinectEvalError, match="unknown protocol"):
        simulate_session(out, protocol="nope")
    assert not out.exists() and list(tmp_path.iterdir()) == []
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        simulate_session(tmp_path / "f", tasks=["squat"], repetitions=1)


def test_mocap_rate_and_empty_folder(tmp_path: Path) -> None:
    out = tmp_path / "s"
    out.mkdir()                                             # an empty folder is fine
    s = simulate_session(out, seed=2, tasks=["tilt"], repetitions=1, mocap_rate_hz=100.0)
    mk = load_c3d(out / "mocap" / "tilt.c3d")
    assert mk.rate_hz == 100.0 and s.mocap_rate_hz == 100.0
    assert np.diff(read_joint_centres_csv(out / "truth" / "tilt_joints.csv").time_s) == \
        pytest.approx(0.01)
    rec = load_any(out / "kinect2" / "k2_0_tilt.csv")
    assert rec.rate_hz == pytest.approx(30.0, rel=0.02)     # cameras stay at 30 Hz
