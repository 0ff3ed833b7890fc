"""C3D loader and writer: real files of other labs, round trips, and every rejection."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import InputFileError
from kinect_eval.io.c3d import is_model_output_name, load_c3d, write_c3d

PIG = ("LFHD", "RFHD", "LBHD", "RBHD", "C7", "CLAV", "LASI", "RASI", "LKNE", "RKNE",
       "LANK", "RANK", "LTOE", "RTOE", "LHEE", "RHEE")


def standing(rng: np.random.Generator, n: int = 30, labels=PIG, height: float = 1.75):
    """(n, M, 3) markers of a person standing (z up, metres): head at ``height``, feet at 0."""
    m = len(labels)
    base = rng.uniform([-0.2, -0.15, 0.05], [0.2, 0.15, height - 0.1], size=(m, 3))
    for k, lab in enumerate(labels):
        if lab.endswith("HD"):
            base[k, 2] = height
        if lab[1:] in ("TOE", "HEE"):
            base[k, 2] = 0.02
    return base[None] + rng.normal(scale=0.002, size=(n, m, 3))


# --------------------------------------------------------------------------- real files
def test_movement_trial(real_data: Path) -> None:
    r = load_c3d(real_data / "pycgm" / "Movement_trial.c3d")
    assert r.rate_hz == 120.0 and r.n_frames == 323
    # header word 4 is 695 (1-based); ezc3d reports 694 (0-based); time starts at 694/120 s
    assert r.first_frame == 695
    assert r.time_s[0] == pytest.approx(694 / 120)
    assert np.allclose(np.diff(r.time_s), 1 / 120)
    assert r.units_in_file == "mm"
    assert len(r.labels) == 39
    for bad in ("LHipAngles", "LHipPower", "*115", "PELO", "LFEO", "CentreOfMass",
                "LGroundReactionForce", "RWristMoment"):
        assert bad not in r.labels
    for good in ("LASI", "RPSI", "LKNE", "RTOE", "C7", "LHEE"):
        assert good in r.labels
    # the file's gaps (3.5 % of all points) are in unlabeled points and model outputs only:
    # the 39 labelled markers are complete in this Nexus export
    assert r.valid.all()
    assert any("non-marker points excluded" in n for n in r.notes)
    # metres: ASIS width of an adult is 0.2-0.3 m
    w = np.linalg.norm(r.marker("LASI") - r.marker("RASI"), axis=1)
    assert 0.15 < np.median(w) < 0.35


def test_sample_static(real_data: Path) -> None:
    r = load_c3d(real_data / "pycgm" / "Sample_Static.c3d")
    assert r.rate_hz == 100.0 and r.n_frames == 275 and r.first_frame == 1
    assert r.time_s[0] == 0.0
    assert len(r.labels) == 35 and "*111" not in r.labels and "HEDO" not in r.labels


def test_gaitalytics_sacrum(real_data: Path) -> None:
    r = load_c3d(real_data / "gaitalytics" / "test_small.c3d")
    assert r.rate_hz == 100.0 and r.n_frames == 337
    assert "SACR" in r.labels and "LPSI" not in r.labels
    assert r.first_frame == 249 and r.time_s[0] == pytest.approx(2.48)
    assert "CentreOfMass" not in r.labels and "LHipAngles" not in r.labels


def test_tennis_serve_metres_and_prefix(real_data: Path) -> None:
    r = load_c3d(real_data / "kineticstoolkit" / "kinematics_tennis_serve.c3d")
    assert r.units_in_file == "m" and r.subject == "Derrick"
    assert r.rate_hz == 50.0 and r.n_frames == 1092
    assert len(r.labels) == 39 and "LASI" in r.labels and not any(":" in x for x in r.labels)
    w = np.linalg.norm(r.marker("LASI") - r.marker("RASI"), axis=1)
    assert 0.15 < np.nanmedian(w) < 0.35  # metres, not mm or km
    nan_file = load_c3d(real_data / "kineticstoolkit" / "kinematics_tennis_serve_nan.c3d")
    assert (~nan_file.valid).any()
    assert np.isnan(nan_file.positions_m[~nan_file.valid]).all()
    assert np.isfinite(nan_file.positions_m[nan_file.valid]).all()


def test_two_players(real_data: Path) -> None:
    f = real_data / "kineticstoolkit" / "kinematics_tennis_serve_2players.c3d"
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    msg = str(ei.value)
    assert str(f) in msg and "Derrick" in msg and "Viktor" in msg
    v = load_c3d(f, subject="Viktor")
    d = load_c3d(f, subject="Derrick")
    assert v.subject == "Viktor" and len(v.labels) == 39 and v.n_frames == 599
    assert v.first_frame == 52 and v.time_s[0] == pytest.approx(51 / 50)
    assert not np.allclose(v.marker("C7"), d.marker("C7"))
    with pytest.raises(InputFileError, match="Nobody"):
        load_c3d(f, subject="Nobody")


# --------------------------------------------------------------------------- round trips
def test_round_trip_mm_nan_first_frame(tmp_path: Path, rng: np.random.Generator) -> None:
    pos = standing(rng)
    pos[4, 2] = np.nan
    f = tmp_path / "t.c3d"
    write_c3d(f, PIG, pos, 200.0, first_frame=41)
    r = load_c3d(f)
    assert r.labels == PIG and r.rate_hz == 200.0 and r.first_frame == 41
    assert r.units_in_file == "mm"
    assert np.allclose(r.time_s, (40 + np.arange(30)) / 200.0)
    assert not r.valid[4, 2] and r.valid.sum() == r.valid.size - 1
    assert np.isnan(r.positions_m[4, 2]).all()
    ok = r.valid
    assert np.abs(r.positions_m[ok] - pos[ok]).max() < 1e-6  # float32 of mm


def test_round_trip_metres(tmp_path: Path, rng: np.random.Generator) -> None:
    pos = standing(rng)
    f = tmp_path / "m.c3d"
    write_c3d(f, PIG, pos, 100.0, units="m")
    r = load_c3d(f)
    assert r.units_in_file == "m" and r.time_s[0] == 0.0
    assert np.abs(r.positions_m - pos).max() < 1e-6


def test_more_than_255_labels(tmp_path: Path, rng: np.random.Generator) -> None:
    labels = PIG + tuple(f"X{i:03d}" for i in range(284))
    assert len(labels) == 300
    pos = standing(rng, n=5, labels=labels)
    pos[2, 290] = np.nan
    f = tmp_path / "big.c3d"
    write_c3d(f, labels, pos, 100.0)
    import ezc3d

    assert "LABELS2" in ezc3d.c3d(str(f))["parameters"]["POINT"]  # really written in 2 parts
    r = load_c3d(f)
    assert r.labels == labels
    assert np.allclose(r.marker("X283"), pos[:, 299], atol=1e-6)
    assert not r.valid[2, 290]


def test_exact_zeros_are_invalid(tmp_path: Path, rng: np.random.Generator) -> None:
    pos = standing(rng)
    pos[3, 5] = 0.0
    f = tmp_path / "z.c3d"
    write_c3d(f, PIG, pos, 100.0)
    r = load_c3d(f)
    assert not r.valid[3, 5] and np.isnan(r.positions_m[3, 5]).all()
    assert r.valid.sum() == r.valid.size - 1


def test_model_outputs_and_prefixes(tmp_path: Path, rng: np.random.Generator) -> None:
    extra = ("S:PELO", "S:LFEA", "S:*12", "S:LKneeAngles", "S:CentreOfMass", "S:LHipPower")
    labels = tuple(f"S:{x}" for x in PIG) + extra
    pos = standing(rng, labels=PIG)
    pos = np.concatenate([pos, rng.normal(size=(30, len(extra), 3))], axis=1)
    f = tmp_path / "s.c3d"
    write_c3d(f, labels, pos, 100.0)
    r = load_c3d(f)
    assert r.labels == PIG and r.subject == "S"
    assert all(is_model_output_name(x.split(":")[1]) for x in extra)
    assert not any(is_model_output_name(x) for x in PIG + ("LTIB", "LTHI", "LFIN", "SACR"))


def test_duplicate_label_first_kept(tmp_path: Path, rng: np.random.Generator) -> None:
    labels = PIG + ("LASI",)
    pos = standing(rng, labels=labels)
    f = tmp_path / "d.c3d"
    write_c3d(f, labels, pos, 100.0)
    r = load_c3d(f)
    assert r.labels == PIG
    assert np.allclose(r.marker("LASI"), pos[:, PIG.index("LASI")], atol=1e-6)
    assert any("duplicate" in n and "LASI" in n for n in r.notes)


def test_subject_selection_synthetic(tmp_path: Path, rng: np.random.Generator) -> None:
    a, b = standing(rng), standing(rng) + [2.0, 0.0, 0.0]
    labels = tuple(f"Ann:{x}" for x in PIG) + tuple(f"Bob:{x}" for x in PIG)
    f = tmp_path / "two.c3d"
    write_c3d(f, labels, np.concatenate([a, b], axis=1), 100.0)
    with pytest.raises(InputFileError, match=r"Ann, Bob"):
        load_c3d(f)
    rb = load_c3d(f, subject="Bob")
    assert rb.labels == PIG and np.allclose(rb.positions_m, b, atol=1e-6)


# --------------------------------------------------------------------------- rejections
def _msg(exc: pytest.ExceptionInfo[InputFileError], f: Path) -> str:
    msg = str(exc.value)
    assert str(f) in msg and "\n" not in msg
    return msg


def test_reject_empty(tmp_path: Path) -> None:
    f = tmp_path / "e.c3d"
    f.write_bytes(b"")
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    assert "empty" in _msg(ei, f)


def test_reject_random_bytes(tmp_path: Path, rng: np.random.Generator) -> None:
    f = tmp_path / "r.c3d"
    data = bytearray(rng.integers(0, 256, size=4096, dtype=np.uint8).tobytes())
    data[1] = 0x12
    f.write_bytes(bytes(data))
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    assert "not a C3D" in _msg(ei, f)
    data[0], data[1] = 2, 0x50  # passes the key byte: corrupt further on
    f.write_bytes(bytes(data))
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    assert "C3D" in _msg(ei, f)


@pytest.mark.parametrize("keep", [0.05, 0.5, 0.9])
def test_reject_truncated(tmp_path: Path, rng: np.random.Generator, keep: float) -> None:
    good = tmp_path / "g.c3d"
    write_c3d(good, PIG, standing(rng, n=200), 100.0)
    raw = good.read_bytes()
    f = tmp_path / "cut.c3d"
    f.write_bytes(raw[: int(len(raw) * keep)])
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    msg = _msg(ei, f)
    assert "truncated" in msg or "corrupt" in msg


def test_reject_impossible_units(tmp_path: Path, rng: np.random.Generator) -> None:
    f = tmp_path / "u.c3d"
    # numbers that are metres, declared as mm: the subject comes out 1.75 mm tall
    write_c3d(f, PIG, standing(rng) / 1000.0, 100.0, units="mm")
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    msg = _msg(ei, f)
    assert "units" in msg and "tall" in msg
    r = load_c3d(f, units="m")  # the override wins over the file
    assert 1.6 < np.nanmax(r.positions_m[..., 2]) < 1.9


def test_reject_impossible_units_without_named_markers(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    labels = tuple(f"M{i}" for i in range(10))
    f = tmp_path / "u2.c3d"
    write_c3d(f, labels, standing(rng, labels=labels) * 1000.0, 100.0, units="m")  # mm numbers
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    assert "units" in _msg(ei, f)


def test_reject_unknown_units(tmp_path: Path, rng: np.random.Generator) -> None:
    import ezc3d

    f = tmp_path / "in.c3d"
    write_c3d(f, PIG, standing(rng), 100.0)
    c = ezc3d.c3d(str(f))
    c["parameters"]["POINT"]["UNITS"]["value"] = ["inch"]
    c.write(str(f))
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    msg = _msg(ei, f)
    assert "'inch'" in msg and "POINT:UNITS" in msg
    assert load_c3d(f, units="mm").n_frames == 30


def test_reject_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "nope.c3d"
    with pytest.raises(InputFileError) as ei:
        load_c3d(f)
    assert "not found" in _msg(ei, f)


def test_write_rejects_bad_shape(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        write_c3d(tmp_path / "x.c3d", ["A"], np.zeros((3, 2, 3)), 100.0)
    assert not (tmp_path / "x.c3d").exists()


def _raise_value_error(msg: str) -> None:
    raise ValueError(msg)


def test_in_child_process_reraises_the_child_s_exception(tmp_path: Path) -> None:
    from kinect_eval.io.c3d import in_child_process

    with pytest.raises(ValueError, match="from the child"):
        in_child_process(_raise_value_error, "from the child")
    in_child_process(Path.write_text, tmp_path / "x.txt", "written")
    assert (tmp_path / "x.txt").read_text() == "written"


def test_write_c3d_does_not_keep_the_data_written(tmp_path: Path) -> None:
    """ezc3d leaks the data it writes; written in a child process, it leaves nothing here."""
    from kinect_eval.io.machine import trim_freed_memory

    def rss_mb() -> float:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    if not Path("/proc/self/statm").is_file():
        pytest.skip("needs /proc")
    pos = np.random.default_rng(0).normal(0.0, 0.3, size=(3600, 18, 3)) + [0.0, 0.0, 1.0]
    write_c3d(tmp_path / "a.c3d", [f"P{i}" for i in range(18)], pos, 30.0)
    trim_freed_memory()
    before = rss_mb()
    for _ in range(5):  # in process, each write kept ~3.4 MB
        write_c3d(tmp_path / "a.c3d", [f"P{i}" for i in range(18)], pos, 30.0)
    trim_freed_memory()
    assert rss_mb() - before < 5.0
