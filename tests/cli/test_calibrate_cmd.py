import dataclasses
import json
import re

import numpy as np
from scipy.spatial.transform import Rotation

from kinect_eval.alignment.calibration import apply_transform, invert_transform
from kinect_eval.cli.main import main
from kinect_eval.io.azure import load_azure_csv, write_azure_csv
from kinect_eval.io.kinect2_csv import write_kinect2_csv
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import SkeletonRecording

R_TRUE = Rotation.from_euler("zyx", [3.0, 80.0, -7.0], degrees=True).as_matrix()
T_TRUE = np.array([-2.1, 0.2, 1.7])
KEYS = {"rotation", "translation_m", "residual_mm", "frames_used", "converged"}
TIME_KEYS = {"time_offset_s", "time_offset_ci_s", "time_offset_source", "time_offset_trusted",
             "same_clock"}


def test_recovers_known_transform_of_real_azure_recording(real_data, tmp_path, capsys):
    """Done-when check: the real Azure recording, and the same recording seen from a second,
    synthetic viewpoint (known R, t) on a clock 0.5 s ahead."""
    src = real_data / "pymocapviewer" / "azure_positions.csv"
    rec = load_azure_csv(src)
    pb = apply_transform(rec.positions_m, *invert_transform(R_TRUE, T_TRUE))
    b = dataclasses.replace(rec, positions_m=pb, time_s=rec.time_s + 0.5)
    b_path = tmp_path / "b.csv"
    write_azure_csv(b_path, b)
    out = tmp_path / "out" / "calib.json"
    before = src.read_bytes()
    code = main(["calibrate", str(src), str(b_path), "--json", str(out), "--offset-b-s", "0.5"])
    text = capsys.readouterr().out
    assert code == 0
    assert src.read_bytes() == before
    doc = json.loads(out.read_text())
    assert set(doc) == KEYS | TIME_KEYS
    assert doc["time_offset_s"] == 0.5 and doc["time_offset_source"] == "given"
    np.testing.assert_allclose(np.array(doc["rotation"]), R_TRUE, atol=1e-6)
    np.testing.assert_allclose(np.array(doc["translation_m"]), T_TRUE, atol=1e-6)
    assert doc["residual_mm"] < 0.01
    assert doc["frames_used"] == rec.n_frames
    assert doc["converged"] is True
    for word in ("rotation", "translation_m", "residual_mm", "frames_used", "converged: yes"):
        assert word in text


def _kinect2_pair(rng, n=120, offset=0.0, collinear=False):
    lay = load_layout("kinect2_25")
    t = np.arange(n) / 30.0
    if collinear:
        line = np.zeros((lay.n_joints, 3))
        line[:, 1] = np.linspace(-0.8, 0.8, lay.n_joints)
        line[lay.canonical_index("head"), 1] = 0.85  # a standing adult's height, on a line
        line[[lay.canonical_index("foot_l"), lay.canonical_index("foot_r")], 1] = -0.85
        pa = np.repeat(line[None], n, axis=0) + np.array([0.0, 0.0, 2.5])
    else:
        base = rng.normal(scale=[0.25, 0.45, 0.12], size=(lay.n_joints, 3)) + [0.0, 0.0, 2.5]
        f = rng.uniform(0.2, 1.0, size=(lay.n_joints, 3))
        pa = base[None] + 0.1 * np.sin(2 * np.pi * f[None] * t[:, None, None])
    pb = apply_transform(pa, *invert_transform(R_TRUE, T_TRUE))
    st = np.full(pa.shape[:2], 2, dtype=np.int8)
    a = SkeletonRecording("kinect2", lay, t, pa, st)
    b = SkeletonRecording("kinect2", lay, t + offset, pb, st.copy())
    return a, b


def test_kinect2_csv_pair(rng, tmp_path, capsys):
    a, b = _kinect2_pair(rng, offset=-0.25)
    write_kinect2_csv(tmp_path / "a.csv", a)
    write_kinect2_csv(tmp_path / "b.csv", b)
    out = tmp_path / "c.json"
    code = main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"),
                 "--offset-b-s", "-0.25", "--json", str(out)])
    assert code == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    np.testing.assert_allclose(np.array(doc["rotation"]), R_TRUE, atol=1e-7)
    np.testing.assert_allclose(np.array(doc["translation_m"]), T_TRUE, atol=1e-7)
    assert "weighting: state" in capsys.readouterr().out


def test_without_the_offset_frames_do_not_match(rng, tmp_path, capsys):
    a, b = _kinect2_pair(rng, offset=30.0)
    write_kinect2_csv(tmp_path / "a.csv", a)
    write_kinect2_csv(tmp_path / "b.csv", b)
    out = tmp_path / "c.json"
    code = main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"),
                 "--json", str(out)])
    err = capsys.readouterr().err
    assert code != 0
    assert "cannot calibrate" in err and "too few matched frames" in err
    assert "Traceback" not in err
    assert not out.exists()


def test_degenerate_pose_is_a_clear_error(rng, tmp_path, capsys):
    a, b = _kinect2_pair(rng, collinear=True)
    write_kinect2_csv(tmp_path / "a.csv", a)
    write_kinect2_csv(tmp_path / "b.csv", b)
    out = tmp_path / "c.json"
    code = main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"),
                 "--json", str(out)])
    err = capsys.readouterr().err
    assert code != 0
    assert "rotation undetermined" in err
    assert not out.exists()


def test_missing_file(tmp_path, capsys):
    code = main(["calibrate", str(tmp_path / "nope.csv"), str(tmp_path / "nope2.csv")])
    err = capsys.readouterr().err
    assert code != 0 and "nope.csv" in err and "Traceback" not in err


def _second_view(rec, rng, offset_s, phase_s, noise_m=0.01):
    """The real recording seen by a second camera: rotated and translated (R_TRUE, T_TRUE),
    sampling ``phase_s`` after A (linear interpolation of A), on a clock ``offset_s`` ahead."""
    from kinect_eval.alignment.timealign import interpolate

    tb = rec.time_s[:-1] + phase_s
    pb = apply_transform(interpolate(rec.time_s, rec.positions_m, tb),
                         *invert_transform(R_TRUE, T_TRUE))
    pb = pb + noise_m * rng.standard_normal(pb.shape)
    return dataclasses.replace(rec, time_s=tb + offset_s, positions_m=pb, state=rec.state[:-1])


def test_estimates_prints_and_writes_the_offset(real_data, tmp_path, capsys, rng):
    """The real Azure recording against a second view of it 0.4137 s ahead and half a frame
    out of phase: the offset is estimated within a few ms, printed with its interval,
    written to the JSON, and used."""
    src = real_data / "pymocapviewer" / "azure_positions.csv"
    rec = load_azure_csv(src)
    b_path = tmp_path / "b.csv"
    write_azure_csv(b_path, _second_view(rec, rng, 0.4137, 0.0167))
    out = tmp_path / "c.json"
    assert main(["calibrate", str(src), str(b_path), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    m = re.search(r"time offset \(B clock minus A clock\): ([-+0-9.]+) ms, 95 % interval "
                  r"\[([-+0-9.]+), ([-+0-9.]+)\] ms", text)
    assert m is not None, text
    doc = json.loads(out.read_text())
    # B samples at A's instants + phase, stamped + offset: its stamp minus the offset is the
    # instant it saw, so B's clock minus A's clock is the offset alone
    true_offset = 0.4137
    assert abs(doc["time_offset_s"] - true_offset) < 0.005
    lo, hi = doc["time_offset_ci_s"]
    assert lo <= doc["time_offset_s"] <= hi and hi - lo < 0.05
    assert doc["time_offset_source"] == "estimated" and doc["same_clock"] is False
    assert abs(float(m.group(1)) / 1e3 - doc["time_offset_s"]) < 1e-4
    np.testing.assert_allclose(np.array(doc["rotation"]), R_TRUE, atol=2e-3)


def test_interpolation_beats_nearest_frames_for_a_sub_frame_offset(real_data, rng):
    """With nearest-frame matching a half-frame shift changes only the pairing.
    Interpolating B at A's frames with the true offset brings the residual down to the noise;
    nearest frames cannot."""
    from kinect_eval.alignment.calibration import calibrate_skeletons

    rec = load_azure_csv(real_data / "pymocapviewer" / "azure_positions.csv")
    b = _second_view(rec, rng, 0.25, 1 / 60, noise_m=0.002)
    interp = calibrate_skeletons(rec, b, time_offset_b_s=0.25)
    nearest = calibrate_skeletons(rec, b, time_offset_b_s=0.25, match="nearest")
    assert interp.residual_mm < 0.8 * nearest.residual_mm
    assert interp.frames_used >= nearest.frames_used - 2


def test_same_clock_and_given_offset(rng, tmp_path, capsys):
    a, b = _kinect2_pair(rng, offset=0.0)
    write_kinect2_csv(tmp_path / "a.csv", a)
    write_kinect2_csv(tmp_path / "b.csv", b)
    out = tmp_path / "c.json"
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"),
                 "--same-clock", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["same_clock"] is True and doc["time_offset_s"] == 0.0
    assert doc["time_offset_source"] == "same_clock" and doc["time_offset_ci_s"] is None
    assert "--same-clock" in capsys.readouterr().out
    code = main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"),
                 "--same-clock", "--offset-s", "0.1"])
    assert code != 0
    assert "--same-clock means an offset of 0" in capsys.readouterr().err
