"""`kinect-eval init` and `kinect-eval validate` through main([...])."""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

from kinect_eval.cli.main import main
from kinect_eval.session.manifest_file import load_session

_spec = importlib.util.spec_from_file_location(
    "_validate_helpers", Path(__file__).resolve().parents[1] / "session" / "test_validate.py")
assert _spec is not None and _spec.loader is not None
tv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tv)


def test_validate_good_session_exits_0(tmp_path, capsys):
    d = tv.write_session(tmp_path / "S")
    assert main(["validate", str(d)]) == 0
    cap = capsys.readouterr()
    assert "no problems found" in cap.out
    rows = {line.split()[1]: line for line in cap.out.splitlines()
            if line.startswith("squat ")}
    assert set(rows) == {"c3d", "k2_m80", "az_p80"}
    assert rows["c3d"].split()[2:5] == ["ok", "300", "100.00"]
    assert rows["k2_m80"].split()[3:6] == ["ok", "90", "30.00"]
    assert "(offset)" in rows["k2_m80"] and "Tracked 93%" in rows["k2_m80"]
    assert "(raw)" in rows["az_p80"] and "no state" in rows["az_p80"]
    assert "warning:" in cap.out and "raw clocks" in cap.out
    assert cap.err == ""
    assert main(["validate", "-v", str(d)]) == 0
    assert "note: " in capsys.readouterr().out


def test_validate_lists_every_problem_and_exits_nonzero(tmp_path, capsys):
    d = tv.write_session(tmp_path / "S", drop_marker="RKNE")
    (d / "kinect2" / "k2_m80_squat.csv").write_bytes(b"time_s,body_id\n\x00\x01garbage\n")
    (d / "azure" / "az_p80_squat.json").unlink()
    assert main(["validate", str(d)]) != 0
    cap = capsys.readouterr()
    assert "Traceback" not in cap.err + cap.out
    assert "error: 3 problem(s):" in cap.err
    err = cap.err
    assert "squat.c3d: lacks 1 marker(s)" in err and "RKNE" in err
    assert "k2_m80_squat.csv: " in err
    assert "session.toml: trials[0].recordings.az_p80: file not found:" in err
    # the table is printed before the problems
    assert "squat  c3d" in cap.out and "missing" in cap.out and "error" in cap.out


def test_validate_schema_errors_listed(tmp_path, capsys):
    d = tv.write_session(tmp_path / "S")
    text = (d / "session.toml").read_text()
    (d / "session.toml").write_text(text.replace('model = "kinect2"', 'model = "kinect3"')
                                    .replace("placement_deg = 80.0", "placement = 80.0"))
    assert main(["validate", str(d)]) == 1
    err = capsys.readouterr().err
    assert "session.toml: sensors[0].model: 'kinect3' is not one of kinect2, azure_kinect" in err
    assert "session.toml: sensors[1].placement: unknown key" in err
    assert "session.toml: sensors[1].placement_deg: missing" in err
    assert "Traceback" not in err
    assert main(["validate", str(tmp_path / "nope")]) == 1
    assert "no such session folder" in capsys.readouterr().err


def _lab_folder(root: Path) -> Path:
    """Files as a lab might leave them, plus a file init must leave out."""
    d = tv.write_session(root)
    (d / "session.toml").unlink()
    (d / "protocol.toml").rename(root.parent / "protocol.toml")
    (d / "tiny_set.toml").rename(root.parent / "tiny_set.toml")
    (d / "notes").mkdir()
    (d / "notes" / "readme.csv").write_text("a,b\n1,2\n")
    (d / ".cache").mkdir()
    (d / ".cache" / "hidden_squat.csv").write_text("a,b\n1,2\n")
    return d


def test_init_then_load_session_round_trip(tmp_path, capsys):
    d = _lab_folder(tmp_path / "lab")
    protocol = tmp_path / "protocol.toml"
    ms = tmp_path / "tiny_set.toml"
    assert main(["init", str(d), "--protocol", str(protocol), "--marker-set", str(ms)]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and "1 trial(s), 2 sensor(s)" in out
    text = (d / "session.toml").read_text()
    assert "EDIT" in text and "placement_deg" in text and "notes/readme.csv" in text
    assert "hidden_squat" not in text  # hidden folders are not scanned
    raw = tomllib.loads(text)
    assert raw["schema_version"] == 1
    s = load_session(d)
    assert s.protocol_path == protocol.resolve()
    assert s.marker_set == str(ms.resolve())
    assert [(x.id, x.model, x.placement_deg) for x in s.sensors] == [
        ("az_p80", "azure_kinect", 80.0), ("k2_m80", "kinect2", -80.0)]
    (trial,) = s.trials
    assert trial.id == "squat" and trial.task == "squat"
    assert trial.c3d == d.resolve() / "mocap" / "squat.c3d"
    assert trial.recordings == {"k2_m80": d.resolve() / "kinect2" / "k2_m80_squat.csv",
                                "az_p80": d.resolve() / "azure" / "az_p80_squat.json"}
    # and the session it describes validates
    assert main(["validate", str(d)]) == 0
    capsys.readouterr()


def test_init_refuses_to_overwrite_without_force(tmp_path, capsys):
    d = _lab_folder(tmp_path / "lab")
    (d / "session.toml").write_text("# mine\n")
    assert main(["init", str(d)]) == 1
    assert "already exists (use --force" in capsys.readouterr().err
    assert (d / "session.toml").read_text() == "# mine\n"
    assert main(["init", str(d), "--force"]) == 0
    assert 'protocol = "colombel2020"' in (d / "session.toml").read_text()
    assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]


def test_init_without_c3d_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["init", str(tmp_path / "empty")]) == 1
    assert "no C3D file found" in capsys.readouterr().err
    assert not (tmp_path / "empty" / "session.toml").exists()
    assert main(["init", str(tmp_path / "nope")]) == 1
    assert "not a folder" in capsys.readouterr().err


def test_init_with_c3d_only_writes_a_sensor_template(tmp_path, capsys):
    d = tmp_path / "lab"
    tv.write_markers(d / "static.c3d", ["LFHD", "RFHD", "LTOE", "RTOE", "LASI", "RASI",
                                        "SACR", "LKNE", "RKNE"])
    assert main(["init", str(d)]) == 0
    assert "1 trial(s), 0 sensor(s)" in capsys.readouterr().out
    text = (d / "session.toml").read_text()
    assert "# [[sensors]]" in text and 'c3d = "static.c3d"' in text
    raw = tomllib.loads(text)
    assert raw["trials"] == [{"id": "static", "task": "static", "c3d": "static.c3d",
                              "recordings": {}}]
    assert "sensors" not in raw
