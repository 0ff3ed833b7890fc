"""Filling short gaps in marker (or joint) trajectories with a cubic spline.

NaN propagation is the default everywhere in kinect-eval: a missing sample stays missing.
Filling is an explicit, opt-in step for short gaps only (default at most 0.1 s), and its
caller reports the share of samples it invented (see :func:`fill_gaps`).

A *point* is one trajectory: for an ``(N, M, 3)`` array each of the ``M`` markers is a point
and a sample is missing when any of its three coordinates is NaN. A *gap* is a run of
consecutive missing samples with a valid sample on both sides; a run that touches the first or
the last frame is never filled (that would be extrapolation). A gap of ``k`` missing frames
lasts ``k * dt`` seconds, ``dt`` being the median frame interval; it is filled when
``k * dt <= max_gap_s``.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

__all__ = ["DEFAULT_MAX_GAP_S", "fill_gaps", "gap_runs"]

#: Default longest gap that may be filled, seconds.
DEFAULT_MAX_GAP_S = 0.1


def gap_runs(missing: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive True in a ``(N,)`` bool array as ``(start, stop)`` (stop exclusive)."""
    m = np.asarray(missing, dtype=bool)
    if m.size == 0:
        return []
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def fill_gaps(
    positions: np.ndarray,
    time_s: np.ndarray,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> tuple[np.ndarray, float]:
    """Fill interior gaps no longer than ``max_gap_s`` by a cubic spline through valid samples.

    Parameters
    ----------
    positions : ``(N,)``, ``(N, C)`` or ``(N, M, C)`` float array, time first (for markers
        ``(N, M, 3)`` metres). A sample of a point is missing when any of its ``C`` values
        is NaN (for ``(N,)`` the value itself).
    time_s : ``(N,)`` strictly increasing sample times, seconds.
    max_gap_s : longest gap filled, seconds; ``0`` fills nothing.

    Returns
    -------
    ``(filled, share)``: a new array of the same shape (the input is not modified) and the
    share in ``[0, 1]`` of all point-samples (``N * M``) that were filled.

    The spline is scipy's not-a-knot :class:`~scipy.interpolate.CubicSpline` interpolating
    every valid sample of the point (all ``C`` coordinates at once); with only two valid
    samples it is a straight line, with fewer than two nothing is filled.
    """
    p = np.array(positions, dtype=float, copy=True)
    t = np.asarray(time_s, dtype=float)
    if p.ndim == 0 or p.shape[0] != t.shape[0]:
        raise ValueError(f"positions has {p.shape[:1]} frames, time_s {t.shape}")
    n = p.shape[0]
    orig_shape = p.shape
    if p.ndim == 1:
        flat = p.reshape(n, 1, 1)
    elif p.ndim == 2:
        flat = p.reshape(n, 1, p.shape[1])
    else:
        flat = p.reshape(n, -1, p.shape[-1])
    n_points = flat.shape[1]
    if n < 3 or n_points == 0 or not (max_gap_s > 0):
        return p, 0.0
    dts = np.diff(t)
    if not np.all(dts > 0):
        raise ValueError("time_s must be strictly increasing to fill gaps")
    dt = float(np.median(dts))
    max_k = int(np.floor(max_gap_s / dt * (1.0 + 1e-9) + 1e-9))
    if max_k < 1:
        return p, 0.0
    filled_count = 0
    missing_all = ~np.isfinite(flat).all(axis=2)
    for k in range(n_points):
        missing = missing_all[:, k]
        if not missing.any():
            continue
        valid_idx = np.flatnonzero(~missing)
        if valid_idx.size < 2:
            continue
        to_fill = [
            (a, b) for a, b in gap_runs(missing) if a > 0 and b < n and (b - a) <= max_k
        ]
        if not to_fill:
            continue
        spline = CubicSpline(t[valid_idx], flat[valid_idx, k, :], axis=0)
        for a, b in to_fill:
            flat[a:b, k, :] = spline(t[a:b])
            filled_count += b - a
    return flat.reshape(orig_shape), filled_count / float(n * n_points)
