"""The statistics of a validation study, over subjects.

Every statistic here takes one value per subject (the subject's mean over its frames), never
the pooled frames: the unit of a validation study is the participant.

* :func:`bootstrap_ci` — percentile bootstrap of the mean over subjects
  (:func:`scipy.stats.bootstrap`, seeded :class:`numpy.random.Generator`);
* :func:`paired_comparison` — paired differences (``a - b``) with their bootstrap CI, the
  Wilcoxon signed-rank test (:func:`scipy.stats.wilcoxon`, two-sided) and the paired t test
  (:func:`scipy.stats.ttest_rel`, two-sided), with the number of subjects;
* :func:`bland_altman` — bias (mean of ``a - b``), SD of the differences and the 95 % limits
  of agreement ``bias ± 1.96 SD`` (Bland & Altman 1986, *Lancet* i:307-310);
* :func:`icc` — intraclass correlations from the two-way ANOVA of an ``(n targets, k raters)``
  table (Shrout & Fleiss 1979, *Psychol. Bull.* 86:420-428): ICC(2,1) (two-way random,
  absolute agreement, single measurement: the one the cohort reports) and ICC(3,1) (two-way
  mixed, consistency). No well-kept library in this project's dependencies has them (pingouin
  would bring a dozen packages for two formulas); the formulas are checked against Shrout &
  Fleiss's Table 2 worked example in ``tests/test_cohort_stats.py``.

NaN subjects (a subject whose camera saw no valid frame) are left out, pairwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

__all__ = [
    "BlandAltman",
    "PairedComparison",
    "bland_altman",
    "bootstrap_ci",
    "icc",
    "paired_comparison",
    "rmse",
]


def bootstrap_ci(values: np.ndarray, rng: np.random.Generator, *, n_resamples: int = 2000,
                 confidence: float = 0.95) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of the mean of ``values`` (NaN dropped).

    Resamples subjects with replacement (:func:`scipy.stats.bootstrap`, ``method="percentile"``)
    with the seeded generator ``rng``. Fewer than 2 finite values, or all equal: ``(nan, nan)``
    for fewer than 2, ``(v, v)`` for equal values."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return (math.nan, math.nan)
    if np.all(v == v[0]):
        return (float(v[0]), float(v[0]))
    res = stats.bootstrap((v,), np.mean, n_resamples=n_resamples, confidence_level=confidence,
                          method="percentile", rng=rng, vectorized=True)
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def rmse(errors: np.ndarray) -> float:
    """Root mean square of ``errors`` (NaN ignored; NaN when none is finite)."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


@dataclass(frozen=True)
class PairedComparison:
    """``a - b`` over subjects: mean difference, its SD and CI, and two paired tests."""

    n_subjects: int
    mean_diff: float
    sd_diff: float
    ci_low: float
    ci_high: float
    wilcoxon_statistic: float
    wilcoxon_p: float
    t_statistic: float
    t_p: float


def paired_comparison(a: np.ndarray, b: np.ndarray, rng: np.random.Generator, *,
                      n_resamples: int = 2000, confidence: float = 0.95) -> PairedComparison:
    """Paired differences ``a - b`` (one pair per subject; pairs with a NaN dropped).

    Wilcoxon signed-rank (two-sided, scipy's default zero handling and exact/normal choice)
    and paired t (two-sided). With fewer than 2 pairs the tests are NaN; with all differences
    zero the Wilcoxon test is NaN (undefined)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    n = int(d.size)
    nan = math.nan
    if n == 0:
        return PairedComparison(0, nan, nan, nan, nan, nan, nan, nan, nan)
    sd = float(np.std(d, ddof=1)) if n > 1 else nan
    lo, hi = bootstrap_ci(d, rng, n_resamples=n_resamples, confidence=confidence)
    w_stat = w_p = t_stat = t_p = nan
    if n >= 2:
        if np.any(d != 0):
            w = stats.wilcoxon(d)
            w_stat, w_p = float(w.statistic), float(w.pvalue)
        if sd > 0:
            t = stats.ttest_rel(a[ok], b[ok])
            t_stat, t_p = float(t.statistic), float(t.pvalue)
    return PairedComparison(n, float(np.mean(d)), sd, lo, hi, w_stat, w_p, t_stat, t_p)


@dataclass(frozen=True)
class BlandAltman:
    """Agreement of ``a`` with ``b``: bias = mean(a - b), limits ``bias ± z SD``."""

    n_subjects: int
    bias: float
    sd: float
    loa_low: float
    loa_high: float


def bland_altman(a: np.ndarray, b: np.ndarray, *, z: float = 1.96) -> BlandAltman:
    """Bland–Altman bias and limits of agreement of ``a`` against ``b`` (pairs with a NaN
    dropped). ``z`` = 1.96 gives the 95 % limits; Bland & Altman 1986 rounded it to 2."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    n = int(d.size)
    if n < 2:
        bias = float(d[0]) if n else math.nan
        return BlandAltman(n, bias, math.nan, math.nan, math.nan)
    bias = float(np.mean(d))
    sd = float(np.std(d, ddof=1))
    return BlandAltman(n, bias, sd, bias - z * sd, bias + z * sd)


def icc(ratings: np.ndarray) -> dict[str, float]:
    """ICC(1,1), ICC(2,1) and ICC(3,1) of an ``(n targets, k raters)`` table (Shrout & Fleiss
    1979, Table 1's formulas from the two-way ANOVA mean squares). Rows with a NaN are
    dropped; fewer than 2 rows or 2 raters, or no variance at all: NaN."""
    x = np.asarray(ratings, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"ratings must be (targets, raters), got shape {x.shape}")
    x = x[np.all(np.isfinite(x), axis=1)]
    n, k = x.shape
    nan = {"icc1_1": math.nan, "icc2_1": math.nan, "icc3_1": math.nan}
    if n < 2 or k < 2:
        return nan
    grand = x.mean()
    ss_total = float(((x - grand) ** 2).sum())
    ss_rows = float(k * ((x.mean(axis=1) - grand) ** 2).sum())
    ss_cols = float(n * ((x.mean(axis=0) - grand) ** 2).sum())
    ss_err = ss_total - ss_rows - ss_cols
    bms = ss_rows / (n - 1)                       # between targets
    wms = (ss_total - ss_rows) / (n * (k - 1))    # within targets
    jms = ss_cols / (k - 1)                       # between judges (raters)
    ems = ss_err / ((n - 1) * (k - 1))            # residual
    if ss_total == 0:
        return nan

    def ratio(num: float, den: float) -> float:
        return num / den if den != 0 else math.nan

    return {
        "icc1_1": ratio(bms - wms, bms + (k - 1) * wms),
        "icc2_1": ratio(bms - ems, bms + (k - 1) * ems + k * (jms - ems) / n),
        "icc3_1": ratio(bms - ems, bms + (k - 1) * ems),
    }
