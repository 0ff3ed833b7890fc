"""Table 4 (joint-angle errors) from trial results: the frames Table 2 scores, the pooling
over trials and tasks, the columns."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from kinect_eval.evaluation.angles import ANGLES
from kinect_eval.evaluation.evaluate import TABLE4_COLUMNS, build_tables, table4_by_task
from kinect_eval.joints import RETAINED_JOINTS
from kinect_eval.results import CameraEval, FusedEval, TrialResult

N = 12


def _camera(rng: np.random.Generator, placement: float, *, lost_frame: int | None = None,
            knee_lost: int | None = None) -> CameraEval:
    err = rng.uniform(0.01, 0.1, (N, len(RETAINED_JOINTS)))
    angle_err = rng.normal(2.0, 3.0, (N, len(ANGLES)))
    if lost_frame is not None:      # Table 2 drops this frame (no body frame): every joint NaN
        err[lost_frame] = np.nan
        angle_err[lost_frame] = 1000.0  # the angles were still computable there
    if knee_lost is not None:       # Table 2 drops the right knee only
        err[knee_lost, RETAINED_JOINTS.index("knee_r")] = np.nan
        for a in ("knee_flexion_r", "hip_flexion_r"):  # the angles that use that knee
            angle_err[knee_lost, ANGLES.index(a)] = -1000.0
    z = np.zeros((N, 14))
    return CameraEval(sensor_id=f"k2_{placement:+.0f}", sensor_model="kinect2",
                      placement_deg=placement, joint_err_m=err, seg_len_m=z, seg_err_m=z,
                      offset_s=0.0, offset_source="manifest", offset_quality=1.0,
                      offset_trusted=True, n_frames=N, joint_err_by_frame={"body": err},
                      angles_deg=np.zeros((N, len(ANGLES)), np.float32),
                      angle_err_deg=angle_err.astype(np.float32))


def _fused(rng: np.random.Generator) -> FusedEval:
    err = rng.uniform(0.01, 0.1, (N, len(RETAINED_JOINTS)))
    z = np.zeros((N, 14))
    return FusedEval(sensor_model="kinect2", variant="H", sensors=("k2_-80", "k2_+80"),
                     joint_err_m=err, seg_len_m=z, seg_err_m=z, time_s=np.arange(N) / 30.0,
                     names=(), positions_mocap_m=None, n_gated=0,
                     angle_err_deg=rng.normal(-1.0, 2.0, (N, len(ANGLES))).astype(np.float32))


def _trials() -> list[TrialResult]:
    rng = np.random.default_rng(21)
    out = []
    for k, task in enumerate(("squat", "squat", "waving")):
        cams = [_camera(rng, -80.0, lost_frame=4 if k == 0 else None,
                        knee_lost=7 if k == 0 else None), _camera(rng, 80.0)]
        out.append(TrialResult(trial_id=f"{task}{k}", task=task, n_mocap_frames=N,
                               reference_notes=(), cameras=cams, fused=[_fused(rng)],
                               calibration={}))
    return out


def _kept(ev: CameraEval | FusedEval, angle: str) -> np.ndarray:
    """The errors of ``angle`` on the frames where Table 2 scored the joints it uses, written
    again here from the joints each definition names."""
    joints = {"knee_flexion_r": ["hip_r", "knee_r", "ankle_r"],
              "elbow_flexion_l": ["shoulder_l", "elbow_l", "wrist_l"],
              "hip_flexion_l": ["hip_l", "knee_l", "hip_r", "neck"],
              "trunk_inclination": ["neck"]}[angle]
    ok = np.isfinite(ev.joint_err_m[:, [RETAINED_JOINTS.index(j) for j in joints]]).all(axis=1)
    assert ev.angle_err_deg is not None
    return ev.angle_err_deg[ok, ANGLES.index(angle)].astype(float)


@pytest.mark.parametrize("angle", ["knee_flexion_r", "elbow_flexion_l", "hip_flexion_l",
                                   "trunk_inclination"])
def test_table4_uses_the_frames_table2_scores(angle: str) -> None:
    trials = _trials()
    t4 = build_tables(trials)["table4"]
    assert list(t4.columns) == TABLE4_COLUMNS
    row = t4[(t4["source"] == "raw") & (t4["placement_deg"] == -80.0)
             & (t4["angle"] == angle)].iloc[0]
    e = np.concatenate([_kept(t.cameras[0], angle) for t in trials])
    assert np.abs(e).max() < 100  # the frames Table 2 drops (errors of ±1000) are not in
    assert row["n_frames"] == e.size == (3 * N - 2 if angle == "knee_flexion_r" else 3 * N - 1)
    assert row["mean_deg"] == pytest.approx(e.mean(), abs=1e-9)
    assert row["sd_deg"] == pytest.approx(e.std(), abs=1e-9)
    assert row["rmse_deg"] == pytest.approx(np.sqrt(np.mean(e ** 2)), abs=1e-9)
    assert row["mean_abs_deg"] == pytest.approx(np.abs(e).mean(), abs=1e-9)
    # Table 2's own count of the right knee agrees: the same frames
    t2 = build_tables(trials)["table2"]
    knee = t2[(t2["source"] == "raw") & (t2["placement_deg"] == -80.0)
              & (t2["joint"] == "knee_r")].iloc[0]
    assert knee["n_frames"] == 3 * N - 2


def test_table4_by_trial_and_by_task_pool_the_frames() -> None:
    trials = _trials()
    tables = build_tables(trials)
    by_trial = tables["table4_by_trial"]
    assert list(by_trial.columns) == ["trial", "task", *TABLE4_COLUMNS]
    assert len(by_trial) == 3 * 3 * len(ANGLES)  # trials x (2 cameras + 1 fusion) x angles
    by_task = table4_by_task(by_trial)
    assert list(by_task.columns) == ["task", *TABLE4_COLUMNS]
    for angle in ("knee_flexion_r", "trunk_inclination"):
        row = by_task[(by_task["task"] == "squat") & (by_task["source"] == "fusion")
                      & (by_task["angle"] == angle)].iloc[0]
        e = np.concatenate([_kept(t.fused[0], angle) for t in trials[:2]])
        assert row["n_frames"] == e.size
        assert row["mean_deg"] == pytest.approx(e.mean(), abs=1e-9)
        assert row["sd_deg"] == pytest.approx(e.std(), abs=1e-9)
        assert row["rmse_deg"] == pytest.approx(np.sqrt(np.mean(e ** 2)), abs=1e-9)
        assert row["mean_abs_deg"] == pytest.approx(np.abs(e).mean(), abs=1e-9)
    empty = table4_by_task(pd.DataFrame(columns=["trial", "task", *TABLE4_COLUMNS]))
    assert list(empty.columns) == ["task", *TABLE4_COLUMNS] and empty.empty


def test_no_angles_gives_an_empty_table4_with_its_columns() -> None:
    trials = _trials()
    for t in trials:
        for c in t.cameras:
            c.angle_err_deg = None
        for f in t.fused:
            f.angle_err_deg = None
    tables = build_tables(trials)
    assert tables["table4"].empty and list(tables["table4"].columns) == TABLE4_COLUMNS
    assert not tables["table2"].empty
