"""Accuracy of a skeleton against the reference: per-frame errors and their summaries.

Pure functions on arrays. Every skeleton (raw camera, fused, reference) goes through the same
functions: joint-position error is the Euclidean distance to the reference joint centre after
both skeletons are expressed in their own body frame (paper §2.4, ``frame="body"``) or directly
in a common frame (``frame="world"``); segment-length error is the absolute difference of the
segment lengths (:func:`kinect_eval.segments.segment_lengths`).

Summaries follow the paper's tables: a joint's cell is mean ± SD over all evaluated frames of
all trials; the ``total`` row is the mean over joints of the per-joint means and the mean over
joints of the per-joint SDs (this reproduces the paper's totals from its per-joint cells, e.g.
Kinect 3 at 0°: the mean of the 15 per-joint means is 121 mm, as published).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from kinect_eval.bodyframe import to_body_frame
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS
from kinect_eval.segments import segment_lengths


def select(positions_m: np.ndarray, names: Sequence[str], wanted: Sequence[str]) -> np.ndarray:
    """``(N, K, 3)`` columns ``wanted`` of a ``(N, J, 3)`` skeleton; NaN for absent names."""
    names = list(names)
    out = np.full((positions_m.shape[0], len(wanted), 3), np.nan)
    for k, w in enumerate(wanted):
        if w in names:
            out[:, k] = positions_m[:, names.index(w)]
    return out


def joint_errors_m(
    estimate_m: np.ndarray,
    estimate_names: Sequence[str],
    reference_m: np.ndarray,
    reference_names: Sequence[str],
    *,
    joints: Sequence[str] = RETAINED_JOINTS,
    frame: str = "body",
) -> np.ndarray:
    """``(N, K)`` Euclidean error (metres) of each joint in ``joints``, frame by frame.

    ``estimate_m`` and ``reference_m`` are ``(N, ., 3)`` on the same time samples. With
    ``frame="body"`` each is first expressed in its own body frame; with ``"world"`` they must
    already be in one frame. NaN where either side is missing.
    """
    if frame not in ("body", "world"):
        raise ValueError(f"frame must be 'body' or 'world', not {frame!r}")
    est = np.asarray(estimate_m, dtype=float)
    ref = np.asarray(reference_m, dtype=float)
    if est.shape[0] != ref.shape[0]:
        raise ValueError(f"estimate has {est.shape[0]} frames, reference {ref.shape[0]}")
    if frame == "body":
        est = to_body_frame(est, estimate_names)
        ref = to_body_frame(ref, reference_names)
    e = select(est, estimate_names, joints)
    r = select(ref, reference_names, joints)
    return np.sqrt(np.sum((e - r) ** 2, axis=2))


def segment_errors_m(
    estimate_m: np.ndarray,
    estimate_names: Sequence[str],
    reference_m: np.ndarray,
    reference_names: Sequence[str],
) -> tuple[np.ndarray, np.ndarray]:
    """Segment lengths of the estimate and their absolute errors against the reference.

    Returns ``(lengths_m, abs_errors_m)``, each ``(N, 14)`` in the order of
    :data:`kinect_eval.joints.SEGMENTS`. Frame-independent.
    """
    est = segment_lengths(estimate_m, estimate_names)
    ref = segment_lengths(reference_m, reference_names)
    lengths = np.stack([est[s] for s in SEGMENTS], axis=1)
    ref_l = np.stack([ref[s] for s in SEGMENTS], axis=1)
    return lengths, np.abs(lengths - ref_l)


def summarise_columns(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-column mean, SD (ddof=0) and count of the finite values of a ``(N, K)`` array."""
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    n = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(finite, v, 0.0).sum(axis=0)
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        dev = np.where(finite, v - mean, 0.0)
        sd = np.where(n > 0, np.sqrt((dev * dev).sum(axis=0) / np.maximum(n, 1)), np.nan)
    return mean, sd, n


def total_row(mean: np.ndarray, sd: np.ndarray) -> tuple[float, float]:
    """The ``total`` cell: mean of the per-joint means and of the per-joint SDs (NaN skipped)."""
    m = np.asarray(mean, dtype=float)
    s = np.asarray(sd, dtype=float)
    ok = np.isfinite(m) & np.isfinite(s)
    if not ok.any():
        return float("nan"), float("nan")
    return float(m[ok].mean()), float(s[ok].mean())


def improvement_pct(raw_total_mm: float, fused_total_mm: float) -> float:
    """The paper's improvement: ``(raw - fused) / raw * 100``."""
    return float((raw_total_mm - fused_total_mm) / raw_total_mm * 100.0)
