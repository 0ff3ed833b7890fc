"""Azure Kinect CSV (mkv-extractor) and offline_processor JSON: real file, round trips,
body choice, layouts, and every rejection."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import InputFileError, UnknownFormatError
from kinect_eval.io.azure import (
    load_azure_csv,
    load_azure_json,
    write_azure_csv,
    write_azure_json,
)
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import SkeletonRecording

A32 = load_layout("azure_32")
A26 = load_layout("azure_26")


def person(rng: np.random.Generator, layout=A32, n: int = 30, body_id: int = 1,
           t0: float = 1.0, conf: bool = True) -> SkeletonRecording:
    """An Azure body 2 m in front of the camera (Y down): head 1.6 m above the feet."""
    j = layout.n_joints
    base = rng.uniform([-0.3, -0.6, 1.8], [0.3, 0.8, 2.2], size=(j, 3))
    base[layout.canonical_index("head"), 1] = -0.7
    for side in ("foot_l", "foot_r"):
        base[layout.canonical_index(side), 1] = 0.9
    pos = base[None] + rng.normal(scale=0.01, size=(n, j, 3))
    state = (rng.integers(0, 4, size=(n, j)) if conf else np.full((n, j), -1)).astype(np.int8)
    return SkeletonRecording("azure_kinect", layout, t0 + np.arange(n) / 30.0, pos, state,
                             body_id=body_id, has_state=conf)


# --------------------------------------------------------------------------- real file
def test_real_azure_csv(real_data: Path) -> None:
    f = real_data / "pymocapviewer" / "azure_positions.csv"
    r = load_azure_csv(f)
    assert r.layout.name == "azure_32" and r.sensor_model == "azure_kinect"
    assert r.n_frames == 1105 and r.body_id == 1
    assert r.rate_hz == pytest.approx(30.0, abs=0.05)
    assert r.has_state and set(np.unique(r.state)) <= {0, 1, 2}
    assert r.time_s[0] == pytest.approx(0.3335)  # timestamp 333500 us
    # metres, camera frame: the body is 1.5-3 m in front of the camera
    z = r.positions_m[:, A32.index_of("PELVIS"), 2]
    assert 1.5 < np.median(z) < 3.0
    # the CSV spells SPINE_NAVEL; it maps onto the canonical spine_mid
    assert np.isfinite(r.canonical(["spine_mid"])).all()


# --------------------------------------------------------------------------- CSV
def test_csv_round_trip_with_empty_line(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng, body_id=2)
    f = tmp_path / "a.csv"
    write_azure_csv(f, a, empty_frames_us=[400000, 2500000])
    text = f.read_text()
    assert text.startswith("timestamp;body_idx;PELVIS (c);PELVIS (x);PELVIS (y);PELVIS (z);")
    assert "\n400000;-1" in text
    r = load_azure_csv(f)
    assert r.n_frames == 30 and r.body_id == 2 and r.layout.name == "azure_32"
    assert np.abs(r.positions_m - a.positions_m).max() < 1e-8
    assert np.abs(r.time_s - a.time_s).max() <= 0.5e-6
    assert (r.state == a.state).all()
    assert any("2 lines with body_idx -1" in n for n in r.notes)


def test_csv_crlf_and_naval_spelling(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng, layout=A26, conf=False)
    f = tmp_path / "a26.csv"
    write_azure_csv(f, a)
    text = f.read_text().replace("SPINE_NAVAL", "SPINE_NAVEL").replace("\n", "\r\n")
    f.write_bytes(text.encode())
    r = load_azure_csv(f)
    assert r.layout.name == "azure_26" and not r.has_state and (r.state == -1).all()
    assert np.allclose(r.positions_m, a.positions_m, atol=1e-8)
    assert any("no confidence" in n for n in r.notes)


def test_csv_picks_body_in_most_frames(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng, n=10, body_id=1, t0=1.2)
    b = person(rng, n=30, body_id=5)
    f = tmp_path / "two.csv"
    write_azure_csv(f, [a, b])
    r = load_azure_csv(f)
    assert r.body_id == 5 and np.allclose(r.positions_m, b.positions_m, atol=1e-8)
    assert any("body 5 picked" in n for n in r.notes)
    assert any("dropped: 1" in n for n in r.notes)
    assert load_azure_csv(f, body_id=1).n_frames == 10


def test_csv_units_override(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng)
    f = tmp_path / "m.csv"
    write_azure_csv(f, replace(a, positions_m=a.positions_m / 1000.0))  # numbers in metres
    r = load_azure_csv(f, units="m")
    assert np.allclose(r.positions_m, a.positions_m, atol=1e-6)  # 6 decimals of the number


# --------------------------------------------------------------------------- JSON
def test_json_round_trip_two_bodies(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng, n=30, body_id=3, conf=False)
    b = person(rng, n=8, body_id=1, t0=1.1, conf=False)
    f = tmp_path / "a.json"
    write_azure_json(f, [a, b], sdk_version="1.1.2")
    doc = json.loads(f.read_text())
    assert doc["k4abt_sdk_version"] == "1.1.2" and len(doc["joint_names"]) == 32
    assert {"timestamp_usec", "bodies"} <= set(doc["frames"][0])
    r = load_azure_json(f)
    assert r.body_id == 3 and r.n_frames == 30 and r.sdk_version == "1.1.2"
    assert not r.has_state and (r.state == -1).all()
    assert any("no confidence" in n for n in r.notes)
    assert any("dropped: 1" in n for n in r.notes)
    assert np.abs(r.positions_m - a.positions_m).max() < 1e-8
    rb = load_azure_json(f, body_id=1)
    assert rb.n_frames == 8 and np.allclose(rb.positions_m, b.positions_m, atol=1e-8)


def test_json_frames_parsed_one_by_one_as_json_loads_would(
        tmp_path: Path, rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch) -> None:
    """The frames parsed and compacted one by one (a long file's parsed objects
    never all exist) give the recording json.loads of the whole file gives; an odd document
    (nulls, booleans, pretty-printed, trailing data) gives the same result or error."""
    from kinect_eval.io import azure

    a = person(rng, n=12, body_id=2, conf=False)
    b = person(rng, n=4, body_id=5, t0=1.05, conf=False)
    f = tmp_path / "a.json"
    write_azure_json(f, [a, b], sdk_version="1.1.2")
    doc = json.loads(f.read_text())
    doc["frames"][3]["bodies"][0]["joint_positions"][4][1] = None
    pretty = tmp_path / "pretty.json"
    pretty.write_text(json.dumps(doc, indent=1))
    boolean = tmp_path / "bool.json"
    doc["frames"][5]["bodies"][0]["joint_positions"][2][0] = True
    boolean.write_text(json.dumps(doc))
    trailing = tmp_path / "trailing.json"
    trailing.write_text(f.read_text() + " x")

    def outcome(path: Path) -> object:
        try:
            r = load_azure_json(path)
        except InputFileError as exc:
            return str(exc)
        return (r.time_s.tolist(), np.nan_to_num(r.positions_m, nan=-9.0).tolist(), r.notes)

    streamed = {p: outcome(p) for p in (f, pretty, boolean, trailing)}
    assert azure._parse_frames_one_by_one(f.read_text()) is not None
    assert isinstance(streamed[boolean], str) and isinstance(streamed[trailing], str)
    monkeypatch.setattr(azure, "_parse_frames_one_by_one", lambda text: None)
    assert streamed == {p: outcome(p) for p in (f, pretty, boolean, trailing)}


def test_json_frames_without_bodies(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng, n=5, conf=False)
    f = tmp_path / "e.json"
    write_azure_json(f, a, sdk_version="1.0.1")
    doc = json.loads(f.read_text())
    doc["frames"].insert(0, {"timestamp_usec": 100, "frame_id": 0, "num_bodies": 0,
                             "bodies": []})
    f.write_text(json.dumps(doc))
    r = load_azure_json(f)
    assert r.n_frames == 5 and any("1 frames with no body" in n for n in r.notes)


def test_json_sdk_version_from_session(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng, layout=A26, n=5, conf=False)
    f = tmp_path / "v.json"
    write_azure_json(f, a, sdk_version="0.9.2")
    doc = json.loads(f.read_text())
    del doc["k4abt_sdk_version"]
    f.write_text(json.dumps(doc))
    r = load_azure_json(f, sdk_version="0.9.3")
    assert r.sdk_version == "0.9.3" and r.layout.name == "azure_26"


# --------------------------------------------------------------------------- rejections
def _reject(fn, f: Path, *words: str, exc: type[InputFileError] = InputFileError, **kw) -> None:
    with pytest.raises(exc) as ei:
        fn(f, **kw)
    msg = str(ei.value)
    assert str(f) in msg and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


def _csv(tmp_path: Path, rng: np.random.Generator, **kw) -> Path:
    f = tmp_path / "a.csv"
    write_azure_csv(f, person(rng, **kw))
    return f


def test_reject_empty(tmp_path: Path) -> None:
    f = tmp_path / "e.csv"
    f.write_bytes(b"\r\n")
    _reject(load_azure_csv, f, "empty")
    j = tmp_path / "e.json"
    j.write_text("")
    _reject(load_azure_json, j, "empty")


def test_reject_unknown_layout(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _csv(tmp_path, rng)
    lines = f.read_text().splitlines()
    keep = 2 + 4 * 20  # only the first 20 joints
    f.write_text("\n".join(";".join(ln.split(";")[:keep]) for ln in lines) + "\n")
    _reject(load_azure_csv, f, "20 joints", "azure_26", "azure_32", exc=UnknownFormatError)
    g = tmp_path / "x.csv"
    g.write_text("time;id\n1;2\n")
    _reject(load_azure_csv, g, "timestamp;body_idx", exc=UnknownFormatError)


def test_reject_sdk_version_mismatch(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _csv(tmp_path, rng)
    _reject(load_azure_csv, f, "0.9.2", "azure_26", "32 joints", sdk_version="0.9.2")


def test_reject_missing_columns(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _csv(tmp_path, rng)
    lines = f.read_text().splitlines()
    k = lines[0].split(";").index("KNEE_LEFT (z)")
    f.write_text("\n".join(";".join(c for i, c in enumerate(ln.split(";")) if i != k)
                           for ln in lines) + "\n")
    _reject(load_azure_csv, f, "missing columns", "KNEE_LEFT (z)")


def test_reject_non_numeric(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _csv(tmp_path, rng)
    lines = f.read_text().splitlines()
    k = lines[0].split(";").index("HEAD (y)")
    cells = lines[3].split(";")
    cells[k] = "1,5"
    lines[3] = ";".join(cells)
    f.write_text("\n".join(lines) + "\n")
    _reject(load_azure_csv, f, "'1,5'", "line 4", "HEAD (y)")


def test_reject_non_increasing(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _csv(tmp_path, rng)
    lines = f.read_text().splitlines()
    lines[4], lines[5] = lines[5], lines[4]
    f.write_text("\n".join(lines) + "\n")
    _reject(load_azure_csv, f, "non-increasing", "line 6")


def test_joint_nan_everywhere_is_noted(tmp_path: Path, rng: np.random.Generator) -> None:
    """Noted with its canonical name; validation decides whether a run needs it."""
    a = person(rng)
    a.positions_m[:, A32.index_of("ANKLE_RIGHT")] = np.nan
    f = tmp_path / "n.csv"
    write_azure_csv(f, a)
    note = "joints never measured (NaN in every frame): ANKLE_RIGHT (ankle_r)"
    assert note in load_azure_csv(f).notes
    j = tmp_path / "n.json"
    write_azure_json(j, replace(a, has_state=False), sdk_version="1.1.0")
    assert note in load_azure_json(j).notes


def test_reject_impossible_units(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng)
    f = tmp_path / "u.csv"
    write_azure_csv(f, replace(a, positions_m=a.positions_m / 1000.0))  # metres written as mm
    _reject(load_azure_csv, f, "units", "head to feet")


def test_reject_all_minus_one(tmp_path: Path, rng: np.random.Generator) -> None:
    f = tmp_path / "none.csv"
    write_azure_csv(f, person(rng, n=2))
    lines = f.read_text().splitlines()
    f.write_text(lines[0] + "\n" + "\n".join(f"{k};-1" + ";" * (lines[0].count(";") - 1)
                                              for k in (1, 2)) + "\n")
    _reject(load_azure_csv, f, "no body")


def test_reject_orientation_file(tmp_path: Path) -> None:
    f = tmp_path / "o.csv"
    f.write_text("timestamp;body_idx;PELVIS (w);PELVIS (x);PELVIS (y);PELVIS (z)\n1;1;1;0;0;0\n")
    _reject(load_azure_csv, f, "orientation", exc=UnknownFormatError)


def test_reject_bad_json(tmp_path: Path, rng: np.random.Generator) -> None:
    f = tmp_path / "b.json"
    f.write_text('{"frames": [')
    _reject(load_azure_json, f, "not valid JSON")
    f.write_text('{"frames": []}')
    _reject(load_azure_json, f, "joint_names", exc=UnknownFormatError)
    write_azure_json(f, person(rng, n=4, conf=False), sdk_version="1.1.0")
    doc = json.loads(f.read_text())
    doc["frames"][2]["timestamp_usec"] = 0
    f.write_text(json.dumps(doc))
    _reject(load_azure_json, f, "non-increasing", "frames[2]")
    doc["frames"][2]["timestamp_usec"] = "soon"
    f.write_text(json.dumps(doc))
    _reject(load_azure_json, f, "non-numeric", "frames[2].timestamp_usec")
    doc["frames"][2]["timestamp_usec"] = 1_066_667
    doc["frames"][1]["bodies"][0]["joint_positions"] = [[1, 2, 3]]
    f.write_text(json.dumps(doc))
    _reject(load_azure_json, f, "frames[1].bodies[0].joint_positions", "32")
