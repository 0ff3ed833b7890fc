"""Cohort statistics against published worked examples (numbers typed from the sources, not
computed with the code under test)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinect_eval.evaluation.cohort_stats import (
    bland_altman,
    bootstrap_ci,
    icc,
    paired_comparison,
    rmse,
)

# Shrout P.E., Fleiss J.L. (1979) Intraclass correlations: uses in assessing rater reliability.
# Psychol. Bull. 86(2):420-428, Table 2: 6 targets rated by 4 judges; Table 4 gives
# ICC(1,1) = .17, ICC(2,1) = .29, ICC(3,1) = .71.
SHROUT_FLEISS = np.array([[9, 2, 5, 8], [6, 1, 3, 2], [8, 4, 6, 8], [7, 1, 2, 6],
                          [10, 5, 6, 9], [6, 2, 4, 7]], dtype=float)

# Bland J.M., Altman D.G. (1986) Statistical methods for assessing agreement between two
# methods of clinical measurement. Lancet i:307-310, Table 1 (first measurement of each
# meter, l/min): Wright minus mini Wright, mean -2.1, SD 38.8, limits of agreement (mean ± 2 SD)
# -79.7 to 75.5.
WRIGHT = np.array([494, 395, 516, 434, 476, 557, 413, 442, 650, 433, 417, 656, 267, 478, 178,
                   423, 427], dtype=float)
MINI = np.array([512, 430, 520, 428, 500, 600, 364, 380, 658, 445, 432, 626, 260, 477, 259, 350,
                 451], dtype=float)

# Darwin's Zea mays, as in Fisher R.A. (1935) The Design of Experiments §17 (paired t = 2.148
# on 14 degrees of freedom) and scipy.stats.wilcoxon's documentation example (differences in
# eighths of an inch, cross- minus self-fertilised: W = 24, two-sided exact p = 0.04126).
DARWIN_D = np.array([6, 8, 14, 16, 23, 24, 28, 29, 41, -48, 49, 56, 60, -67, 75], dtype=float)


def test_icc_matches_shrout_fleiss_table_4():
    r = icc(SHROUT_FLEISS)
    assert round(r["icc1_1"], 2) == 0.17
    assert round(r["icc2_1"], 2) == 0.29
    assert round(r["icc3_1"], 2) == 0.71


def test_icc_perfect_agreement_and_offset():
    x = np.arange(1.0, 11.0)
    same = icc(np.column_stack([x, x]))
    assert same["icc2_1"] == pytest.approx(1.0) and same["icc3_1"] == pytest.approx(1.0)
    # a constant offset keeps consistency (3,1) at 1 but lowers absolute agreement (2,1)
    shifted = icc(np.column_stack([x, x + 3.0]))
    assert shifted["icc3_1"] == pytest.approx(1.0)
    assert shifted["icc2_1"] < 0.8
    # a row with a NaN is dropped, not propagated
    with_nan = icc(np.vstack([SHROUT_FLEISS, [np.nan, 1, 1, 1]]))
    assert round(with_nan["icc2_1"], 2) == 0.29


def test_bland_altman_matches_the_1986_lancet_example():
    ba = bland_altman(WRIGHT, MINI, z=2.0)  # the paper rounds 1.96 to 2
    assert ba.n_subjects == 17
    assert round(ba.bias, 1) == -2.1
    assert round(ba.sd, 1) == 38.8
    # the paper's limits are -2.1 ∓ 2 x 38.8 from the rounded mean and SD
    assert ba.loa_low == pytest.approx(-79.7, abs=0.1)
    assert ba.loa_high == pytest.approx(75.5, abs=0.1)
    ba95 = bland_altman(WRIGHT, MINI)
    assert ba95.loa_high - ba95.bias == pytest.approx(1.96 * ba95.sd)
    # the sign is a - b: swapping the methods flips the bias
    assert bland_altman(MINI, WRIGHT, z=2.0).bias == pytest.approx(-ba.bias)


def test_paired_comparison_matches_darwin_fisher_and_scipy_docs():
    rng = np.random.default_rng(0)
    b = np.full(DARWIN_D.size, 100.0)
    pc = paired_comparison(b + DARWIN_D, b, rng)
    assert pc.n_subjects == 15
    assert pc.mean_diff == pytest.approx(DARWIN_D.mean())
    assert pc.wilcoxon_statistic == 24.0
    assert pc.wilcoxon_p == pytest.approx(0.04126, abs=5e-5)
    assert round(pc.t_statistic, 3) == 2.148
    assert pc.t_p == pytest.approx(0.0497, abs=1e-4)
    assert pc.ci_low < pc.mean_diff < pc.ci_high


def test_paired_comparison_drops_pairs_with_nan_and_keeps_the_sign():
    a = np.array([1.0, 2.0, np.nan, 4.0, 5.0])
    b = np.array([2.0, 3.5, 1.0, np.nan, 6.0])
    pc = paired_comparison(a, b, np.random.default_rng(1))
    assert pc.n_subjects == 3
    assert pc.mean_diff == pytest.approx(np.mean([-1.0, -1.5, -1.0]))
    none = paired_comparison(np.array([np.nan]), np.array([1.0]), np.random.default_rng(1))
    assert none.n_subjects == 0 and math.isnan(none.wilcoxon_p)


def test_bootstrap_ci_is_seeded_and_close_to_the_normal_interval():
    data = np.random.default_rng(7).normal(50.0, 10.0, 400)
    ci1 = bootstrap_ci(data, np.random.default_rng(3))
    ci2 = bootstrap_ci(data, np.random.default_rng(3))
    ci3 = bootstrap_ci(data, np.random.default_rng(4))
    assert ci1 == ci2 and ci1 != ci3
    half = 1.96 * data.std(ddof=1) / math.sqrt(data.size)
    assert ci1[0] < data.mean() < ci1[1]
    assert (ci1[1] - ci1[0]) / 2 == pytest.approx(half, rel=0.15)
    assert all(math.isnan(v) for v in bootstrap_ci(np.array([1.0]), np.random.default_rng(0)))


def test_rmse():
    assert rmse(np.array([3.0, -4.0, np.nan])) == pytest.approx(math.sqrt(12.5))
    assert math.isnan(rmse(np.array([np.nan])))
