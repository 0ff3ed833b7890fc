import numpy as np
import pandas as pd
import pytest

from kinect_eval.cli.main import main
from kinect_eval.io.tables import read_joint_centres_csv, read_segment_lengths_csv
from kinect_eval.recordings import MarkerRecording
from kinect_eval.reference.centres import REFERENCE_JOINTS, reference_joint_centres
from kinect_eval.reference.markersets import load_marker_set

RATE = 100.0

# a standing subject, lab frame x = subject's right, y = forward, z = up (metres)
STANDING = {
    "LASI": (-0.12, 0.10, 1.00), "RASI": (0.12, 0.10, 1.00),
    "LPSI": (-0.05, -0.08, 1.04), "RPSI": (0.05, -0.08, 1.04),
    "LSHO": (-0.19, 0.0, 1.45), "RSHO": (0.19, 0.0, 1.45),
    "C7": (0.0, -0.07, 1.50), "CLAV": (0.0, 0.08, 1.44), "T10": (0.0, -0.10, 1.22),
    "STRN": (0.0, 0.12, 1.28), "RBAK": (0.08, -0.11, 1.33),
    "LFHD": (-0.06, 0.08, 1.68), "RFHD": (0.06, 0.08, 1.68),
    "LBHD": (-0.06, -0.08, 1.70), "RBHD": (0.06, -0.08, 1.70),
    "LELB": (-0.25, -0.02, 1.15), "LELM": (-0.17, -0.02, 1.15),
    "RELB": (0.25, -0.02, 1.15), "RELM": (0.17, -0.02, 1.15),
    "LWRA": (-0.22, 0.20, 1.05), "LWRB": (-0.17, 0.20, 1.05),
    "RWRA": (0.22, 0.20, 1.05), "RWRB": (0.17, 0.20, 1.05),
    "LFIN": (-0.2, 0.28, 1.0), "RFIN": (0.2, 0.28, 1.0),
    "LUPA": (-0.24, -0.03, 1.3), "RUPA": (0.24, -0.03, 1.3),
    "LFRM": (-0.22, 0.1, 1.1), "RFRM": (0.22, 0.1, 1.1),
    "LTHI": (-0.16, 0.03, 0.75), "RTHI": (0.16, 0.03, 0.75),
    "LKNE": (-0.14, 0.02, 0.52), "LKNM": (-0.04, 0.02, 0.52),
    "RKNE": (0.14, 0.02, 0.52), "RKNM": (0.04, 0.02, 0.52),
    "LTIB": (-0.14, 0.0, 0.30), "RTIB": (0.14, 0.0, 0.30),
    "LANK": (-0.13, -0.02, 0.09), "LMED": (-0.06, -0.02, 0.09),
    "RANK": (0.13, -0.02, 0.09), "RMED": (0.06, -0.02, 0.09),
    "LHEE": (-0.09, -0.07, 0.05), "RHEE": (0.09, -0.07, 0.05),
    "LTOE": (-0.10, 0.13, 0.03), "RTOE": (0.10, 0.13, 0.03),
}


def _trial(n: int = 80) -> tuple[tuple[str, ...], np.ndarray]:
    labels = tuple(STANDING)
    base = np.array([STANDING[k] for k in labels])
    t = np.arange(n) / RATE
    sway = np.stack([0.02 * np.sin(2 * t), 0.5 * t, 0.01 * np.cos(3 * t)], axis=1)
    pos = base[None] + sway[:, None, :]
    pos[10:13, labels.index("LKNM")] = np.nan  # a 3-frame gap
    return labels, pos


def _in_memory(labels, pos) -> MarkerRecording:
    return MarkerRecording(labels=labels, rate_hz=RATE, time_s=np.arange(len(pos)) / RATE,
                           positions_m=pos, valid=np.isfinite(pos).all(axis=2))


@pytest.fixture
def c3d_trial(tmp_path):
    from kinect_eval.io.c3d import write_c3d

    labels, pos = _trial()
    path = tmp_path / "trial_mm.c3d"
    write_c3d(path, labels, pos, RATE, units="mm")
    return path, labels, pos


def test_reference_csv_and_segments(tmp_path, c3d_trial, capsys):
    path, labels, pos = c3d_trial
    out, seg = tmp_path / "out" / "ref.csv", tmp_path / "seg.csv"
    assert main(["reference", str(path), "--marker-set", "plugin_gait_medial",
                 "-o", str(out), "--segments", str(seg)]) == 0
    cap = capsys.readouterr()
    assert "warning" not in cap.err and "wrote" in cap.out
    df = pd.read_csv(out)
    expected_cols = ["time_s"] + [f"{j}_{a}" for j in REFERENCE_JOINTS for a in "xyz"]
    assert list(df.columns) == expected_cols
    got = read_joint_centres_csv(out)
    want = reference_joint_centres(_in_memory(labels, pos), load_marker_set("plugin_gait_medial"))
    np.testing.assert_allclose(got.positions_m, want.positions_m, atol=2e-6, equal_nan=True)
    np.testing.assert_allclose(got.time_s, np.arange(len(pos)) / RATE, atol=1e-6)
    knee_l = got.joint("knee_l")
    assert np.isnan(knee_l[10:13]).all() and np.isfinite(np.delete(knee_l, [10, 11, 12], 0)).all()
    t, lengths = read_segment_lengths_csv(seg)
    assert "upper_leg_r" in lengths and len(lengths) == 14
    # thigh: hip centre to mid-knee, a plausible length
    assert 0.35 < np.nanmedian(lengths["upper_leg_r"]) < 0.5


def test_units_of_the_file_do_not_matter(tmp_path, c3d_trial):
    from kinect_eval.io.c3d import write_c3d

    path_mm, labels, pos = c3d_trial
    path_m = tmp_path / "trial_m.c3d"
    write_c3d(path_m, labels, pos, RATE, units="m")
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for src, dst in ((path_mm, a), (path_m, b)):
        assert main(["reference", str(src), "--marker-set", "plugin_gait_medial",
                     "-o", str(dst)]) == 0
    pa, pb = read_joint_centres_csv(a).positions_m, read_joint_centres_csv(b).positions_m
    np.testing.assert_allclose(pa, pb, atol=2e-6, equal_nan=True)


def test_fill_gaps_and_harrington(tmp_path, c3d_trial, capsys):
    path, _, _ = c3d_trial
    out = tmp_path / "ref.csv"
    assert main(["reference", str(path), "--marker-set", "plugin_gait_medial", "-o", str(out),
                 "--fill-gaps-s", "0.1", "--hip", "harrington"]) == 0
    assert "gap filling" in capsys.readouterr().err
    assert np.isfinite(read_joint_centres_csv(out).joint("knee_l")).all()


def test_missing_label_is_a_clear_error(tmp_path, capsys):
    from kinect_eval.io.c3d import write_c3d

    labels, pos = _trial(20)
    keep = [i for i, lab in enumerate(labels) if lab != "RMED"]
    path = tmp_path / "no_rmed.c3d"
    write_c3d(path, [labels[i] for i in keep], pos[:, keep], RATE)
    out = tmp_path / "ref.csv"
    assert main(["reference", str(path), "--marker-set", "plugin_gait_medial",
                 "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error:") and "'ankle_med_r'" in err and "'RMED'" in err
    assert "LMED" in err and "Traceback" not in err
    assert not out.exists()


def test_bad_inputs(tmp_path, c3d_trial, capsys):
    path, _, _ = c3d_trial
    out = tmp_path / "ref.csv"
    assert main(["reference", str(path), "--marker-set", "nope", "-o", str(out)]) == 1
    assert "plugin_gait_medial" in capsys.readouterr().err
    assert main(["reference", str(tmp_path / "missing.c3d"), "--marker-set", "plugin_gait",
                 "-o", str(out)]) == 1
    assert "missing.c3d" in capsys.readouterr().err
    assert main(["reference", str(path), "--marker-set", "plugin_gait_medial", "-o", str(out),
                 "--measure", "knee=3"]) == 2
    assert not out.exists()


def test_real_movement_trial_plugin_gait(real_data, tmp_path, capsys):
    out, seg = tmp_path / "ref.csv", tmp_path / "seg.csv"
    rc = main(["reference", str(real_data / "pycgm" / "Movement_trial.c3d"),
               "--marker-set", "plugin_gait", "-o", str(out), "--segments", str(seg),
               "--measure", "knee_width_mm=141", "--measure", "ankle_width_mm=87"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "warning: medial markers are missing" in err and "knee width 141 mm" in err
    jc = read_joint_centres_csv(out)
    assert jc.names == REFERENCE_JOINTS and jc.n_frames == 323
    _, lengths = read_segment_lengths_csv(seg)
    assert 0.33 < np.nanmedian(lengths["upper_leg_l"]) < 0.55


def test_real_tennis_needs_no_subject_then_takes_one(real_data, tmp_path, capsys):
    out = tmp_path / "ref.csv"
    two = real_data / "kineticstoolkit" / "kinematics_tennis_serve_2players.c3d"
    assert main(["reference", str(two), "--marker-set", "plugin_gait", "-o", str(out)]) == 1
    assert "subject" in capsys.readouterr().err
    assert main(["reference", str(two), "--marker-set", "plugin_gait", "-o", str(out),
                 "--subject", "Viktor"]) == 0
    assert read_joint_centres_csv(out).n_frames > 0


def test_reference_from_trc_to_trc_and_c3d_read_by_other_readers(tmp_path, c3d_trial, capsys):
    """A TRC marker trial in, the reference centres out as TRC (read back by
    trc-data-reader, which this project did not write) and as C3D (read back by ezc3d)."""
    import ezc3d

    from kinect_eval.io.trc import write_trc

    path, labels, pos = c3d_trial
    trc_in = tmp_path / "trial.trc"
    write_trc(trc_in, labels, pos, np.arange(len(pos)) / RATE, rate_hz=RATE)
    ref_csv, ref_trc, ref_c3d = (tmp_path / f"ref.{s}" for s in ("csv", "trc", "c3d"))
    assert main(["reference", str(path), "--marker-set", "plugin_gait_medial",
                 "-o", str(ref_csv)]) == 0
    assert main(["reference", str(trc_in), "--marker-set", "plugin_gait_medial",
                 "-o", str(ref_trc)]) == 0
    assert main(["reference", str(trc_in), "--marker-set", "plugin_gait_medial",
                 "-o", str(ref_c3d)]) == 0
    want = read_joint_centres_csv(ref_csv)  # from the C3D input
    trc = pytest.importorskip("trc", reason="trc-data-reader (dev extra) not installed")
    other = trc.TRCData()
    other.load(str(ref_trc))
    assert other["Markers"] == list(REFERENCE_JOINTS) and other["Units"] == "mm"
    assert other["DataRate"] == pytest.approx(RATE)
    for k, j in enumerate(REFERENCE_JOINTS):
        got = np.asarray(other[j], dtype=float) / 1000.0
        np.testing.assert_allclose(got, want.positions_m[:, k], atol=2e-6, equal_nan=True)
    np.testing.assert_allclose(other["Time"], want.time_s, atol=1e-6)
    c = ezc3d.c3d(str(ref_c3d))
    assert [s.strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]] == \
        list(REFERENCE_JOINTS)
    assert c["parameters"]["POINT"]["UNITS"]["value"][0] == "mm"
    pts = np.transpose(c["data"]["points"][:3], (2, 1, 0)) / 1000.0
    finite = np.isfinite(want.positions_m).all(axis=2)
    np.testing.assert_allclose(pts[finite], want.positions_m[finite], atol=1e-5)
    capsys.readouterr()
    # an unknown suffix is an error, nothing written
    bad = tmp_path / "ref.osim"
    assert main(["reference", str(path), "--marker-set", "plugin_gait_medial",
                 "-o", str(bad)]) == 1
    assert "names no output format" in capsys.readouterr().err and not bad.exists()
    assert main(["reference", str(path), "--marker-set", "plugin_gait_medial",
                 "-o", str(bad), "--format", "trc"]) == 0
    assert bad.read_text().startswith("PathFileType\t4")
