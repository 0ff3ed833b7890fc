"""Session manifest: parsing, schema checks (file + key named, all problems at once), writing."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from kinect_eval.errors import InputFileError, ManifestError, OutputError
from kinect_eval.session.manifest import SensorSpec, Session, TrialSpec
from kinect_eval.session.manifest_file import (
    ManifestProblems,
    dump_manifest,
    load_session,
    manifest_structure,
    write_manifest,
)
from kinect_eval.session.propose import (
    ProposedSession,
    guess_placement_deg,
    propose_session,
    split_tokens,
)

PROTOCOL = 'name = "tiny"\n'

GOOD = """\
schema_version = 1
[session]
name = "S01"
protocol = "protocols/tiny.toml"
subject = "P01"
marker_set = "plugin_gait_medial"
[subject_measurements]
marker_diameter_mm = 14.0
knee_width_mm = 100
[[sensors]]
id = "k2_m80"
model = "kinect2"
sdk_version = "2.0"
placement_deg = -80.0
[[sensors]]
id = "az_p80"
model = "azure_kinect"
placement_deg = 80
units = "mm"
[[trials]]
id = "squat"
task = "squat"
c3d = "mocap/squat.c3d"
recordings = { k2_m80 = "kinect2/k2_m80_squat.csv", az_p80 = "azure/az_p80_squat.json" }
time_offsets_s = { k2_m80 = 0.012 }
[[trials]]
id = "tilt-1"
task = "tilt"
c3d = "mocap/../mocap/tilt.c3d"
recordings = { k2_m80 = "kinect2/k2_m80_tilt.csv", az_p80 = "azure/az_p80_tilt.json" }
"""


def _session_dir(tmp_path: Path, text: str) -> Path:
    d = tmp_path / "S01"
    (d / "protocols").mkdir(parents=True)
    (d / "protocols" / "tiny.toml").write_text(PROTOCOL)
    (d / "session.toml").write_text(text)
    return d


def _problems(tmp_path: Path, text: str) -> list[str]:
    d = _session_dir(tmp_path, text)
    with pytest.raises(ManifestProblems) as ei:
        load_session(d)
    err = ei.value
    assert isinstance(err, ManifestError)
    assert str(d / "session.toml") in str(err).splitlines()[0] or "session.toml" in str(err)
    for p in err.problems:
        assert p.startswith("session.toml: "), p
        assert p in str(err)
    return err.problems


def test_good_manifest_loads_with_absolute_paths_and_types(tmp_path):
    d = _session_dir(tmp_path, GOOD)
    s = load_session(d)
    assert isinstance(s, Session)
    root = d.resolve()
    assert s.root == root and s.manifest_path == root / "session.toml"
    assert s.name == "S01" and s.subject == "P01" and s.marker_set == "plugin_gait_medial"
    assert s.protocol_path == root / "protocols" / "tiny.toml"
    assert s.measurements == {"marker_diameter_mm": 14.0, "knee_width_mm": 100.0}
    assert all(isinstance(v, float) for v in s.measurements.values())
    assert s.sensors == (
        SensorSpec("k2_m80", "kinect2", "2.0", -80.0, None),
        SensorSpec("az_p80", "azure_kinect", None, 80.0, "mm"),
    )
    assert isinstance(s.sensors[1].placement_deg, float)
    squat, tilt = s.trials
    assert isinstance(squat, TrialSpec)
    assert squat.c3d == root / "mocap" / "squat.c3d"
    assert squat.recordings == {"k2_m80": root / "kinect2" / "k2_m80_squat.csv",
                                "az_p80": root / "azure" / "az_p80_squat.json"}
    assert all(p.is_absolute() for p in s.files())
    assert squat.time_offsets_s == {"k2_m80": 0.012}
    assert squat.time_offset("k2_m80") == 0.012 and squat.time_offset("az_p80") is None
    assert tilt.id == "tilt-1" and tilt.task == "tilt"
    assert tilt.c3d == root / "mocap" / "tilt.c3d"  # normalised
    assert s.sensor("az_p80").model == "azure_kinect"
    assert s.trial("squat") is squat
    assert s.sensor_ids == ("k2_m80", "az_p80") and s.trial_ids == ("squat", "tilt-1")
    assert s.sensors_of_model("kinect2") == (s.sensors[0],)
    with pytest.raises(KeyError):
        s.sensor("nope")
    # the manifest file itself may be given instead of its folder
    assert load_session(d / "session.toml") == s


def test_name_defaults_to_folder_and_optional_keys_absent(tmp_path):
    text = GOOD.replace('name = "S01"\n', "").replace('subject = "P01"\n', "")
    text = text.split("[subject_measurements]")[0] + "[[sensors]]" + text.split("[[sensors]]", 1)[1]
    s = load_session(_session_dir(tmp_path, text))
    assert s.name == "S01" and s.subject is None and s.measurements == {}


def test_shipped_protocol_name_is_resolved(tmp_path, monkeypatch):
    import kinect_eval.session.manifest_file as mod

    shipped = tmp_path / "shipped" / "colombel2020.toml"
    shipped.parent.mkdir()
    shipped.write_text(PROTOCOL)

    def fake_resolve(kind, name):
        assert kind == ""
        if name == "colombel2020":
            return shipped
        from kinect_eval.errors import KinectEvalError
        raise KinectEvalError(f"unknown protocol {name!r}: not a file, and not one of the "
                              f"shipped ones (colombel2020)")

    monkeypatch.setattr(mod, "resolve_data_file", fake_resolve)
    s = load_session(_session_dir(tmp_path, GOOD.replace('"protocols/tiny.toml"',
                                                         '"colombel2020"')))
    assert s.protocol_path == shipped.resolve()
    probs = _problems(tmp_path / "b", GOOD.replace('"protocols/tiny.toml"', '"colombel2019"'))
    assert len(probs) == 1 and probs[0].startswith("session.toml: session.protocol: unknown "
                                                   "protocol 'colombel2019'")


def test_marker_set_path_is_made_absolute(tmp_path):
    s = load_session(_session_dir(tmp_path, GOOD.replace('"plugin_gait_medial"',
                                                         '"sets/my_set.toml"')))
    assert s.marker_set == str(s.root / "sets" / "my_set.toml")


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("schema_version = 1", "schema_version = 2",
         "session.toml: schema_version: 2 is not supported"),
        ("schema_version = 1\n", "",
         "session.toml: schema_version: missing"),
        ('model = "kinect2"', 'model = "kinect3"',
         "session.toml: sensors[0].model: 'kinect3' is not one of kinect2, azure_kinect"),
        ("placement_deg = -80.0", "placment_deg = -80.0",
         ("session.toml: sensors[0].placment_deg: unknown key (did you mean 'placement_deg'?",
          "session.toml: sensors[0].placement_deg: missing (required number)")),
        ("placement_deg = 80\n", "",
         "session.toml: sensors[1].placement_deg: missing"),
        ("placement_deg = 80", "placement_deg = 280",
         "session.toml: sensors[1].placement_deg: 280.0 is outside -180..180"),
        ("placement_deg = 80", 'placement_deg = "80"',
         "session.toml: sensors[1].placement_deg: must be a number, not a string ('80')"),
        ('sdk_version = "2.0"', "sdk_version = 2.0",
         'session.toml: sensors[0].sdk_version: must be a string, not a number (2.0) '
         '(quote it: "2.0")'),
        ('units = "mm"', 'units = "cm"',
         "session.toml: sensors[1].units: 'cm' is not one of m, mm"),
        ('id = "az_p80"', 'id = "az p80"',
         "session.toml: sensors[1].id: 'az p80' is not a valid id"),
        ('id = "az_p80"', 'id = "k2_m80"',
         "session.toml: sensors[1].id: duplicate sensor id 'k2_m80' (also sensors[0])"),
        ('id = "tilt-1"', 'id = "squat"',
         "session.toml: trials[1].id: duplicate trial id 'squat' (also trials[0])"),
        ('task = "tilt"\n', "",
         "session.toml: trials[1].task: missing"),
        ('c3d = "mocap/squat.c3d"', "c3d = 3",
         "session.toml: trials[0].c3d: must be a string, not a number (3)"),
        (', az_p80 = "azure/az_p80_tilt.json"', "",
         "session.toml: trials[1].recordings: sensor 'az_p80' has no recording"),
        ('k2_m80 = "kinect2/k2_m80_tilt.csv"', 'k2_m81 = "kinect2/k2_m80_tilt.csv"',
         ("session.toml: trials[1].recordings.k2_m81: 'k2_m81' is not a sensor id "
          "(sensors: k2_m80, az_p80); did you mean 'k2_m80'?",
          "session.toml: trials[1].recordings: sensor 'k2_m80' has no recording")),
        ("time_offsets_s = { k2_m80 = 0.012 }", 'time_offsets_s = { k2_m80 = "12 ms" }',
         "session.toml: trials[0].time_offsets_s.k2_m80: must be a number, not a string"),
        ("time_offsets_s = { k2_m80 = 0.012 }", "time_offsets_s = { k2 = 0.012 }",
         "session.toml: trials[0].time_offsets_s.k2: 'k2' is not a sensor id"),
        ("time_offsets_s = { k2_m80 = 0.012 }", "time_offsets_s = { k2_m80 = nan }",
         "session.toml: trials[0].time_offsets_s.k2_m80: must be finite"),
        ("time_offsets_s", "time_offset_s",
         "session.toml: trials[0].time_offset_s: unknown key (did you mean 'time_offsets_s'?"),
        ('marker_set = "plugin_gait_medial"\n', "",
         "session.toml: session.marker_set: missing"),
        ('protocol = "protocols/tiny.toml"', 'protocol = "protocols/huge.toml"',
         "session.toml: session.protocol: protocol file not found: "),
        ('subject = "P01"', 'subjet = "P01"',
         "session.toml: session.subjet: unknown key (did you mean 'subject'?"),
        ("knee_width_mm = 100", "knee_width_mm = -100",
         "session.toml: subject_measurements.knee_width_mm: must be positive"),
        ("knee_width_mm = 100", "knee_width_cm = 10",
         "session.toml: subject_measurements.knee_width_cm: unknown key"),
        ("schema_version = 1", "schema_version = 1\nsesion_notes = 'x'",
         "session.toml: sesion_notes: unknown key"),
    ],
)
def test_each_schema_error_names_file_and_key(tmp_path, old, new, expected):
    assert old in GOOD
    probs = _problems(tmp_path, GOOD.replace(old, new, 1))
    wanted = (expected,) if isinstance(expected, str) else expected
    for w in wanted:
        assert any(p.startswith(w) for p in probs), probs
    assert len(probs) == len(wanted), probs  # one mistake, its problems only (no cascade)


def test_structure_errors(tmp_path):
    probs = _problems(tmp_path, "schema_version = 1\nsession = 3\nsensors = []\n")
    assert "session.toml: session: must be a table, not a number (3)" in probs
    assert any(p.startswith("session.toml: sensors: is empty") for p in probs)
    assert any(p.startswith("session.toml: trials: missing") for p in probs)


def test_several_errors_are_all_listed(tmp_path):
    text = (GOOD.replace('model = "kinect2"', 'model = "kinect3"')
                .replace("placement_deg = 80", "placement_deg = 'left'")
                .replace(', az_p80 = "azure/az_p80_tilt.json"', "")
                .replace("time_offsets_s = { k2_m80 = 0.012 }", "time_offsets_s = { k9 = 1 }")
                .replace('subject = "P01"', 'subjekt = "P01"'))
    probs = _problems(tmp_path, text)
    expected = [
        "session.toml: session.subjekt: unknown key",
        "session.toml: sensors[0].model: 'kinect3' is not one of kinect2, azure_kinect",
        "session.toml: sensors[1].placement_deg: must be a number",
        "session.toml: trials[0].time_offsets_s.k9: 'k9' is not a sensor id",
        "session.toml: trials[1].recordings: sensor 'az_p80' has no recording",
    ]
    for e in expected:
        assert sum(p.startswith(e) for p in probs) == 1, (e, probs)
    assert len(probs) == len(expected)


def test_missing_folder_manifest_and_bad_toml(tmp_path):
    with pytest.raises(ManifestError, match="no such session folder"):
        load_session(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ManifestError, match=r"no session\.toml in this folder"):
        load_session(tmp_path / "empty")
    d = _session_dir(tmp_path, "schema_version = 1\n[session\n")
    with pytest.raises(InputFileError) as ei:
        load_session(d)
    assert "session.toml" in str(ei.value) and "not valid TOML" in str(ei.value)


def test_dump_and_write_manifest_round_trip(tmp_path):
    d = _session_dir(tmp_path, GOOD)
    s = load_session(d)
    struct = manifest_structure(s)
    text = dump_manifest(struct)
    back = tomllib.loads(text)
    assert back["trials"][0]["recordings"] == {"k2_m80": "kinect2/k2_m80_squat.csv",
                                               "az_p80": "azure/az_p80_squat.json"}
    assert "sdk_version" not in back["sensors"][1]  # None left out
    assert "time_offsets_s" not in back["trials"][1]
    d2 = tmp_path / "copy"
    d2.mkdir()
    with pytest.raises(OutputError, match="already exists"):
        write_manifest(d, struct)
    out = write_manifest(d, struct, overwrite=True)
    assert out == d / "session.toml"
    s2 = load_session(d)
    assert s2 == s
    write_manifest(d2 / "session.toml", text)
    assert (d2 / "session.toml").read_text() == text
    assert dump_manifest({"a": 'x "q" \\ é'}) and tomllib.loads(
        dump_manifest({"a": 'x "q" \\ é', "b": {"c d": 1.5}}))["b"]["c d"] == 1.5
    with pytest.raises(ManifestError, match="non-finite"):
        dump_manifest({"a": float("nan")})


def test_split_tokens_and_placement_guess():
    assert split_tokens("K2_m80-Squat.v2") == ["k2", "m80", "squat", "v2"]
    assert guess_placement_deg(["k2", "m80"]) == -80.0
    assert guess_placement_deg(["az", "p80"]) == 80.0
    assert guess_placement_deg(["az", "0"]) == 0.0
    assert guess_placement_deg(["kinect", "left"]) is None


def test_propose_prefix_layout():
    files = [
        ("mocap/squat.c3d", "c3d"), ("mocap/tilt_body.c3d", "c3d"),
        ("kinect2/k2_m80_squat.csv", "kinect2_csv"), ("kinect2/k2_m80_tilt_body.csv",
                                                      "kinect2_csv"),
        ("kinect2/k2_p80_squat.csv", "kinect2_csv"), ("kinect2/k2_p80_tilt_body.csv",
                                                      "kinect2_csv"),
        ("azure/az_0_squat.json", "azure_json"), ("azure/az_0_tilt_body.json", "azure_json"),
        ("truth/squat_joints.csv", "joint_centres"), ("other/random.csv", "kinect2_csv"),
    ]
    p = propose_session(files)
    assert isinstance(p, ProposedSession)
    assert [t.id for t in p.trials] == ["squat", "tilt_body"]
    assert [(s.id, s.model, s.placement_deg) for s in p.sensors] == [
        ("az_0", "azure_kinect", 0.0), ("k2_m80", "kinect2", -80.0), ("k2_p80", "kinect2", 80.0)]
    squat = p.trials[0]
    assert squat.c3d == "mocap/squat.c3d"
    assert squat.recordings == {"az_0": "azure/az_0_squat.json",
                                "k2_m80": "kinect2/k2_m80_squat.csv",
                                "k2_p80": "kinect2/k2_p80_squat.csv"}
    assert p.trials[1].recordings["k2_m80"] == "kinect2/k2_m80_tilt_body.csv"
    assert any("truth/squat_joints.csv" in n for n in p.notes)
    assert any("other/random.csv" in n and "no trial" in n for n in p.notes)


def test_propose_folder_per_trial_layout():
    files = [
        ("squat/mocap.c3d", "c3d"), ("squat/kinect_left.csv", "kinect2_csv"),
        ("squat/kinect_right.csv", "kinect2_csv"),
        ("wave/mocap.c3d", "c3d"), ("wave/kinect_left.csv", "kinect2_csv"),
    ]
    p = propose_session(files)
    assert [t.id for t in p.trials] == ["squat", "wave"]
    # a folder named like the trial belongs to the trial: one sensor per file stem
    assert [s.id for s in p.sensors] == ["kinect_left", "kinect_right"]
    assert p.trials[0].recordings == {"kinect_left": "squat/kinect_left.csv",
                                      "kinect_right": "squat/kinect_right.csv"}
    assert p.trials[1].recordings == {"kinect_left": "wave/kinect_left.csv"}
    assert any("trial 'wave' has no recording of sensor 'kinect_right'" in n for n in p.notes)


def test_propose_single_trial_and_same_prefix_in_two_folders():
    p = propose_session([("mocap/trial01.c3d", "c3d"), ("left/cam.csv", "kinect2_csv"),
                         ("right/cam.json", "azure_json")])
    assert [(s.id, s.model) for s in p.sensors] == [("left_cam", "kinect2"),
                                                    ("right_cam", "azure_kinect")]
    assert p.trials[0].recordings == {"left_cam": "left/cam.csv", "right_cam": "right/cam.json"}
    p = propose_session([("a/squat.c3d", "c3d"), ("b/squat.c3d", "c3d")])
    assert [t.id for t in p.trials] == ["a", "b"]


def test_documented_example_loads(tmp_path):
    doc = (Path(__file__).resolve().parents[2] / "docs" / "session.md").read_text()
    example = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    text = example.replace('protocol = "colombel2020"', 'protocol = "protocols/tiny.toml"')
    assert text != example
    s = load_session(_session_dir(tmp_path, text))
    assert [x.id for x in s.sensors] == ["k2_m80", "az_p80"]
    assert [t.id for t in s.trials] == ["squat", "wave"]
    assert s.measurements["ankle_width_mm"] == 70.0
    assert s.trials[0].time_offsets_s == {"k2_m80": 0.012}


# --------------------------------------------------------------------------- manifest errors
def test_long_ids_are_refused_with_the_limit(tmp_path):
    long_id = "t" * 240  # a reported case: it became part of a fused/ file name
    probs = _problems(tmp_path, GOOD.replace('id = "tilt-1"', f'id = "{long_id}"')
                      .replace('id = "az_p80"', f'id = "{"s" * 65}"'))
    trial = [p for p in probs if p.startswith("session.toml: trials[1].id: ")]
    sensor = [p for p in probs if p.startswith("session.toml: sensors[1].id: ")]
    assert trial and "240 characters" in trial[0] and "limit is 64" in trial[0]
    assert sensor and "65 characters" in sensor[0]
    ok = GOOD.replace('id = "tilt-1"', f'id = "{"t" * 64}"')
    assert load_session(_session_dir(tmp_path / "ok", ok)).trials[1].id == "t" * 64


def test_init_ids_stay_within_the_limit():
    from kinect_eval.session.manifest import MAX_ID_LENGTH, is_valid_id, sanitize_id

    stem = "a_very_long_trial_name_" * 12
    files = [(f"{stem}1.c3d", "c3d"), (f"{stem}2.c3d", "c3d"),
             (f"k2_{stem}1.csv", "kinect2_csv")]
    prop = propose_session(files)
    assert all(is_valid_id(t.id) and len(t.id) <= MAX_ID_LENGTH for t in prop.trials)
    assert len({t.id for t in prop.trials}) == 2
    assert len(sanitize_id("x" * 300)) == MAX_ID_LENGTH


def test_manifest_that_is_a_fifo_or_folder_is_named(tmp_path):
    import os

    d = tmp_path / "S"
    (d / "session.toml").mkdir(parents=True)
    with pytest.raises(ManifestError, match="session.toml: is a folder, not a file"):
        load_session(d)
    if hasattr(os, "mkfifo"):
        (d / "session.toml").rmdir()
        os.mkfifo(d / "session.toml")
        with pytest.raises(ManifestError, match="is a FIFO, not a regular file"):
            load_session(d)


def test_one_toml_writer_round_trips_documents_and_refuses_what_toml_cannot_hold() -> None:
    """io.toml_out writes manifests and merged protocols; tomllib (not ours) reads them back."""
    import math
    import tomllib

    from kinect_eval.errors import ManifestError
    from kinect_eval.io.toml_out import dumps_toml

    doc = {"name": "a \"quoted\"\\ name\nwith a newline", "rate_hz": 100.0, "n": 3,
           "flags": [True, False], "table": {"x": [1.5, -2.0], "odd key": "é"},
           "items": [{"id": "k2", "w": 0.5}, {"id": "az", "w": 1.0}]}
    assert tomllib.loads(dumps_toml(doc)) == doc
    with pytest.raises(ManifestError, match="table.bad"):
        dumps_toml({"table": {"bad": math.nan}})
    # TOML's own inf (a window to the end of the trial), read back by tomllib
    assert tomllib.loads(dumps_toml({"t": {"w": math.inf, "v": -math.inf}})) == {
        "t": {"w": math.inf, "v": -math.inf}}
