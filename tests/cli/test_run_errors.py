"""Bad input through the CLI: bad output folders fail before any work, run-stage errors name the
trial, the sensor and the file, `run .` works, a non-UTF-8 manifest is one line."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from kinect_eval.cli.main import main

_spec = importlib.util.spec_from_file_location(
    "_validate_helpers_run", Path(__file__).resolve().parents[1] / "session" / "test_validate.py")
assert _spec is not None and _spec.loader is not None
tv = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tv)


def _no_work(monkeypatch):
    """Fail the test if the run gets as far as validating the session (the long work)."""
    import kinect_eval.pipeline.run as pl

    def boom(*a, **k):
        raise AssertionError("the output location was not checked before the work")

    monkeypatch.setattr(pl, "check_session", boom)


@pytest.mark.parametrize("where", ["sys", "parent_file", "too_long"])
def test_bad_out_fails_first_in_one_line(tmp_path, capsys, monkeypatch, where):
    d = tv.write_session(tmp_path / "S")
    if where == "sys":
        out = Path("/sys/x")
    elif where == "parent_file":
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "out"
    else:
        out = tmp_path / ("o" * 250)
    _no_work(monkeypatch)
    assert main(["run", str(d), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out}: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["S"] + (["file"] if where == "parent_file" else []))


def test_run_dot_names_the_output_after_the_folder(tmp_path, capsys, monkeypatch):
    d = tv.write_session(tmp_path / "S")
    (d / "kinect2" / "k2_m80_squat.csv").write_text("time_s,body_id\nx,1\n")
    monkeypatch.chdir(d)
    assert main(["run", ".", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "output folder" not in err and "k2_m80_squat.csv" in err  # got to validation
    assert not (tmp_path / "S-results").exists()


def test_run_stage_error_names_trial_sensor_and_file(tmp_path, capsys):
    d = tv.write_session(tmp_path / "S")
    k2 = d / "kinect2" / "k2_m80_squat.csv"
    lines = k2.read_text().splitlines()
    k2.write_text("\n".join(lines[:5]) + "\n")  # comment + header + 3 frames: loads, too short
    out = tmp_path / "out"
    assert main(["run", str(d), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: trial squat, sensor k2_m80, ") and str(k2) in err, err
    assert "Traceback" not in err and not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_non_utf8_manifest_is_one_line(tmp_path, capsys):
    d = tv.write_session(tmp_path / "S")
    m = d / "session.toml"
    m.write_bytes(b"# Ren\xe9e\n" + m.read_bytes())
    assert main(["validate", str(d)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "session.toml" in err and "UTF-8" in err


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs")
def test_inspect_fifo_does_not_hang(tmp_path, capsys):
    f = tmp_path / "p.csv"
    os.mkfifo(f)
    assert main(["inspect", str(f)]) == 1
    assert "is a FIFO, not a regular file" in capsys.readouterr().err
