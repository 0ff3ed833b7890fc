import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.evaluation.evaluate import (
    improvement_pct,
    joint_errors_m,
    segment_errors_m,
    summarise_columns,
    total_row,
)
from kinect_eval.joints import RETAINED_JOINTS

NAMES = ["spine_base", *RETAINED_JOINTS]


def _skeleton(rng, n=10):
    return rng.normal(0.0, 0.3, (n, len(NAMES), 3))


def test_body_frame_error_ignores_rigid_motion(rng):
    ref = _skeleton(rng)
    r = Rotation.random(random_state=1).as_matrix()
    est = ref @ r.T + np.array([0.5, 1.0, -2.0])
    err = joint_errors_m(est, NAMES, ref, NAMES, frame="body")
    np.testing.assert_allclose(err, 0.0, atol=1e-12)
    world = joint_errors_m(est, NAMES, ref, NAMES, frame="world")
    assert np.nanmin(world) > 0.0


def test_world_error_is_distance(rng):
    ref = _skeleton(rng)
    est = ref.copy()
    est[:, NAMES.index("wrist_l"), 0] += 0.1
    err = joint_errors_m(est, NAMES, ref, NAMES, frame="world")
    k = RETAINED_JOINTS.index("wrist_l")
    np.testing.assert_allclose(err[:, k], 0.1)
    assert np.allclose(np.delete(err, k, axis=1), 0.0)


def test_missing_frame_gives_nan(rng):
    ref = _skeleton(rng)
    est = ref.copy()
    est[3, 0] = np.nan  # spine base lost in frame 3: no body frame there
    err = joint_errors_m(est, NAMES, ref, NAMES, frame="body")
    assert np.isnan(err[3]).all() and np.isfinite(np.delete(err, 3, axis=0)).all()


def test_skeleton_without_body_frame_joints_is_refused(rng):
    ref = _skeleton(rng)
    with pytest.raises(KeyError):
        joint_errors_m(ref[:, 1:], NAMES[1:], ref, NAMES, frame="body")


def test_segment_errors(rng):
    ref = _skeleton(rng)
    est = ref.copy()
    est[:, NAMES.index("elbow_r")] = ref[:, NAMES.index("shoulder_r")] + np.array([0, 0, 0.3])
    lengths, err = segment_errors_m(est, NAMES, ref, NAMES)
    assert lengths.shape == (10, 14)
    np.testing.assert_allclose(lengths[:, 1], 0.3)  # upper_arm_r
    assert np.allclose(err[:, 3:], 0.0)


def test_summaries():
    v = np.array([[1.0, np.nan], [3.0, 2.0]])
    mean, sd, n = summarise_columns(v)
    np.testing.assert_allclose(mean, [2.0, 2.0])
    np.testing.assert_allclose(sd, [1.0, 0.0])
    np.testing.assert_array_equal(n, [2, 1])
    assert total_row(np.array([100.0, 50.0, np.nan]), np.array([10.0, 20.0, 5.0])) == (75.0, 15.0)
    assert round(improvement_pct(124.0, 106.0), 1) == 14.5


def test_by_task_pools_trials_as_if_their_frames_were_one_sample() -> None:
    """Two trials of a task: the pooled cell equals mean and SD (ddof 0) of all their frames."""
    import pandas as pd

    from kinect_eval.evaluation.evaluate import by_task

    a = np.r_[np.full(50, 8.0), np.full(50, 12.0)]      # mean 10, SD 2
    b = np.r_[np.full(150, 16.0), np.full(150, 24.0)]   # mean 20, SD 4
    c = np.r_[np.full(10, 1.0), np.full(10, 3.0)]       # another task
    base = {"sensor_model": "kinect2", "source": "raw", "placement_deg": -80.0, "variant": "",
            "joint": "knee_l"}
    rows = [{**base, "trial": tr, "task": task, "mean_mm": x.mean(), "sd_mm": x.std(),
             "n_frames": x.size} for tr, task, x in (("t1", "squat", a), ("t2", "squat", b),
                                                     ("t3", "gait", c))]
    out = by_task(pd.DataFrame(rows), "joint")
    squat = out[out["task"] == "squat"].iloc[0]
    both = np.r_[a, b]
    assert squat["n_frames"] == 400
    np.testing.assert_allclose([squat["mean_mm"], squat["sd_mm"]], [both.mean(), both.std()],
                               rtol=1e-12)
    gait = out[out["task"] == "gait"].iloc[0]
    np.testing.assert_allclose([gait["mean_mm"], gait["sd_mm"]], [2.0, 1.0], rtol=1e-12)


@pytest.mark.parametrize(("raw_mm", "fused_mm", "stated_pct"), [
    # the paper's Table 2 totals (mm) and the eight improvements its text states (§3.2):
    (124.0, 106.0, 14.6), (149.0, 106.0, 28.9),   # Kinect 2, Fusion H vs -80 / +80
    (124.0, 114.0, 8.0), (149.0, 114.0, 23.4),    # Kinect 2, Fusion !H
    (107.0, 84.0, 21.4), (101.0, 84.0, 16.8),     # Kinect 3, Fusion !H
    (107.0, 99.0, 7.6), (101.0, 99.0, 2.2),       # Kinect 3, Fusion H
])
def test_improvement_is_the_paper_s_percentage(raw_mm: float, fused_mm: float,
                                               stated_pct: float) -> None:
    """The totals are published rounded to 1 mm, so the percentages agree to 0.25 points."""
    assert improvement_pct(raw_mm, fused_mm) == pytest.approx(stated_pct, abs=0.25)
