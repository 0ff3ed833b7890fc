"""``kinect-eval fuse`` with calibrations: refusing unknown frames, bringing cameras together."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.alignment.calibration import apply_transform, invert_transform
from kinect_eval.cli.main import main

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
AZURE = REAL / "pymocapviewer" / "azure_positions.csv"
if not AZURE.exists():  # worktrees live one level deeper than a clone
    AZURE = Path("/work/shared/data/real/pymocapviewer/azure_positions.csv")

needs_real = pytest.mark.skipif(not AZURE.exists(), reason=f"real data absent: {AZURE}")


def _two_views(tmp_path: Path, n_frames: int = 240, offset_s: float = 0.4137,
               seed: int = 2020):
    """Camera A: the real Azure recording; camera B: the same body seen from a known pose
    (R, t), as in docs/calibration.md: B samples 13 ms after A (linear interpolation of A),
    its clock runs ``offset_s`` ahead, 10 mm Gaussian noise per coordinate and 5 % of joints
    off by 0.25 m (std)."""
    from kinect_eval.alignment.timealign import interpolate
    from kinect_eval.io.azure import load_azure_csv, write_azure_csv

    a = load_azure_csv(AZURE)
    a = dataclasses.replace(a, time_s=a.time_s[:n_frames], positions_m=a.positions_m[:n_frames],
                            state=a.state[:n_frames])
    rot = Rotation.from_euler("y", -80.0, degrees=True).as_matrix()
    t = np.array([2.2, 0.05, 1.9])  # p_A = R p_B + t
    rng = np.random.default_rng(seed)
    tb = a.time_s[:-1] + 0.013
    pos_b = apply_transform(interpolate(a.time_s, a.positions_m, tb), *invert_transform(rot, t))
    pos_b += 0.010 * rng.standard_normal(pos_b.shape)
    glitch = rng.random(pos_b.shape[:2]) < 0.05
    pos_b[glitch] += 0.25 * rng.standard_normal((int(glitch.sum()), 3))
    b = dataclasses.replace(a, time_s=tb + offset_s, positions_m=pos_b, state=a.state[:-1])
    fa, fb = tmp_path / "cam_a.csv", tmp_path / "cam_b.csv"
    write_azure_csv(fa, a)
    write_azure_csv(fb, b)
    return a, fa, fb, rot, t


@needs_real
def test_fuse_with_calibration_lands_on_camera_a(tmp_path, capsys):
    from kinect_eval.io.tables import read_joint_centres_csv

    a, fa, fb, rot, t = _two_views(tmp_path)
    cal = tmp_path / "b.json"
    assert main(["calibrate", str(fa), str(fb), "--offset-b-s", "0.4137", "--json", str(cal)]) == 0
    doc = json.loads(cal.read_text())
    doc.setdefault("time_offset_s", 0.4137)  # the key `calibrate --json` writes with an offset
    cal.write_text(json.dumps(doc))
    residual_mm = doc["residual_mm"]
    assert 0 < residual_mm < 25
    capsys.readouterr()

    out = tmp_path / "fused.csv"
    code = main(["fuse", str(fa), str(fb), "--calibration", str(cal), "-o", str(out)])
    io = capsys.readouterr()
    assert code == 0, io.err
    assert "residual" in io.out and "warning" not in io.err
    fused = read_joint_centres_csv(out)
    from kinect_eval.alignment.timealign import match_frames
    from kinect_eval.io.detect import load_skeleton

    a = load_skeleton(fa)  # as the command read it
    pelvis_a = a.canonical(["spine_base"])[:, 0]
    idx, _ = match_frames(fused.time_s, a.time_s, 0.005)
    ok = idx >= 0
    assert ok.sum() > 200
    d_raw_mm = 1e3 * np.linalg.norm(
        fused.joint("spine_base")[ok][30:] - pelvis_a[idx[ok]][30:], axis=1)
    # Camera A fused alone is the filter's own floor against A's raw pelvis (16.8 mm here: the
    # model's pelvis is not the SDK's). Adding the calibrated B must move the fused pelvis off
    # A-alone's by less than the calibration residual (measured 12.5 mm residual with
    # interpolated calibration), and must not take it further from A's raw pelvis than that
    # floor plus the residual.
    solo = tmp_path / "fused_a.csv"
    assert main(["fuse", str(fa), "-o", str(solo)]) == 0
    alone = read_joint_centres_csv(solo)
    ia, _ = match_frames(fused.time_s, alone.time_s, 0.005)
    both = ia >= 0
    d_mm = 1e3 * np.linalg.norm(
        fused.joint("spine_base")[both][30:] - alone.joint("spine_base")[ia[both]][30:], axis=1)
    assert np.nanmedian(d_mm) < residual_mm, (np.nanmedian(d_mm), residual_mm)
    d_floor = 1e3 * np.linalg.norm(
        alone.joint("spine_base")[ia[both]][30:] - pelvis_a[idx[both]][30:], axis=1)
    assert np.nanmedian(d_raw_mm) < np.nanmedian(d_floor) + residual_mm

    # without the calibration, with the paper's fixed R (noise = "protocol"), the fused pelvis
    # is far from A's: the uncalibrated B pulls it by half their 107 mm (with the session's
    # noise estimate the disagreement is seen and the steadier camera weighted up instead)
    from kinect_eval.io.resources import resolve_data_file

    fixed = tmp_path / "fixed_r.toml"
    fixed.write_text(resolve_data_file("", "colombel2020").read_text(encoding="utf-8")
                     .replace('noise = "session"', 'noise = "protocol"', 1), encoding="utf-8")
    out2 = tmp_path / "fused_same.csv"
    assert main(["fuse", str(fa), str(fb), "--assume-same-frame", "-o", str(out2),
                 "--variant", "noH", "--protocol", str(fixed)]) == 0
    wrong = read_joint_centres_csv(out2)
    idx, _ = match_frames(wrong.time_s, a.time_s, 0.005)
    ok = idx >= 0
    d_wrong = np.linalg.norm(wrong.joint("spine_base")[ok] - pelvis_a[idx[ok]], axis=1)
    assert np.nanmedian(d_wrong) > 3 * residual_mm / 1e3, np.nanmedian(d_wrong)  # 107 mm


@needs_real
def test_fuse_refuses_uncalibrated_cameras_and_warns_on_bad_calibration(tmp_path, capsys):
    a, fa, fb, rot, t = _two_views(tmp_path, n_frames=120)
    out = tmp_path / "f.csv"
    assert main(["fuse", str(fa), str(fb), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "kinect-eval calibrate" in err and "--calibration" in err \
        and "--assume-same-frame" in err
    assert not out.exists()
    # a calibration that is 0.2 m off: a warning with the number
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"rotation": rot.tolist(),
                               "translation_m": (t + [0.2, 0.0, 0.0]).tolist(),
                               "time_offset_s": 0.4137, "residual_mm": 5.0}))
    assert main(["fuse", str(fa), str(fb), "--calibration", str(bad), "-o", str(out),
                 "--variant", "noH"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "200." in err or "199." in err, err
    # wrong count of calibrations, unknown output suffix, broken JSON
    assert main(["fuse", str(fa), str(fb), "--calibration", str(bad), "--calibration",
                 str(bad), "-o", str(out)]) == 2
    assert main(["fuse", str(fa), str(fb), "--assume-same-frame", "-o",
                 str(tmp_path / "f.xyz")]) == 1
    assert "names no output format" in capsys.readouterr().err
    broken = tmp_path / "broken.json"
    broken.write_text('{"rotation": [[1, 0], [0, 1]], "translation_m": [0, 0, 0]}')
    assert main(["fuse", str(fa), str(fb), "--calibration", str(broken), "-o", str(out)]) == 1
    assert "broken.json" in capsys.readouterr().err


@needs_real
def test_fuse_names_a_fused_joint_no_recording_measures(tmp_path, capsys):
    """The loaders only note a joint NaN in every frame; the fusion needs its 18 joints."""
    from kinect_eval.io.azure import load_azure_csv, write_azure_csv

    a = load_azure_csv(AZURE)
    pos = a.positions_m.copy()
    pos[:, a.layout.canonical_index("elbow_l")] = np.nan
    f = tmp_path / "no_elbow.csv"
    write_azure_csv(f, dataclasses.replace(a, positions_m=pos))
    assert main(["fuse", str(f), "--out", str(tmp_path / "fused.csv")]) == 1
    err = capsys.readouterr().err
    assert "elbow_l missing (NaN) in every frame of every recording" in err
    assert not (tmp_path / "fused.csv").exists()
