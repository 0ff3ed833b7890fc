import numpy as np
import pytest

from kinect_eval.reference.gaps import fill_gaps, gap_runs

RATE = 100.0


def _cubic(n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / RATE
    x = np.stack([t ** 3 - 2 * t, 0.5 * t ** 2 + 1, -t ** 3 + 0.1], axis=1)
    return t, np.stack([x, 2 * x], axis=1)  # (N, 2, 3)


def test_gap_runs():
    m = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1], dtype=bool)
    assert gap_runs(m) == [(0, 2), (4, 5), (6, 9)]
    assert gap_runs(np.zeros(4, bool)) == [] and gap_runs(np.zeros(0, bool)) == []


def test_short_gap_filled_exactly_long_and_edge_gaps_kept():
    t, p = _cubic()
    holed = p.copy()
    holed[40:50, 0] = np.nan    # 10 frames = 0.10 s: filled
    holed[100:111, 0] = np.nan  # 11 frames = 0.11 s: kept
    holed[0:3, 1] = np.nan      # touches the start: kept
    holed[295:, 1] = np.nan     # touches the end: kept
    holed[200, 1, 2] = np.nan   # one coordinate missing makes the sample missing: filled
    before = holed.copy()
    out, share = fill_gaps(holed, t, 0.1)
    np.testing.assert_array_equal(np.isnan(before), np.isnan(holed))  # input untouched
    np.testing.assert_allclose(out[40:50, 0], p[40:50, 0], atol=1e-9)  # cubic reproduced
    np.testing.assert_allclose(out[200, 1], p[200, 1], atol=1e-9)
    assert np.isnan(out[100:111, 0]).all()
    assert np.isnan(out[0:3, 1]).all() and np.isnan(out[295:, 1]).all()
    assert share == pytest.approx(11 / (300 * 2))
    ok = ~np.isnan(before).any(axis=2)
    np.testing.assert_array_equal(out[ok], before[ok])  # valid samples never changed


def test_off_and_shapes():
    t, p = _cubic(50)
    holed = p.copy()
    holed[10:12] = np.nan
    out, share = fill_gaps(holed, t, 0.0)
    assert share == 0.0 and np.isnan(out[10:12]).all()
    one, s1 = fill_gaps(holed[:, 0, 0], t, 0.1)  # (N,)
    np.testing.assert_allclose(one[10:12], p[10:12, 0, 0], atol=1e-9)
    assert s1 == pytest.approx(2 / 50)
    two, _ = fill_gaps(holed[:, 1, :], t, 0.1)  # (N, 3)
    np.testing.assert_allclose(two[10:12], p[10:12, 1, :], atol=1e-9)


def test_point_with_too_few_samples_is_left_alone():
    t = np.arange(6) / RATE
    p = np.full((6, 3), np.nan)
    p[2] = 1.0
    out, share = fill_gaps(p, t, 1.0)
    assert share == 0.0 and np.isnan(out[[0, 1, 3, 4, 5]]).all()


def test_bad_time_raises():
    with pytest.raises(ValueError):
        fill_gaps(np.zeros((4, 3)), np.array([0.0, 0.1, 0.1, 0.2]), 0.1)
    with pytest.raises(ValueError):
        fill_gaps(np.zeros((4, 3)), np.zeros(3), 0.1)
