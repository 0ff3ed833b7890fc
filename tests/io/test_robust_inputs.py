"""Inputs that used to give a traceback, a hang or a silent absurd value.

Each test names the issue item it covers. Every rejection must be one line naming the file.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import InputFileError, KinectEvalError
from kinect_eval.io.azure import load_azure_csv, load_azure_json, write_azure_csv, write_azure_json
from kinect_eval.io.detect import detect_format, load_skeleton, sniff_text_encoding
from kinect_eval.io.kinect2_csv import load_kinect2_csv, write_kinect2_csv
from kinect_eval.io.resources import load_layout, read_toml
from kinect_eval.recordings import SkeletonRecording


def body(layout_name: str, n: int = 12, t0: float = 1.0, rate_hz: float = 30.0
         ) -> SkeletonRecording:
    """A standing body 2.5 m in front of the camera (head 1.6 m above the feet)."""
    lay = load_layout(layout_name)
    up = lay.up_vector()
    rng = np.random.default_rng(3)
    base = rng.uniform(-0.2, 0.2, size=(lay.n_joints, 3)) + [0.0, 0.0, 2.5]
    base[lay.canonical_index("head")] += 0.8 * up
    for s in ("foot_l", "foot_r"):
        base[lay.canonical_index(s)] -= 0.8 * up
    pos = base[None] + rng.normal(scale=0.003, size=(n, lay.n_joints, 3))
    state = np.full((n, lay.n_joints), 2, dtype=np.int8)
    return SkeletonRecording(lay.sensor_model, lay, t0 + np.arange(n) / rate_hz, pos, state,
                             has_state=lay.state_kind != "none")


def one_line(exc: pytest.ExceptionInfo[BaseException], f: Path) -> str:
    msg = str(exc.value)
    assert str(f) in msg, msg
    assert "\n" not in msg, msg
    return msg


@pytest.fixture
def k2(tmp_path: Path) -> Path:
    f = tmp_path / "k2.csv"
    write_kinect2_csv(f, body("kinect2_25"))
    return f


@pytest.fixture
def az_csv(tmp_path: Path) -> Path:
    f = tmp_path / "az.csv"
    write_azure_csv(f, body("azure_32"))
    return f


@pytest.fixture
def az_json(tmp_path: Path) -> Path:
    f = tmp_path / "az.json"
    write_azure_json(f, body("azure_32"), sdk_version="1.1.0")
    return f


def _set_cell(f: Path, row: int, col: int, value: str, sep: str) -> None:
    lines = f.read_text().splitlines()
    data = [i for i, ln in enumerate(lines) if ln and not ln.startswith("#")][1:]
    cells = lines[data[row]].split(sep)
    cells[col] = value
    lines[data[row]] = sep.join(cells)
    f.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- item 1
@pytest.mark.parametrize("payload", [b"schema_version = 1 # Ren\xe9e\n", b"\x00\x50" + bytes(600)])
def test_item1_toml_not_utf8_is_one_line(tmp_path: Path, payload: bytes) -> None:
    f = tmp_path / "p.toml"
    f.write_bytes(payload)
    with pytest.raises(InputFileError) as ei:
        read_toml(f)
    msg = one_line(ei, f)
    assert "UTF-8" in msg or "binary" in msg


# --------------------------------------------------------------------------- item 5
@pytest.mark.parametrize("value", ["1e308", "-1e308", "inf", "-inf", "1e400", "nan(1)"])
def test_item5_kinect2_absurd_coordinate_rejected_with_place(k2: Path, value: str) -> None:
    _set_cell(k2, 3, 2 + 4 * 3 + 1, value, ",")  # Head_y of the 4th data row
    with pytest.raises(InputFileError) as ei:
        load_kinect2_csv(k2)
    msg = one_line(ei, k2)
    assert value in msg and "Head_y" in msg
    line_no = [i for i, ln in enumerate(k2.read_text().splitlines(), 1)
               if ln and not ln.startswith("#")][1 + 3]
    assert f"line {line_no}" in msg


def test_item5_kinect2_nan_and_empty_still_missing(k2: Path) -> None:
    _set_cell(k2, 2, 2, "nan", ",")
    _set_cell(k2, 3, 3, "", ",")
    r = load_kinect2_csv(k2)
    assert np.isnan(r.positions_m[2, 0]).all() and np.isnan(r.positions_m[3, 0]).all()


@pytest.mark.parametrize("value", ["1e308", "inf", "1e400"])
def test_item5_azure_csv_absurd_coordinate(az_csv: Path, value: str) -> None:
    header = az_csv.read_text().splitlines()[0].split(";")
    col = header.index("HEAD (z)")
    _set_cell(az_csv, 5, col, value, ";")
    with pytest.raises(InputFileError) as ei:
        load_azure_csv(az_csv)
    msg = one_line(ei, az_csv)
    assert value in msg and "HEAD (z)" in msg


def test_item5_azure_json_absurd_coordinate(az_json: Path) -> None:
    doc = json.loads(az_json.read_text())
    doc["frames"][4]["bodies"][0]["joint_positions"][3][1] = 1e308
    az_json.write_text(json.dumps(doc))
    with pytest.raises(InputFileError) as ei:
        load_azure_json(az_json)
    msg = one_line(ei, az_json)
    assert "1e+308" in msg and "frames[4].bodies[0].joint_positions[3]" in msg
    doc["frames"][4]["bodies"][0]["joint_positions"][3][1] = None  # null: missing, accepted
    az_json.write_text(json.dumps(doc))
    assert np.isnan(load_azure_json(az_json).positions_m[4, 3]).all()


def test_item5_json_infinity_literal_rejected(az_json: Path) -> None:
    text = az_json.read_text()
    doc = json.loads(text)
    doc["frames"][2]["bodies"][0]["joint_positions"][0][0] = float("inf")
    az_json.write_text(json.dumps(doc))  # writes the non-standard literal Infinity
    with pytest.raises(InputFileError) as ei:
        load_azure_json(az_json)
    assert "Infinity" in one_line(ei, az_json)


def test_item5_kinect2_absurd_last_time(k2: Path) -> None:
    _set_cell(k2, 11, 0, "1e308", ",")
    with pytest.raises(InputFileError) as ei:
        load_kinect2_csv(k2)
    msg = one_line(ei, k2)
    assert "1e+308" in msg and "time_s" in msg


def test_item5_kinect2_unix_epoch_time_accepted(tmp_path: Path) -> None:
    f = tmp_path / "epoch.csv"
    write_kinect2_csv(f, body("kinect2_25", t0=1.7e9))
    r = load_kinect2_csv(f)
    assert r.time_s[0] == pytest.approx(1.7e9) and r.rate_hz == pytest.approx(30.0, rel=1e-3)


def test_item5_azure_timestamp_in_seconds_rejected(tmp_path: Path) -> None:
    f = tmp_path / "az_s.csv"
    rec = body("azure_32", t0=0.5)
    write_azure_csv(f, rec)
    lines = f.read_text().splitlines()
    out = [lines[0]]
    for k, ln in enumerate(lines[1:]):
        cells = ln.split(";")
        cells[0] = f"{0.5 + k / 30.0:.6f}"  # seconds where microseconds belong
        out.append(";".join(cells))
    f.write_text("\n".join(out) + "\n")
    with pytest.raises(InputFileError) as ei:
        load_azure_csv(f)
    msg = one_line(ei, f)
    assert "Hz" in msg and "microseconds" in msg


# --------------------------------------------------------------------------- item 7
def test_item7_deep_json(tmp_path: Path) -> None:
    f = tmp_path / "deep.json"
    depth = 100_000
    f.write_text('{"joint_names": [], "frames": ' + "[" * depth + "]" * depth + "}")
    with pytest.raises(InputFileError) as ei:
        load_skeleton(f)
    assert "deep" in one_line(ei, f)


@pytest.mark.parametrize("text", ["x = " + "[" * 50_000 + "]" * 50_000 + "\n",
                                  "x = " + "{a = " * 20_000 + "1" + "}" * 20_000 + "\n"])
def test_item7_deep_toml(tmp_path: Path, text: str) -> None:
    f = tmp_path / "deep.toml"
    f.write_text(text)
    with pytest.raises(InputFileError) as ei:
        read_toml(f)
    assert "deep" in one_line(ei, f)


# --------------------------------------------------------------------------- item 9
def test_item9_csv_named_json_is_told_by_content(k2: Path, az_csv: Path, tmp_path: Path) -> None:
    a = tmp_path / "kinect.json"
    a.write_bytes(k2.read_bytes())
    b = tmp_path / "azure.json"
    b.write_bytes(az_csv.read_bytes())
    assert detect_format(a) == "kinect2_csv"
    assert detect_format(b) == "azure_csv"
    assert load_skeleton(a).n_frames == 12


def test_item9_json_keys_far_from_both_ends(tmp_path: Path) -> None:
    rec = body("azure_32", n=3)
    f = tmp_path / "big.json"
    write_azure_json(f, rec, sdk_version="1.1.0")
    doc = json.loads(f.read_text())
    pad = "x" * 200_000
    text = ('{"comment_a": "' + pad + '", "joint_names": ' + json.dumps(doc["joint_names"])
            + ', "frames": ' + json.dumps(doc["frames"]) + ', "comment_z": "' + pad + '"}')
    f.write_text(text)
    assert detect_format(f) == "azure_json"
    assert load_skeleton(f).n_frames == 3


# --------------------------------------------------------------------------- item 11
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_item11_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    f = tmp_path / "pipe.csv"
    os.mkfifo(f)
    for fn in (detect_format, load_skeleton, load_kinect2_csv, read_toml):
        with pytest.raises(InputFileError) as ei:
            fn(f)
        assert "is a FIFO, not a regular file" in one_line(ei, f)
    from kinect_eval.io.c3d import load_c3d

    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    assert "FIFO" in one_line(ei, f)


def test_item11_device_and_folder(tmp_path: Path) -> None:
    if Path("/dev/zero").exists():
        with pytest.raises(InputFileError) as ei:
            detect_format("/dev/zero")
        assert "character device, not a regular file" in str(ei.value)
    with pytest.raises(InputFileError) as ei:
        load_kinect2_csv(tmp_path)
    assert "is a folder, not a file" in one_line(ei, tmp_path)


# --------------------------------------------------------------------------- item 12
@pytest.mark.parametrize("encoding,bom", [("utf-16-le", b""), ("utf-16-be", b""),
                                          ("utf-16-le", b"\xff\xfe"),
                                          ("utf-16-be", b"\xfe\xff"),
                                          ("utf-8", b"\xef\xbb\xbf")])
def test_item12_text_encodings_are_read(k2: Path, tmp_path: Path, encoding: str,
                                        bom: bytes) -> None:
    text = k2.read_text(encoding="utf-8")
    f = tmp_path / "enc.csv"
    f.write_bytes(bom + text.encode(encoding))
    name = {"utf-8": "utf-8-sig"}.get(encoding, encoding)
    assert sniff_text_encoding(f.read_bytes()[:4096]) == name
    assert detect_format(f) == "kinect2_csv"
    r = load_skeleton(f)
    ref = load_kinect2_csv(k2)
    assert np.array_equal(r.positions_m, ref.positions_m, equal_nan=True)
    assert np.array_equal(r.time_s, ref.time_s)


def test_item12_sniff_is_conservative() -> None:
    assert sniff_text_encoding(b"time_s,body_id\n1,2\n") is None  # plain UTF-8/ASCII
    assert sniff_text_encoding(b"\x02\x50" + bytes(510)) is None  # a C3D header is not text
    assert sniff_text_encoding(bytes(range(256)) * 4) is None


def test_item12_binary_still_named(tmp_path: Path) -> None:
    f = tmp_path / "bin.csv"
    f.write_bytes(bytes([0, 1, 2, 3, 250, 251]) * 100)
    with pytest.raises(KinectEvalError) as ei:
        detect_format(f)
    assert re.search("binary", one_line(ei, f))
