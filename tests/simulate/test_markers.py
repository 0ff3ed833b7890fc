"""Markers are placed by inverting the reference rules: the reference recovers the truth."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.recordings import MarkerRecording
from kinect_eval.reference.centres import reference_joint_centres
from kinect_eval.reference.markersets import load_marker_set
from kinect_eval.simulate.anthropometry import make_subject
from kinect_eval.simulate.markers import MarkerModel, simulate_markers
from kinect_eval.simulate.noise import stream
from kinect_eval.simulate.truth import TASKS, TRUTH_JOINTS, make_timing, pose_at

RATE = 30.0


def _reference_error(task: str, model: MarkerModel, seed: int = 5) -> np.ndarray:
    sub = make_subject(stream(seed, "subject"))
    tm = make_timing(task, stream(seed, "timing"), repetitions=2, repetition_s=2.5,
                     repetition_sd=0.1, amplitude_sd=0.1, rest_start_s=1.0, rest_end_s=1.0,
                     ramp_s=0.8 if task == "waving" else 0.0)
    t = np.arange(int(tm.duration_s * RATE)) / RATE
    pose = pose_at(sub, tm, t)
    ms = load_marker_set("plugin_gait_medial")
    keys = list(ms.labels)
    pos = simulate_markers(pose, sub, keys, model, RATE, stream(seed, "markers"))
    rec = MarkerRecording(labels=tuple(ms.labels[k] for k in keys), rate_hz=RATE, time_s=t,
                          positions_m=pos, valid=np.isfinite(pos).all(axis=2))
    ref = reference_joint_centres(rec, ms)
    truth = pose.joints_m[:, [TRUTH_JOINTS.index(j) for j in ref.names]]
    return np.linalg.norm(ref.positions_m - truth, axis=2)


@pytest.mark.parametrize("task", TASKS)
def test_noise_free_markers_give_back_the_truth_exactly(task: str) -> None:
    exact = MarkerModel(sta_sd_m=0.0, sta_slide_m_per_rad=0.0, white_sd_m=0.0,
                        gap_rate_per_min=0.0)
    e = _reference_error(task, exact)
    assert np.nanmax(e) < 1e-9


@pytest.mark.parametrize("task", TASKS)
def test_with_soft_tissue_artefact_the_reference_is_within_5_mm(task: str) -> None:
    e = _reference_error(task, MarkerModel()) * 1000.0
    assert np.all(np.nanmean(e, axis=0) < 3.0)
    assert np.all(np.nanpercentile(e, 95, axis=0) < 5.0)
    assert np.nanmax(e) < 10.0
    assert np.nanmean(e) > 0.3          # the artefact is there


def test_gaps_are_short_and_occasional() -> None:
    sub = make_subject(stream(0, "subject"))
    tm = make_timing("tilt", stream(0, "timing"), repetitions=10, repetition_s=3.6,
                     repetition_sd=0.1, amplitude_sd=0.1, rest_start_s=2.0, rest_end_s=2.0)
    t = np.arange(int(tm.duration_s * RATE)) / RATE
    pose = pose_at(sub, tm, t)
    keys = list(load_marker_set("plugin_gait_medial").labels)
    model = MarkerModel(gap_rate_per_min=0.5, gap_frames=(2, 8))
    pos = simulate_markers(pose, sub, keys, model, RATE, stream(0, "markers"))
    assert len(keys) == 45
    gone = ~np.isfinite(pos).all(axis=2)
    assert 0 < gone.mean() < 0.02
    for j in range(len(keys)):
        runs = np.diff(np.concatenate([[0], gone[:, j].astype(int), [0]]))
        lengths = np.flatnonzero(runs == -1) - np.flatnonzero(runs == 1)
        assert np.all(lengths <= 2 * 8)      # two gaps may touch
