"""Format detection by extension and content; load_skeleton / load_any."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import InputFileError, UnknownFormatError
from kinect_eval.io.azure import write_azure_csv, write_azure_json
from kinect_eval.io.c3d import write_c3d
from kinect_eval.io.detect import detect_format, load_any, load_skeleton
from kinect_eval.io.kinect2_csv import write_kinect2_csv
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import MarkerRecording, SkeletonRecording


def skeleton(rng: np.random.Generator, layout_name: str, n: int = 10) -> SkeletonRecording:
    lay = load_layout(layout_name)
    up = lay.up_vector()
    base = rng.uniform(-0.3, 0.3, size=(lay.n_joints, 3)) + [0.0, 0.0, 2.5]
    base[lay.canonical_index("head")] += 0.8 * up
    for s in ("foot_l", "foot_r"):
        base[lay.canonical_index(s)] -= 0.8 * up
    pos = base[None] + rng.normal(scale=0.005, size=(n, lay.n_joints, 3))
    state = np.full((n, lay.n_joints), 2, dtype=np.int8)
    return SkeletonRecording(lay.sensor_model, lay, np.arange(n) / 30.0, pos, state,
                             has_state=lay.state_kind != "none")


@pytest.fixture
def files(tmp_path: Path, rng: np.random.Generator) -> dict[str, Path]:
    out = {
        "kinect2_csv": tmp_path / "k2.csv",
        "azure_csv": tmp_path / "az.csv",
        "azure_json": tmp_path / "az.json",
        "c3d": tmp_path / "m.c3d",
    }
    write_kinect2_csv(out["kinect2_csv"], skeleton(rng, "kinect2_25"))
    write_azure_csv(out["azure_csv"], skeleton(rng, "azure_32"))
    write_azure_json(out["azure_json"], skeleton(rng, "azure_32"), sdk_version="1.1.0")
    labels = ["LFHD", "RFHD", "LTOE", "RTOE"] + [f"M{i}" for i in range(8)]
    pos = rng.uniform([-0.2, -0.2, 0.0], [0.2, 0.2, 1.7], size=(5, 12, 3))
    pos[:, :2, 2], pos[:, 2:4, 2] = 1.75, 0.02
    write_c3d(out["c3d"], labels, pos, 100.0)
    return out


def test_detect_each_format(files: dict[str, Path]) -> None:
    for fmt, f in files.items():
        assert detect_format(f) == fmt


def test_detect_by_content_not_name(files: dict[str, Path], tmp_path: Path) -> None:
    for fmt, f in files.items():
        g = tmp_path / f"renamed_{fmt}.dat"
        g.write_bytes(f.read_bytes())
        assert detect_format(g) == fmt


def test_big_json_with_joint_names_last(tmp_path: Path, rng: np.random.Generator) -> None:
    f = tmp_path / "big.json"
    write_azure_json(f, skeleton(rng, "azure_32", n=400), sdk_version="1.1.0")
    text = f.read_text()
    assert text.index('"frames"') < 1000 < len(text) - 65536 < text.index('"joint_names"')
    assert detect_format(f) == "azure_json"


def test_load_any_types(files: dict[str, Path]) -> None:
    assert isinstance(load_any(files["c3d"]), MarkerRecording)
    for fmt in ("kinect2_csv", "azure_csv", "azure_json"):
        rec = load_any(files[fmt])
        assert isinstance(rec, SkeletonRecording) and rec.n_frames == 10


def test_load_skeleton_checks_sensor_model(files: dict[str, Path]) -> None:
    assert load_skeleton(files["kinect2_csv"], sensor_model="kinect2").sensor_model == "kinect2"
    with pytest.raises(InputFileError) as ei:
        load_skeleton(files["azure_csv"], sensor_model="kinect2")
    msg = str(ei.value)
    assert str(files["azure_csv"]) in msg and "kinect2" in msg and "azure_kinect" in msg
    with pytest.raises(InputFileError, match="not a depth-camera skeleton"):
        load_skeleton(files["c3d"])


def test_load_skeleton_sdk_version(files: dict[str, Path]) -> None:
    rec = load_skeleton(files["kinect2_csv"], sdk_version="2.0")
    assert rec.sdk_version == "2.0"
    with pytest.raises(InputFileError, match="azure_26"):
        load_skeleton(files["azure_csv"], sdk_version="0.9.1")


def test_detect_rejections(tmp_path: Path, rng: np.random.Generator) -> None:
    cases = {
        "empty.csv": (b"", InputFileError, "empty"),
        "blank.json": (b"  \n", InputFileError, "empty"),
        "rand.bin": (bytes([3, 7]) + rng.bytes(2000), UnknownFormatError, "known formats"),
        "bad.c3d": (b"hello world" * 100, InputFileError, "not a C3D"),
        "other.json": (b'{"a": 1}', UnknownFormatError, "joint_names"),
        "what.txt": (b"a,b,c\n1,2,3\n", UnknownFormatError, "kinect2_csv"),
    }
    for name, (data, exc, word) in cases.items():
        f = tmp_path / name
        f.write_bytes(data)
        with pytest.raises(exc) as ei:
            detect_format(f)
        msg = str(ei.value)
        assert str(f) in msg and word in msg and "\n" not in msg, msg
    with pytest.raises(InputFileError, match="not found"):
        detect_format(tmp_path / "missing.csv")
    table = tmp_path / "vicon.csv"  # a marker table is markers now (rate given at load)
    table.write_bytes(b"LFHD (x);LFHD (y);LFHD (z)\n1;2;3\n")
    assert detect_format(table) == "marker_csv"


def test_real_files_detected(real_data: Path) -> None:
    assert detect_format(real_data / "pycgm" / "Movement_trial.c3d") == "c3d"
    assert detect_format(real_data / "pymocapviewer" / "azure_positions.csv") == "azure_csv"
    assert detect_format(real_data / "pymocapviewer" / "vicon.csv") == "marker_csv"


def test_loaded_once_reads_a_file_once_per_block(files: dict[str, Path],
                                                 rng: np.random.Generator) -> None:
    """Inside the block the same file and arguments give the same (read-only) recording; a
    rewritten file, other arguments, or leaving the block read it again."""
    import os

    from kinect_eval.io.detect import load_markers, loaded_once

    k2 = files["kinect2_csv"]
    outside = load_skeleton(k2)
    assert outside.positions_m.flags.writeable
    with loaded_once():
        a = load_skeleton(k2)
        assert load_skeleton(k2) is a
        assert not a.positions_m.flags.writeable and not a.time_s.flags.writeable
        with pytest.raises(ValueError):
            a.positions_m[0, 0, 0] = 1.0
        np.testing.assert_array_equal(a.positions_m, outside.positions_m)
        assert load_skeleton(k2, sdk_version="2.0.1") is not a  # other arguments
        m = load_markers(files["c3d"])
        assert load_markers(files["c3d"]) is m
        # the file rewritten (other content, later modification time): read again
        new = skeleton(rng, "kinect2_25", n=12)
        write_kinect2_csv(k2, new)
        st = k2.stat()
        os.utime(k2, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
        b = load_skeleton(k2)
        assert b is not a and b.n_frames == 12
    assert load_skeleton(k2) is not b  # the block is over


def test_loaded_once_budget_and_errors(files: dict[str, Path], tmp_path: Path) -> None:
    """Past the budget a recording is loaded again, not kept; a bad file raises each time."""
    from kinect_eval.io.detect import loaded_once

    with loaded_once(budget_mb=0.0):
        a = load_skeleton(files["kinect2_csv"])
        assert load_skeleton(files["kinect2_csv"]) is not a
        assert a.positions_m.flags.writeable
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,body_id\n0.0\n", encoding="utf-8")
    with loaded_once():
        for _ in range(2):
            with pytest.raises((InputFileError, UnknownFormatError)):
                load_skeleton(bad)
