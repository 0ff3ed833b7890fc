"""The joint angles in the cohort statistics: the per-subject summary and the three analyses
(between subjects, fused minus raw, agreement with the reference), against values worked out
here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kinect_eval.evaluation.angles import ANGLES
from kinect_eval.evaluation.cohort import SessionOutcome, aggregate, subject_summary
from kinect_eval.evaluation.evaluate import build_tables
from kinect_eval.joints import RETAINED_JOINTS
from kinect_eval.results import CameraEval, FusedEval, TrialResult
from kinect_eval.session.cohort import Cohort


def _subject(subject: str, k: int) -> pd.DataFrame:
    """Subject ``k``'s summary rows: knee flexion of a raw camera at -80° (bias 4 + k, RMSE
    10 + 2k, mean angle 50 + 5k against the reference's 46 + 4k... on its frames) and of a
    fusion (bias 1, RMSE 6 + k; angle 47 + 5k against 46 + 5k: a constant offset)."""
    rows = []
    for src, placement, variant, bias, rms, ang, ref in (
            ("raw", -80.0, "", 4.0 + k, 10.0 + 2 * k, 50.0 + 5 * k, 46.0 + 4 * k),
            ("fusion", np.nan, "H", 1.0, 6.0 + k, 47.0 + 5 * k, 46.0 + 5 * k)):
        rows.append({"subject": subject, "sensor_model": "kinect2", "source": src,
                     "placement_deg": placement, "variant": variant,
                     "quantity": "joint_angle_error", "item": "knee_flexion_r",
                     "mean_deg": bias, "sd_deg": 3.0, "rmse_deg": rms, "mean_abs_deg": rms - 1,
                     "mean_angle_deg": ang, "reference_angle_deg": ref, "n_frames": 100})
    return pd.DataFrame(rows)


def test_angle_statistics_over_subjects() -> None:
    co = Cohort("t", Path("cohort.toml"), (), seed=2, n_bootstrap=400)
    ks = [1, 2, 3, 5, 8]
    out = [SessionOutcome(f"S{k}", True, _subject(f"S{k}", k)) for k in ks]
    tables = aggregate(co, out, {"kinect2": [-80.0]})
    t4 = tables.table4.set_index("source")
    raw = t4.loc["raw"]
    assert raw["angle"] == "knee_flexion_r" and raw["n_subjects"] == 5
    assert raw["mean_deg"] == pytest.approx(np.mean([4.0 + k for k in ks]))
    assert raw["between_sd_deg"] == pytest.approx(np.std([4.0 + k for k in ks], ddof=1))
    assert raw["within_sd_deg"] == 3.0
    assert raw["rmse_deg"] == pytest.approx(np.mean([10.0 + 2 * k for k in ks]))
    assert raw["ci_low_deg"] < raw["mean_deg"] < raw["ci_high_deg"]
    st = tables.stats[tables.stats["quantity"].isin(["joint_angle_error", "joint_angle"])]
    paired = st[st["analysis"] == "fused_minus_raw"].set_index("statistic")["value"]
    d = np.array([(6.0 + k) - (10.0 + 2 * k) for k in ks])  # fused minus raw RMSE
    assert paired["rmse_diff_deg"] == pytest.approx(d.mean())
    assert paired["wilcoxon_p"] == pytest.approx(stats.wilcoxon(d).pvalue)
    assert paired["paired_t"] == pytest.approx(stats.ttest_1samp(d, 0.0).statistic)
    agree = st[st["analysis"] == "agreement_with_reference"]
    assert set(agree["quantity"]) == {"joint_angle"}
    raw_ba = agree[agree["source"] == "raw"].set_index("statistic")["value"]
    diff = np.array([(50.0 + 5 * k) - (46.0 + 4 * k) for k in ks])
    assert raw_ba["ba_bias_deg"] == pytest.approx(diff.mean())
    assert raw_ba["ba_loa_high_deg"] == pytest.approx(diff.mean() + 1.96 * diff.std(ddof=1))
    fus_ba = agree[agree["source"] == "fusion"].set_index("statistic")["value"]
    assert fus_ba["ba_bias_deg"] == pytest.approx(1.0)
    assert fus_ba["icc3_1"] == pytest.approx(1.0)       # a constant offset: consistent
    assert 0.9 < fus_ba["icc2_1"] < 1.0                 # but not in absolute agreement


def _trials(n: int = 10) -> list[TrialResult]:
    """Two trials of one raw camera and one fusion: the camera's angles 40 + frame index,
    its errors random; Table 2 drops frame 4 of the first trial (every joint) and frame 7's
    right ankle."""
    rng = np.random.default_rng(6)
    out = []
    for k in range(2):
        err = rng.uniform(0.01, 0.1, (n, len(RETAINED_JOINTS)))
        if k == 0:
            err[4] = np.nan
            err[7, RETAINED_JOINTS.index("ankle_r")] = np.nan
        z = np.zeros((n, 14))
        angles = (40.0 + np.arange(n, dtype=np.float32))[:, None] * np.ones((1, len(ANGLES)))
        cam = CameraEval(sensor_id="k2", sensor_model="kinect2", placement_deg=-80.0,
                         joint_err_m=err, seg_len_m=z, seg_err_m=z, offset_s=0.0,
                         offset_source="manifest", offset_quality=1.0, offset_trusted=True,
                         n_frames=n, angles_deg=angles.astype(np.float32),
                         angle_err_deg=rng.normal(2.0, 3.0, (n, len(ANGLES))).astype(np.float32))
        fus = FusedEval(sensor_model="kinect2", variant="H", sensors=("k2",),
                        joint_err_m=err.copy(), seg_len_m=z, seg_err_m=z,
                        time_s=np.arange(n) / 30.0, names=(), positions_mocap_m=None, n_gated=0,
                        angle_err_deg=rng.normal(0.0, 1.0, (n, len(ANGLES))).astype(np.float32))
        out.append(TrialResult(trial_id=f"t{k}", task="squat", n_mocap_frames=n,
                               reference_notes=(), cameras=[cam], fused=[fus], calibration={}))
    return out


def test_subject_summary_angles_are_table4s_on_the_same_frames() -> None:
    """The per-subject rows of a session are its Table 4 cells (the same frames), with the
    mean angle of the series and of the reference on those frames (NaN for a series whose
    angles were not kept)."""
    trials = _trials()
    summary = subject_summary("S1", trials)
    rows = summary[summary["quantity"] == "joint_angle_error"]
    assert len(rows) == 2 * len(ANGLES)  # the raw camera and the fusion
    table4 = build_tables(trials)["table4"]
    for source in ("raw", "fusion"):
        mine = rows[rows["source"] == source].set_index("item")
        for _, cell in table4[table4["source"] == source].iterrows():
            r = mine.loc[cell["angle"]]
            for col in ("mean_deg", "sd_deg", "rmse_deg", "mean_abs_deg"):
                assert r[col] == pytest.approx(cell[col]), (source, col)
            assert r["n_frames"] == cell["n_frames"]
    knee = rows[rows["source"] == "raw"].set_index("item").loc["knee_flexion_r"]
    angle = np.concatenate([40.0 + np.array([f for f in range(10) if f not in (4, 7)]),
                            40.0 + np.arange(10.0)])  # on the frames Table 2 scores
    assert knee["n_frames"] == angle.size
    assert knee["mean_angle_deg"] == pytest.approx(angle.mean())
    assert knee["reference_angle_deg"] == pytest.approx(angle.mean() - knee["mean_deg"])
    fused_knee = rows[rows["source"] == "fusion"].set_index("item").loc["knee_flexion_r"]
    assert np.isnan(fused_knee["mean_angle_deg"]) and np.isfinite(fused_knee["mean_deg"])
