"""Kinect 2 CSV: round trips, body choice, state spellings, and every rejection."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import InputFileError, UnknownFormatError
from kinect_eval.io.kinect2_csv import MAGIC, load_kinect2_csv, write_kinect2_csv
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import SkeletonRecording

LAYOUT = load_layout("kinect2_25")


def person(rng: np.random.Generator, n: int = 40, body_id: int = 1, t0: float = 10.0,
           height: float = 1.6) -> SkeletonRecording:
    """A Kinect 2 body standing 2.5 m in front of the sensor (Y up): head ``height`` above feet."""
    j = LAYOUT.n_joints
    base = rng.uniform([-0.3, -0.8, 2.3], [0.3, 0.6, 2.7], size=(j, 3))
    base[LAYOUT.canonical_index("head"), 1] = height - 0.9
    for side in ("foot_l", "foot_r"):
        base[LAYOUT.canonical_index(side), 1] = -0.9
    pos = base[None] + rng.normal(scale=0.01, size=(n, j, 3))
    state = rng.integers(0, 3, size=(n, j)).astype(np.int8)
    return SkeletonRecording("kinect2", LAYOUT, t0 + np.arange(n) / 30.0, pos, state,
                             body_id=body_id, sdk_version="2.0")


def _lines(f: Path) -> list[str]:
    return f.read_text().splitlines()


def test_round_trip_two_bodies(tmp_path: Path, rng: np.random.Generator) -> None:
    a = person(rng, n=40, body_id=7)
    b = person(rng, n=12, body_id=3, t0=10.2)
    a.positions_m[5, 4] = np.nan
    f = tmp_path / "k.csv"
    write_kinect2_csv(f, [a, b])
    lines = _lines(f)
    assert lines[0] == MAGIC and lines[1] == "# sdk_version=2.0"
    assert lines[2].startswith(
        "time_s,body_id,SpineBase_x,SpineBase_y,SpineBase_z,SpineBase_state,SpineMid_x,"
    )
    assert len(lines) == 3 + 52
    r = load_kinect2_csv(f)
    assert r.body_id == 7 and r.n_frames == 40 and r.sensor_model == "kinect2"
    assert r.sdk_version == "2.0" and r.has_state
    assert np.allclose(r.time_s, a.time_s, atol=1e-9)
    ok = np.isfinite(a.positions_m)
    assert np.abs(r.positions_m[ok] - a.positions_m[ok]).max() < 1e-8
    assert np.isnan(r.positions_m[5, 4]).all()
    assert (r.state == a.state).all()
    assert r.rate_hz == pytest.approx(30.0)
    assert any("body 7 picked" in n for n in r.notes) and any("dropped: 3" in n for n in r.notes)
    rb = load_kinect2_csv(f, body_id=3)
    assert rb.n_frames == 12 and np.allclose(rb.positions_m, b.positions_m, atol=1e-8)


def test_rows_grouped_by_body(tmp_path: Path, rng: np.random.Generator) -> None:
    a, b = person(rng, n=10, body_id=1), person(rng, n=6, body_id=2)
    f = tmp_path / "g.csv"
    write_kinect2_csv(f, [a, b])
    lines = _lines(f)
    rows = sorted(lines[3:], key=lambda ln: int(ln.split(",")[1]))  # body 1 block, body 2 block
    f.write_text("\n".join(lines[:3] + rows) + "\n")
    r = load_kinect2_csv(f, body_id=2)
    assert np.allclose(r.positions_m, b.positions_m, atol=1e-8)


def test_tie_goes_to_lowest_id(tmp_path: Path, rng: np.random.Generator) -> None:
    f = tmp_path / "tie.csv"
    write_kinect2_csv(f, [person(rng, n=10, body_id=9), person(rng, n=10, body_id=4)])
    assert load_kinect2_csv(f).body_id == 4


def test_state_names_and_no_state(tmp_path: Path, rng: np.random.Generator) -> None:
    rec = person(rng, n=5)
    f = tmp_path / "s.csv"
    write_kinect2_csv(f, rec)
    text = f.read_text().splitlines()
    names = {"0": "NotTracked", "1": "Inferred", "2": "Tracked"}
    head = text[2].split(",")
    rows = []
    for line in text[3:]:
        cells = line.split(",")
        for k, h in enumerate(head):
            if h.endswith("_state"):
                cells[k] = names[cells[k]]
        rows.append(",".join(cells))
    f.write_text("\n".join(text[:3] + rows) + "\n")
    assert (load_kinect2_csv(f).state == rec.state).all()
    f2 = tmp_path / "ns.csv"
    write_kinect2_csv(f2, replace(rec, has_state=False))
    r = load_kinect2_csv(f2)
    assert not r.has_state and (r.state == -1).all() and r.tracked().all()
    assert "_state" not in f2.read_text()


def test_units_override(tmp_path: Path, rng: np.random.Generator) -> None:
    rec = person(rng)
    f = tmp_path / "mm.csv"
    write_kinect2_csv(f, replace(rec, positions_m=rec.positions_m * 1000.0))  # numbers in mm
    r = load_kinect2_csv(f, units="mm")
    assert np.allclose(r.positions_m, rec.positions_m, atol=1e-8)


def test_zero_joint_is_missing(tmp_path: Path, rng: np.random.Generator) -> None:
    rec = person(rng)
    rec.positions_m[3, 7] = 0.0
    f = tmp_path / "z.csv"
    write_kinect2_csv(f, rec)
    r = load_kinect2_csv(f)
    assert np.isnan(r.positions_m[3, 7]).all() and any("(0, 0, 0)" in n for n in r.notes)


def test_docs_example_layout(tmp_path: Path) -> None:
    """The layout described in docs/formats.md, typed by hand, reads as documented."""
    header = ["time_s", "body_id"] + [f"{j}_{a}" for j in LAYOUT.joints
                                      for a in ("x", "y", "z", "state")]
    row1 = ["12.433", "72057594037928311"]
    row2 = ["12.466", "72057594037928311"]
    for j in LAYOUT.joints:
        y = 0.7 if j == "Head" else (-0.9 if j.startswith("Foot") else 0.0)
        row1 += ["0.01", str(y), "2.5", "Tracked"]
        row2 += ["0.01", str(y), "2.5", "1"]
    f = tmp_path / "doc.csv"
    f.write_text("# sdk_version=2.0\n" + "\n".join(",".join(r) for r in (header, row1, row2)))
    r = load_kinect2_csv(f)
    assert r.body_id == 72057594037928311 and r.n_frames == 2
    assert (r.state[0] == 2).all() and (r.state[1] == 1).all()
    assert r.positions_m[0, LAYOUT.index_of("Head"), 1] == pytest.approx(0.7)


# --------------------------------------------------------------------------- rejections
def _reject(f: Path, *words: str, exc: type[InputFileError] = InputFileError, **kw) -> str:
    with pytest.raises(exc) as ei:
        load_kinect2_csv(f, **kw)
    msg = str(ei.value)
    assert str(f) in msg and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def _good(tmp_path: Path, rng: np.random.Generator, name: str = "k.csv") -> Path:
    f = tmp_path / name
    write_kinect2_csv(f, person(rng, n=10))
    return f


def test_reject_empty(tmp_path: Path) -> None:
    f = tmp_path / "e.csv"
    f.write_text("")
    _reject(f, "empty")
    f.write_text("# only a comment\n\n")
    _reject(f, "empty")


def test_reject_unknown_layout(tmp_path: Path) -> None:
    f = tmp_path / "u.csv"
    f.write_text("frame,a,b\n1,2,3\n")
    msg = _reject(f, "kinect2_csv", "azure_csv", exc=UnknownFormatError)
    assert "time_s" in msg


def test_reject_missing_columns(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _good(tmp_path, rng)
    lines = _lines(f)
    head = lines[2].split(",")
    k = head.index("KneeLeft_y")
    cut = [",".join(c for i, c in enumerate(ln.split(",")) if i != k) for ln in lines[2:]]
    f.write_text("\n".join(cut) + "\n")
    _reject(f, "missing columns", "KneeLeft_y")


def test_reject_non_numeric(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _good(tmp_path, rng)
    lines = _lines(f)
    cells = lines[6].split(",")
    k = lines[2].split(",").index("ElbowRight_z")
    cells[k] = "abc"
    lines[6] = ",".join(cells)
    f.write_text("\n".join(lines) + "\n")
    _reject(f, "'abc'", "line 7", "ElbowRight_z")


def test_reject_bad_state(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _good(tmp_path, rng)
    lines = _lines(f)
    cells = lines[4].split(",")
    k = lines[2].split(",").index("Head_state")
    cells[k] = "5"
    lines[4] = ",".join(cells)
    f.write_text("\n".join(lines) + "\n")
    _reject(f, "tracking state", "line 5", "Head_state")


def test_reject_non_increasing_time(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _good(tmp_path, rng)
    lines = _lines(f)
    lines[7], lines[8] = lines[8], lines[7]  # frames 5 and 6 swapped
    f.write_text("\n".join(lines) + "\n")
    _reject(f, "non-increasing", "line 9", "10.1333 s after 10.1667 s at line 8")


def test_reject_repeated_time_of_one_body(tmp_path: Path, rng: np.random.Generator) -> None:
    rec = person(rng, n=10)
    t = rec.time_s.copy()
    t[5] = t[4]
    f = tmp_path / "rep.csv"
    write_kinect2_csv(f, replace(rec, time_s=t))
    _reject(f, "non-increasing", "line 9")


def test_mapped_joint_nan_everywhere_is_noted(tmp_path: Path, rng: np.random.Generator) -> None:
    """The loader lists it with its canonical name; whether a run needs it is validation's
    call (tests/pipeline/test_missing_joints.py)."""
    rec = person(rng)
    rec.positions_m[:, LAYOUT.index_of("WristLeft")] = np.nan
    f = tmp_path / "n.csv"
    write_kinect2_csv(f, rec)
    r = load_kinect2_csv(f)
    assert np.isnan(r.positions_m[:, LAYOUT.index_of("WristLeft")]).all()
    assert "joints never measured (NaN in every frame): WristLeft (wrist_l)" in r.notes


def test_unmapped_joint_missing_is_only_noted(tmp_path: Path, rng: np.random.Generator) -> None:
    rec = person(rng)
    rec.positions_m[:, LAYOUT.index_of("ThumbLeft")] = np.nan
    f = tmp_path / "thumb.csv"
    write_kinect2_csv(f, rec)
    r = load_kinect2_csv(f)
    assert np.isnan(r.positions_m[:, LAYOUT.index_of("ThumbLeft")]).all()
    assert any("ThumbLeft" in n for n in r.notes)


def test_reject_impossible_units(tmp_path: Path, rng: np.random.Generator) -> None:
    rec = person(rng)
    f = tmp_path / "mm.csv"
    write_kinect2_csv(f, replace(rec, positions_m=rec.positions_m * 1000.0))  # mm numbers
    _reject(f, "units", "e+03 m", "head to feet")
    f2 = tmp_path / "short.csv"
    write_kinect2_csv(f2, replace(rec, positions_m=rec.positions_m * 0.1))
    _reject(f2, "units", "0.1")


def test_reject_wrong_field_count(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _good(tmp_path, rng)
    lines = _lines(f)
    lines[5] = lines[5] + ",1,2"
    f.write_text("\n".join(lines) + "\n")
    _reject(f, "line 6", "fields")


def test_reject_unknown_body(tmp_path: Path, rng: np.random.Generator) -> None:
    f = _good(tmp_path, rng)
    _reject(f, "body 99", "bodies: 1", body_id=99)


def test_writer_is_atomic(tmp_path: Path, rng: np.random.Generator) -> None:
    f = tmp_path / "w.csv"
    f.write_text("old")
    rec = person(rng)
    with pytest.raises(ValueError):
        write_kinect2_csv(f, [rec, rec])  # same body twice
    assert f.read_text() == "old"
