import numpy as np

from kinect_eval.segments import segment_lengths


def test_lengths_and_missing():
    names = ["hip_r", "knee_r", "ankle_r"]
    p = np.array([[[0, 0, 0], [0, -0.4, 0], [0, -0.4, 0.3]],
                  [[0, 0, 0], [np.nan] * 3, [0, 0, 0]]])
    out = segment_lengths(p, names)
    np.testing.assert_allclose(out["upper_leg_r"], [0.4, np.nan])
    np.testing.assert_allclose(out["lower_leg_r"], [0.3, np.nan])
    assert np.isnan(out["forearm_l"]).all() and len(out) == 14
