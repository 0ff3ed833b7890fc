"""validate_session on small sessions the tests write (C3D, Kinect 2 CSV, Azure JSON)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import ValidationFailed
from kinect_eval.io.resources import load_layout
from kinect_eval.joints import RETAINED_JOINTS
from kinect_eval.recordings import SkeletonRecording
from kinect_eval.session.manifest_file import load_session
from kinect_eval.session.validate import format_table, state_shares, validate_session

PROTOCOL = 'name = "tiny"\n[[tasks]]\nname = "squat"\n[[tasks]]\nname = "waving"\n'

MARKER_SET = """\
name = "tiny_set"
[landmarks]
asis_l = "LASI"
asis_r = "RASI"
sacrum = "SACR"
knee_lat_l = "LKNE"
knee_lat_r = "RKNE"
knee_med_l = "LKNM"
knee_med_r = "RKNM"
head_front_l = "LFHD"
toe_l = "LTOE"
"""

#: vertical position (m) of a marker or joint, by name fragment; the rest get 1.0 m
_HEIGHTS = (("HD", 1.72), ("TOE", 0.05), ("KN", 0.5), ("AS", 1.0), ("SACR", 1.0),
            ("head", 1.7), ("neck", 1.5), ("shoulder", 1.45), ("elbow", 1.15), ("wrist", 0.9),
            ("hand", 0.85), ("spine_mid", 1.2), ("spine_base", 1.0), ("hip", 0.95),
            ("knee", 0.5), ("ankle", 0.1), ("foot", 0.05))


def _height(name: str) -> float:
    for frag, h in _HEIGHTS:
        if frag in name:
            return h
    return 1.0


def c3d_labels(marker_set_path: Path) -> list[str]:
    from kinect_eval.reference.markersets import load_marker_set

    return list(load_marker_set(marker_set_path).required_labels())


def write_markers(path: Path, labels: list[str], n: int = 300, rate_hz: float = 100.0,
                  first_frame: int = 1) -> None:
    """A standing subject (z up, mm in the file) swaying slightly."""
    from kinect_eval.io.c3d import write_c3d

    t = np.arange(n) / rate_hz
    pos = np.zeros((n, len(labels), 3))
    for m, lab in enumerate(labels):
        side = 0.12 if lab.startswith("L") else -0.12
        pos[:, m, 0] = 0.02 * np.sin(2 * np.pi * 0.5 * t) + 0.01 * m
        pos[:, m, 1] = side
        pos[:, m, 2] = _height(lab)
    write_c3d(path, labels, pos, rate_hz, first_frame=first_frame)


def skeleton(layout_name: str, model: str, n: int, rate_hz: float, t0: float,
             inferred: tuple[str, ...] = (), has_state: bool = True) -> SkeletonRecording:
    """A standing body 2.5 m in front of the camera; joints in ``inferred`` get state 1."""
    layout = load_layout(layout_name)
    canon_of = {sdk: c for c, sdk in layout.canonical.items()}
    t = t0 + np.arange(n) / rate_hz
    pos = np.zeros((n, layout.n_joints, 3))
    up = layout.up_vector()
    for j, sdk in enumerate(layout.joints):
        name = canon_of.get(sdk, sdk.lower())
        side = 0.15 if name.endswith("_l") else (-0.15 if name.endswith("_r") else 0.0)
        pos[:, j, :] = up * (_height(name) - 1.0)
        pos[:, j, 0] += side + 0.01 * np.sin(2 * np.pi * 0.5 * t)
        pos[:, j, 2] = 2.5
    state = np.full((n, layout.n_joints), -1 if not has_state else 2, dtype=np.int8)
    if has_state and layout.state_kind == "confidence":
        state[:] = 3
    for c in inferred:
        idx = layout.canonical_index(c)
        assert idx is not None
        state[:, idx] = 1
    return SkeletonRecording(sensor_model=model, layout=layout, time_s=t, positions_m=pos,
                             state=state, has_state=has_state)


def write_session(root: Path, *, k2_offset: float | None = 0.012,
                  drop_marker: str | None = None) -> Path:
    """A session of one trial: C3D 100 Hz 3 s, Kinect 2 CSV 30 Hz, Azure JSON 30 Hz."""
    from kinect_eval.io.azure import write_azure_json
    from kinect_eval.io.kinect2_csv import write_kinect2_csv

    root.mkdir(parents=True, exist_ok=True)
    (root / "protocol.toml").write_text(PROTOCOL)
    (root / "tiny_set.toml").write_text(MARKER_SET)
    labels = c3d_labels(root / "tiny_set.toml")
    if drop_marker:
        labels.remove(drop_marker)
    write_markers(root / "mocap" / "squat.c3d", labels)
    write_kinect2_csv(root / "kinect2" / "k2_m80_squat.csv",
                      skeleton("kinect2_25", "kinect2", 90, 30.0, 0.5, inferred=("wrist_l",)))
    write_azure_json(root / "azure" / "az_p80_squat.json",
                     skeleton("azure_26", "azure_kinect", 60, 30.0, 100.0, has_state=False),
                     sdk_version="0.9.2")
    offsets = "" if k2_offset is None else f"time_offsets_s = {{ k2_m80 = {k2_offset} }}\n"
    (root / "session.toml").write_text(f"""\
schema_version = 1
[session]
name = "tiny"
protocol = "protocol.toml"
marker_set = "tiny_set.toml"
[[sensors]]
id = "k2_m80"
model = "kinect2"
placement_deg = -80.0
[[sensors]]
id = "az_p80"
model = "azure_kinect"
sdk_version = "0.9.2"
placement_deg = 80.0
[[trials]]
id = "squat"
task = "squat"
c3d = "mocap/squat.c3d"
recordings = {{ k2_m80 = "kinect2/k2_m80_squat.csv", az_p80 = "azure/az_p80_squat.json" }}
{offsets}""")
    return root


@pytest.fixture
def session_dir(tmp_path):
    return write_session(tmp_path / "S")


def test_good_session_rows(session_dir):
    report = validate_session(load_session(session_dir), keep_recordings=True)
    assert report.problems == (), report.problems
    assert report.ok
    report.raise_if_problems()  # no exception
    assert [(r.trial, r.source, r.status) for r in report.rows] == [
        ("squat", "c3d", "ok"), ("squat", "k2_m80", "ok"), ("squat", "az_p80", "ok")]
    c3d = report.row("squat", "c3d")
    assert c3d.frames == 300 and c3d.rate_hz == pytest.approx(100.0)
    assert c3d.span_s == pytest.approx(2.99) and c3d.start_s == pytest.approx(0.0)
    assert c3d.missing_markers == ()
    k2 = report.row("squat", "k2_m80")
    assert k2.frames == 90 and k2.rate_hz == pytest.approx(30.0, rel=1e-6)
    assert k2.span_s == pytest.approx(89 / 30.0, abs=1e-6)
    # camera 0.5..3.4667 s; offset 0.012 -> 0.488..3.4547 on the mocap clock; mocap 0..2.99
    assert k2.clock == "offset" and k2.offset_s == 0.012
    assert k2.overlap_s == pytest.approx(2.99 - 0.488, abs=1e-6)
    assert k2.state_kind == "tracking_state"
    shares = dict(k2.state_shares)
    assert shares["Inferred"] == pytest.approx(1 / 15)
    assert shares["Tracked"] == pytest.approx(14 / 15)
    assert shares["NotTracked"] == 0.0
    az = report.row("squat", "az_p80")
    # time stamps are whole microseconds in the JSON: 33333 us per frame
    assert az.frames == 60 and az.rate_hz == pytest.approx(1e6 / 33333, rel=1e-9)
    assert az.state_kind == "none" and az.state_shares == ()
    assert az.clock == "raw" and az.overlap_s == 0.0  # 100 s on the camera clock
    assert any("az_p80_squat.json" in w and "raw clocks" in w for w in report.warnings)
    assert set(report.recordings) == {("squat", "c3d"), ("squat", "k2_m80"), ("squat", "az_p80")}
    table = report.table()
    lines = table.splitlines()
    assert len(lines) == 4 and lines[0].startswith("trial")
    assert "Tracked 93%" in lines[2] and "Inferred 7%" in lines[2] and "(offset)" in lines[2]
    assert "no state" in lines[3] and "(raw)" in lines[3]
    assert format_table(report.rows) == table


def test_raw_clock_overlap_without_offset(tmp_path):
    d = write_session(tmp_path / "S", k2_offset=None)
    k2 = validate_session(load_session(d)).row("squat", "k2_m80")
    assert k2.clock == "raw" and k2.offset_s is None
    assert k2.overlap_s == pytest.approx(2.99 - 0.5, abs=1e-6)


def test_offset_that_leaves_no_overlap_is_a_problem(tmp_path):
    d = write_session(tmp_path / "S", k2_offset=10.0)
    report = validate_session(load_session(d))
    assert report.row("squat", "k2_m80").overlap_s == 0.0
    assert len(report.problems) == 1
    assert "k2_m80_squat.csv: no overlap in time with squat.c3d" in report.problems[0]
    assert "time_offsets_s.k2_m80 = 10.0" in report.problems[0]


def test_every_problem_is_listed(tmp_path):
    d = write_session(tmp_path / "S", drop_marker="LKNM")
    (d / "kinect2" / "k2_m80_squat.csv").write_text("time_s,body_id,SpineBase_x\n0.0,0,abc\n")
    (d / "azure" / "az_p80_squat.json").unlink()
    report = validate_session(load_session(d))
    probs = report.problems
    assert len(probs) == 3, probs
    assert any("squat.c3d: lacks 1 marker(s) the marker set" in p and "LKNM" in p
               for p in probs)
    assert any(p.startswith(str(d.resolve() / "kinect2" / "k2_m80_squat.csv")) for p in probs)
    assert any(p.startswith("session.toml: trials[0].recordings.az_p80: file not found: ")
               for p in probs)
    assert [r.status for r in report.rows] == ["ok", "error", "missing"]
    assert report.row("squat", "c3d").missing_markers == ("LKNM",)
    with pytest.raises(ValidationFailed) as ei:
        report.raise_if_problems()
    assert ei.value.problems == list(probs)
    assert "missing" in report.table() and "error" in report.table()


def test_missing_c3d_bad_marker_set_and_wrong_model(tmp_path):
    d = write_session(tmp_path / "S")
    (d / "mocap" / "squat.c3d").unlink()
    (d / "protocol.toml").write_text("name = [unclosed\n")
    text = (d / "session.toml").read_text()
    text = text.replace('marker_set = "tiny_set.toml"', 'marker_set = "no_such_set"')
    text = text.replace('model = "kinect2"', 'model = "azure_kinect"')
    (d / "session.toml").write_text(text)
    report = validate_session(load_session(d))
    probs = report.problems
    assert any(p.startswith("session.toml: session.marker_set: ") and "no_such_set" in p
               for p in probs), probs
    assert any(p.startswith("session.toml: trials[0].c3d: file not found: ") for p in probs)
    assert any(p.startswith("session.toml: session.protocol: ") and "protocol.toml" in p
               and "not valid TOML" in p for p in probs), probs
    assert any("k2_m80_squat.csv" in p for p in probs), probs  # kinect2 file, azure sensor
    assert len(probs) == 4, probs
    assert report.row("squat", "c3d").status == "missing"
    assert report.row("squat", "az_p80").overlap_s is None  # nothing to overlap with


def test_state_shares_by_level():
    rec = skeleton("kinect2_25", "kinect2", 10, 30.0, 0.0, inferred=("knee_l", "knee_r"))
    state = rec.state.copy()
    k = rec.layout.canonical_index("foot_r")
    state[:5, k] = 0
    pos = rec.positions_m.copy()
    pos[:2, rec.layout.canonical_index("neck"), :] = np.nan
    rec2 = SkeletonRecording("kinect2", rec.layout, rec.time_s, pos, state)
    kind, shares = state_shares(rec2)
    assert kind == "tracking_state"
    total = 10 * len(RETAINED_JOINTS)
    d = dict(shares)
    assert d["NotTracked"] == pytest.approx(5 / total)
    assert d["Inferred"] == pytest.approx(20 / total)
    assert d["NaN"] == pytest.approx(2 / total)
    assert d["Tracked"] == pytest.approx((total - 5 - 20 - 2) / total)
    az = skeleton("azure_32", "azure_kinect", 4, 30.0, 0.0, inferred=("elbow_l",))
    kind, shares = state_shares(az)
    assert kind == "confidence"
    assert [lvl for lvl, _ in shares] == ["NONE", "LOW", "MEDIUM", "HIGH"]
    assert dict(shares)["LOW"] == pytest.approx(1 / 15)
    assert state_shares(skeleton("azure_26", "azure_kinect", 3, 30.0, 0.0,
                                 has_state=False)) == ("none", ())


# --------------------------------------------------------------------------- bad input
def test_task_not_in_protocol_is_a_problem_with_the_closest(tmp_path):
    d = write_session(tmp_path / "S")
    text = (d / "session.toml").read_text()
    (d / "session.toml").write_text(text.replace('task = "squat"', 'task = "wavnig"'))
    report = validate_session(load_session(d))
    probs = [p for p in report.problems if "trials[0].task" in p]
    assert len(probs) == 1
    assert probs[0].startswith("session.toml: trials[0].task: 'wavnig' is not a task of the "
                               "protocol protocol.toml")
    assert "did you mean 'waving'?" in probs[0]


@pytest.mark.parametrize("protocol", ["", 'name = "x"\n', "tasks = []\n", "tasks = 3\n",
                                      "[[tasks]]\nrepetitions = 2\n"])
def test_protocol_without_tasks_is_a_problem(tmp_path, protocol):
    d = write_session(tmp_path / "S")
    (d / "protocol.toml").write_text(protocol)
    report = validate_session(load_session(d))
    probs = [p for p in report.problems if "session.protocol" in p]
    assert len(probs) == 1 and str(d / "protocol.toml") in probs[0] and "tasks" in probs[0]
    assert not report.ok


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs")
def test_special_files_are_named_for_what_they_are(tmp_path):
    d = write_session(tmp_path / "S")
    k2 = d / "kinect2" / "k2_m80_squat.csv"
    k2.unlink()
    os.mkfifo(k2)
    c3d = d / "mocap" / "squat.c3d"
    c3d.unlink()
    c3d.mkdir()
    report = validate_session(load_session(d))
    assert (f"session.toml: trials[0].recordings.k2_m80: {k2} is a FIFO, not a regular file"
            in report.problems)
    assert f"session.toml: trials[0].c3d: {c3d} is a folder, not a file" in report.problems
