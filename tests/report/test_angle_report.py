"""The joint-angle pages of the report: Table 4's typeset content, the angle curves, and the
forked writer of their files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kinect_eval.errors import OutputError
from kinect_eval.evaluation.angles import ANGLES
from kinect_eval.report import figures as F
from kinect_eval.report.run_outputs import in_background
from kinect_eval.results import CameraEval, FusedEval, TrialResult


def _table4() -> pd.DataFrame:
    rows = []
    cols = [("raw", 0.0, "", 1.0), ("raw", -80.0, "", 3.0), ("raw", 80.0, "", 2.0),
            ("fusion", np.nan, "H", 2.04)]
    for k, a in enumerate(ANGLES):
        for src, place, variant, rmse in cols:
            rows.append({"sensor_model": "kinect2", "source": src, "placement_deg": place,
                         "variant": variant, "angle": a, "mean_deg": -1.25 + k,
                         "sd_deg": 0.5, "rmse_deg": rmse + k, "mean_abs_deg": 1.0,
                         "n_frames": 10})
    return pd.DataFrame(rows)


def test_table4_pages_layout_and_bold_rule() -> None:
    pages = F.table4_pages(_table4())
    assert len(pages) == 1  # one sensor model, one page
    title, body, bold, cols = pages[0]
    assert title == "Table 4: joint-angle error: Kinect 2"
    assert cols == ["raw_0", "raw_m80", "raw_p80", "fusion_H"]  # the paper's order
    assert [r[0] for r in body] == [F.angle_label(a) for a in ANGLES]
    assert body[0][0] == "Trunk inclination" and body[6][0] == "Knee flexion R"
    # the bias typeset with a minus, SD and RMSE below
    assert body[0][1] == "−1.2 ± 0.5\nRMSE 1.0" and body[2][4] == "+0.8 ± 0.5\nRMSE 4.0"
    # bold: the smallest RMSE as displayed, the facing camera (raw 0°, smallest) excluded;
    # +80° (2.0) and the fusion (2.04, shown 2.0) tie
    assert bold[0] == [False, False, False, True, True]
    with pytest.raises(Exception, match="rmse_deg"):
        F.table4_pages(_table4().drop(columns="rmse_deg"))


def _trial() -> TrialResult:
    n = 30
    t = np.arange(n) / 30.0
    z = np.zeros((n, 14))

    def cam(sid: str, placement: float, offset: float) -> CameraEval:
        return CameraEval(sensor_id=sid, sensor_model="kinect2", placement_deg=placement,
                          joint_err_m=np.zeros((n, 15)), seg_len_m=z, seg_err_m=z,
                          offset_s=0.0, offset_source="manifest", offset_quality=1.0,
                          offset_trusted=True, n_frames=n, time_s=t,
                          angles_deg=(offset + np.arange(9.0)[None] + t[:, None]).astype(
                              np.float32))
    cams = [cam("k2_0", 0.0, 100.0), cam("k2_m80", -80.0, 10.0), cam("k2_p80", 80.0, 20.0)]
    fused = [FusedEval(sensor_model="kinect2", variant=v, sensors=("k2_m80", "k2_p80"),
                       joint_err_m=np.zeros((n, 15)), seg_len_m=z, seg_err_m=z, time_s=t,
                       names=(), positions_mocap_m=None, n_gated=0,
                       angles_deg=np.full((n, 9), off, np.float32))
             for v, off in (("H", 30.0), ("noH", 40.0))]
    return TrialResult(trial_id="squat1", task="squat", n_mocap_frames=n, reference_notes=(),
                       cameras=cams, fused=fused, calibration={}, reference_time_s=t,
                       reference_angles_deg=np.tile(np.arange(9.0), (n, 1)).astype(np.float32))


def test_angle_curves_show_reference_side_cameras_and_the_chosen_variant() -> None:
    fig = F.angle_curves_figure(_trial(), "H")
    axes = fig.axes
    assert len(axes) == len(ANGLES)
    for k, ax in enumerate(axes):
        lines = ax.get_lines()
        labels = [ln.get_label() for ln in lines]
        # the reference, the two fused (side) cameras, the chosen variant: not 0°, not noH
        assert labels == ["reference (mocap)", "Kinect 2 −80° (k2_m80)",
                          "Kinect 2 +80° (k2_p80)", "Kinect 2 Fusion H"]
        firsts = [float(ln.get_ydata()[0]) for ln in lines]
        assert firsts == pytest.approx([k, 10.0 + k, 20.0 + k, 30.0])
        titles = [t.get_text() for t in ax.texts]
        assert F.angle_label(ANGLES[k]) in titles
    assert "trial squat1 (squat)" in fig.get_suptitle()


def test_angle_curve_files_are_written_in_a_child_and_its_errors_come_back(tmp_path) -> None:
    trial = _trial()
    figs = [("squat1", F.angle_curves_figure(trial, "H"))]
    wait = in_background(F.save_angle_curves, figs, tmp_path)
    wait()
    for ext in ("pdf", "png"):
        assert (tmp_path / f"squat1_angles.{ext}").stat().st_size > 5_000

    def fails(path: Path) -> None:
        raise OutputError(f"{path}: cannot write")

    wait = in_background(fails, tmp_path / "x")
    with pytest.raises(OutputError, match="cannot write"):
        wait()
    wait = in_background(lambda: __import__("os")._exit(3))
    with pytest.raises(OutputError, match="exit status 3"):
        wait()
