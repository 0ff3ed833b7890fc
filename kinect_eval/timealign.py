"""Time alignment: one clock for mocap and cameras.

Mocap and depth cameras run at different rates and on different clocks. This module

* resamples a reference (mocap joint centres) onto a camera's time stamps
  (:func:`resample`), never inventing data outside the recorded span or across gaps;
* matches frames of two cameras within a tolerance Δmax (:func:`match_frames`);
* estimates the clock offset between two recordings by cross-correlating a motion signal that
  does not depend on the frame or axis convention (:func:`motion_signal`,
  :func:`estimate_offset`, :func:`estimate_offset_between`).

Offset convention (the session manifest's ``time_offsets_s``): the offset is **camera clock
minus mocap clock**; a camera sample stamped ``t_cam`` happened at mocap time
``t_cam - offset_s``. Between two cameras, "mocap" reads "the first (reference) recording".
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from kinect_eval.errors import CalibrationError
from kinect_eval.recordings import JointCentres, SkeletonRecording

#: Joints whose speeds make the default motion signal: the pelvis and both wrists.
MOTION_JOINTS: tuple[str, ...] = ("spine_base", "wrist_l", "wrist_r")


# --------------------------------------------------------------------------- resampling
def _check_increasing(time_s: np.ndarray, what: str) -> None:
    if time_s.ndim != 1:
        raise ValueError(f"{what}: time must be 1-D, got shape {time_s.shape}")
    if time_s.size > 1 and not np.all(np.diff(time_s) > 0):
        raise CalibrationError(f"{what}: time stamps are not strictly increasing")
    if not np.all(np.isfinite(time_s)):
        raise CalibrationError(f"{what}: time stamps contain NaN or infinity")


def interpolate(time_s: np.ndarray, values: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` ``(N, ...)`` sampled at ``time_s`` ``(N,)`` onto
    ``query_s`` ``(M,)``; returns ``(M, ...)``.

    NaN outside ``[time_s[0], time_s[-1]]`` and wherever one of the two bracketing samples is
    NaN (a query falling exactly on a sample takes that sample alone). Never extrapolates.
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(values, dtype=float)
    q = np.asarray(query_s, dtype=float)
    _check_increasing(t, "interpolate")
    out_shape = (q.shape[0],) + v.shape[1:]
    if t.size == 0 or q.size == 0:
        return np.full(out_shape, np.nan)
    if t.size == 1:
        out = np.full(out_shape, np.nan)
        out[q == t[0]] = v[0]
        return out
    i0 = np.searchsorted(t, q, side="right") - 1
    i0 = np.clip(i0, 0, t.size - 2)
    i1 = i0 + 1
    with np.errstate(invalid="ignore"):
        frac = (q - t[i0]) / (t[i1] - t[i0])
    inside = (q >= t[0]) & (q <= t[-1]) & np.isfinite(q)
    shape = (-1,) + (1,) * (v.ndim - 1)
    f = frac.reshape(shape)
    v0, v1 = v[i0], v[i1]
    with np.errstate(invalid="ignore"):
        lerp = (1.0 - f) * v0 + f * v1
    out = np.where(f == 0.0, v0, np.where(f == 1.0, v1, lerp))
    out[~inside] = np.nan
    return out


def resample(centres: JointCentres, time_s: np.ndarray) -> JointCentres:
    """The reference ``centres`` linearly interpolated onto ``time_s`` ``(M,)`` (seconds, on the
    reference's clock: pass ``camera_time_s - offset_s`` for camera stamps).

    A joint is NaN (all three coordinates) outside the recorded span and wherever either
    neighbouring sample is NaN: gaps are never bridged. Returns a new :class:`JointCentres`
    with the same names, frame and source.
    """
    q = np.asarray(time_s, dtype=float)
    p = np.asarray(centres.positions_m, dtype=float)
    out = interpolate(np.asarray(centres.time_s, dtype=float), p, q)
    # A joint is missing as a whole: if any coordinate is NaN, all are.
    bad = ~np.isfinite(out).all(axis=-1)
    out[bad] = np.nan
    return replace(centres, time_s=q.copy(), positions_m=out)


# --------------------------------------------------------------------------- frame matching
def match_frames(
    times_a: np.ndarray, times_b: np.ndarray, max_dt_s: float, *, one_to_one: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest frame of ``times_b`` ``(M,)`` for every frame of ``times_a`` ``(N,)``.

    Returns ``idx_b`` ``(N,)`` int (``-1`` when no frame of B lies within ``max_dt_s``) and
    ``dt_s`` ``(N,)`` = ``times_b[idx_b] - times_a`` (NaN where unmatched). Both time arrays
    must be strictly increasing and on the same clock (shift B by its offset first). With
    ``one_to_one`` a frame of B is given only to the closest frame of A that chose it.
    """
    ta = np.asarray(times_a, dtype=float)
    tb = np.asarray(times_b, dtype=float)
    _check_increasing(ta, "match_frames (A)")
    _check_increasing(tb, "match_frames (B)")
    if not max_dt_s >= 0:
        raise ValueError(f"max_dt_s must be >= 0, got {max_dt_s}")
    n = ta.size
    idx = np.full(n, -1, dtype=np.int64)
    dt = np.full(n, np.nan)
    if n == 0 or tb.size == 0:
        return idx, dt
    hi = np.clip(np.searchsorted(tb, ta), 0, tb.size - 1)
    lo = np.clip(hi - 1, 0, tb.size - 1)
    use_lo = np.abs(tb[lo] - ta) <= np.abs(tb[hi] - ta)
    cand = np.where(use_lo, lo, hi)
    d = tb[cand] - ta
    ok = np.abs(d) <= max_dt_s
    idx[ok] = cand[ok]
    dt[ok] = d[ok]
    if one_to_one and np.any(ok):
        order = np.argsort(np.abs(np.where(ok, d, np.inf)), kind="stable")
        taken: set[int] = set()
        for i in order:
            j = int(idx[i])
            if j < 0:
                continue
            if j in taken:
                idx[i] = -1
                dt[i] = np.nan
            else:
                taken.add(j)
    return idx, dt


# --------------------------------------------------------------------------- motion signal
def motion_signal(
    positions_m: np.ndarray,
    names: Sequence[str],
    time_s: np.ndarray,
    *,
    joints: Sequence[str] = MOTION_JOINTS,
    smooth_s: float = 0.1,
) -> np.ndarray:
    """A frame-invariant motion signal ``(N,)`` in m/s: the sum of the speed magnitudes of
    ``joints`` (default pelvis and both wrists).

    Speeds are norms of velocity vectors, so the signal is the same whatever the camera's
    position, orientation or axis convention (Kinect 2 X-left/Y-up and Azure X-right/Y-down,
    mocap Z-up): a camera and the mocap, or two cameras, can be cross-correlated directly.
    Velocities are central differences over a span of about ``smooth_s`` seconds (at least one
    frame each side), which low-passes the sensor noise that differentiation amplifies. A frame
    is NaN when any of the joints is NaN there or at the ends of its span. Each joint's speed is
    then passed through a running median over the same span, so that a joint jumping away for a
    frame (a tracking glitch) does not dominate the signal.

    ``positions_m`` is ``(N, J, 3)`` metres, ``names`` the ``J`` canonical names, ``time_s``
    ``(N,)`` seconds. Joints of ``joints`` absent from ``names`` are skipped; none present is a
    :class:`CalibrationError`.
    """
    p = np.asarray(positions_m, dtype=float)
    t = np.asarray(time_s, dtype=float)
    _check_increasing(t, "motion_signal")
    names = list(names)
    use = [names.index(j) for j in joints if j in names]
    if not use:
        raise CalibrationError(
            f"motion signal needs at least one of the joints {list(joints)}; have {names}"
        )
    n = t.size
    out = np.full(n, np.nan)
    if n < 3:
        return out
    period = float(np.median(np.diff(t)))
    k = max(1, int(round(0.5 * smooth_s / period)))
    if 2 * k >= n:
        k = max(1, (n - 1) // 2)
    sub = p[:, use, :]
    dp = sub[2 * k :] - sub[: n - 2 * k]
    dtt = (t[2 * k :] - t[: n - 2 * k])[:, None]
    speed = np.linalg.norm(dp, axis=2) / dtt  # (n-2k, len(use)); NaN propagates
    speed = _running_median(speed, 2 * k + 1)
    out[k : n - k] = speed.sum(axis=1)
    return out


def _running_median(x: np.ndarray, width: int) -> np.ndarray:
    """Running median along axis 0 over ``width`` samples (odd), ignoring NaN neighbours; a
    sample that is NaN stays NaN. Removes isolated spikes (a joint jumping for a frame)."""
    if width < 3 or x.shape[0] < width:
        return x
    h = width // 2
    pad = np.pad(x, ((h, h),) + ((0, 0),) * (x.ndim - 1), constant_values=np.nan)
    win = np.lib.stride_tricks.sliding_window_view(pad, width, axis=0)
    with warnings.catch_warnings():  # all-NaN windows: NaN, silently
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(win, axis=-1)
    med[~np.isfinite(x)] = np.nan
    return med


# --------------------------------------------------------------------------- offset
@dataclass(frozen=True)
class OffsetEstimate:
    """A clock offset from cross-correlation.

    ``offset_s``: camera clock minus reference clock (a camera sample stamped ``t`` happened at
    reference time ``t - offset_s``). ``quality``: the peak normalised (Pearson) correlation,
    -1..1. ``trustworthy``: False when the signal is too poor to rely on; ``reason`` says why
    (empty when trustworthy). ``second_peak``: the highest other local maximum of the
    correlation, ``grid_step_s``: the resolution of the common grid before sub-frame
    refinement.
    """

    offset_s: float
    quality: float
    trustworthy: bool
    reason: str = ""
    second_peak: float = float("nan")
    grid_step_s: float = float("nan")
    motion_energy: float = float("nan")


def _masked_corr(a: np.ndarray, b: np.ndarray, lags: np.ndarray, min_overlap: int) -> np.ndarray:
    """Pearson correlation of ``a[i]`` with ``b[i + lag]`` over the valid overlap, per lag."""
    n_a, n_b = a.size, b.size
    out = np.full(lags.size, np.nan)
    va, vb = np.isfinite(a), np.isfinite(b)
    for k, lag in enumerate(lags):
        i0 = max(0, -lag)
        i1 = min(n_a, n_b - lag)
        if i1 - i0 < min_overlap:
            continue
        x = a[i0:i1]
        y = b[i0 + lag : i1 + lag]
        m = va[i0:i1] & vb[i0 + lag : i1 + lag]
        if m.sum() < min_overlap:
            continue
        x = x[m] - x[m].mean()
        y = y[m] - y[m].mean()
        den = np.sqrt(np.dot(x, x) * np.dot(y, y))
        if den > 0:
            out[k] = float(np.dot(x, y) / den)
    return out


def estimate_offset(
    ref_time_s: np.ndarray,
    ref_signal: np.ndarray,
    cam_time_s: np.ndarray,
    cam_signal: np.ndarray,
    *,
    max_lag_s: float = 2.0,
    grid_step_s: float | None = None,
    min_motion: float = 0.05,
    min_quality: float = 0.5,
    min_peak_margin: float = 0.05,
    min_overlap_s: float = 2.0,
) -> OffsetEstimate:
    """Clock offset of a camera against a reference by cross-correlating motion signals.

    Both signals (``(N,)`` and ``(M,)``, e.g. from :func:`motion_signal`, NaN allowed) are
    interpolated onto a common uniform grid (step ``grid_step_s``, default the finer of the two
    median frame periods); the normalised correlation is computed for every lag within
    ``±max_lag_s`` over the valid overlap, and the best lag is refined to a fraction of a step
    by a parabola through the peak and its neighbours.

    Returns an :class:`OffsetEstimate` (camera clock minus reference clock). It is marked not
    trustworthy, with a reason, when: either signal's motion energy (standard deviation, in the
    signal's units, m/s for :func:`motion_signal`) is below ``min_motion`` (a static trial); the
    peak correlation is below ``min_quality``; another local maximum comes within
    ``min_peak_margin`` of the peak (ambiguous, e.g. a periodic task with a period shorter than
    the search range); the peak sits at the edge of the search range; or the overlap is
    shorter than ``min_overlap_s``.
    """
    tr = np.asarray(ref_time_s, dtype=float)
    sr = np.asarray(ref_signal, dtype=float)
    tc = np.asarray(cam_time_s, dtype=float)
    sc = np.asarray(cam_signal, dtype=float)
    _check_increasing(tr, "estimate_offset (reference)")
    _check_increasing(tc, "estimate_offset (camera)")
    if tr.size < 3 or tc.size < 3:
        raise CalibrationError("estimate_offset: each signal needs at least 3 samples")
    if sr.shape != tr.shape or sc.shape != tc.shape:
        raise ValueError("estimate_offset: each signal must have the shape of its time array")
    step = grid_step_s
    if step is None:
        step = float(min(np.median(np.diff(tr)), np.median(np.diff(tc))))
    if not step > 0:
        raise ValueError(f"grid step must be > 0, got {step}")

    def grid(t: np.ndarray, s: np.ndarray) -> np.ndarray:
        g = np.arange(t[0], t[-1] + 0.5 * step, step)
        return interpolate(t, s, g)

    gr = grid(tr, sr)
    gc = grid(tc, sc)
    # gr[i] is at tr[0] + i*step, gc[j] at tc[0] + j*step. cam(t) = ref(t - offset), so
    # gc[j] matches gr[i] with tc[0] + j*step - offset = tr[0] + i*step:
    # j = i + L with L*step = offset - (tc[0] - tr[0]).
    base = float(tc[0] - tr[0])
    max_lag = int(np.ceil(max_lag_s / step))
    centre = int(round(-base / step))  # lag L for an offset of 0
    lags = np.arange(centre - max_lag, centre + max_lag + 1)
    min_overlap = max(3, int(round(min_overlap_s / step)))
    corr = _masked_corr(gr, gc, lags, min_overlap)

    energy = float(min(np.nanstd(sr), np.nanstd(sc))) if (
        np.isfinite(sr).sum() > 1 and np.isfinite(sc).sum() > 1
    ) else float("nan")
    if not np.any(np.isfinite(corr)):
        return OffsetEstimate(
            float("nan"), float("nan"), False,
            "the two signals do not overlap long enough within the search range",
            grid_step_s=step, motion_energy=energy,
        )
    c = np.where(np.isfinite(corr), corr, -np.inf)
    k = int(np.argmax(c))
    peak = float(c[k])
    frac = 0.0
    if 0 < k < c.size - 1 and np.isfinite(c[k - 1]) and np.isfinite(c[k + 1]):
        den = c[k - 1] - 2.0 * c[k] + c[k + 1]
        if den < 0:
            frac = float(np.clip(0.5 * (c[k - 1] - c[k + 1]) / den, -0.5, 0.5))
    offset = base + (lags[k] + frac) * step
    # Second peak: highest local maximum outside the main lobe.
    lobe = _lobe(c, k)
    others = [
        float(c[i]) for i in range(1, c.size - 1)
        if not (lobe[0] <= i <= lobe[1]) and c[i] >= c[i - 1] and c[i] >= c[i + 1]
        and np.isfinite(c[i])
    ]
    second = max(others) if others else float("nan")

    reasons = []
    if not np.isfinite(energy) or energy < min_motion:
        reasons.append(
            f"too little motion (signal std {energy:.3g} < {min_motion:g}): a static trial?"
        )
    if peak < min_quality:
        reasons.append(f"weak correlation peak ({peak:.2f} < {min_quality:g})")
    if np.isfinite(second) and peak - second < min_peak_margin:
        reasons.append(
            f"ambiguous peak: another lag correlates almost as well ({second:.2f} vs {peak:.2f})"
        )
    if k == 0 or k == c.size - 1 or not np.isfinite(corr[max(k - 1, 0)]) or not np.isfinite(
        corr[min(k + 1, c.size - 1)]
    ):
        reasons.append(f"peak at the edge of the search range (±{max_lag_s:g} s)")
    return OffsetEstimate(
        offset_s=float(offset),
        quality=peak,
        trustworthy=not reasons,
        reason="; ".join(reasons),
        second_peak=second,
        grid_step_s=step,
        motion_energy=energy,
    )


def _lobe(c: np.ndarray, k: int) -> tuple[int, int]:
    """Index range of the main lobe around ``k``: down to the first local minimum each side."""
    lo = k
    while lo > 0 and np.isfinite(c[lo - 1]) and c[lo - 1] <= c[lo]:
        lo -= 1
    hi = k
    while hi < c.size - 1 and np.isfinite(c[hi + 1]) and c[hi + 1] <= c[hi]:
        hi += 1
    return lo, hi


def estimate_offset_between(
    reference: JointCentres | SkeletonRecording,
    rec: SkeletonRecording,
    *,
    joints: Sequence[str] = MOTION_JOINTS,
    smooth_s: float = 0.1,
    **kw: float,
) -> OffsetEstimate:
    """Offset of camera ``rec`` against ``reference`` (mocap joint centres, or another camera
    taken as the reference clock) from their :func:`motion_signal`; ``kw`` go to
    :func:`estimate_offset`. Offset = ``rec`` clock minus ``reference`` clock.
    """
    if isinstance(reference, SkeletonRecording):
        ref_has = [j for j in joints if reference.layout.canonical_index(j) is not None]
    else:
        ref_has = [j for j in joints if j in reference.names]
    names = [j for j in ref_has if rec.layout.canonical_index(j) is not None]
    if not names:
        raise CalibrationError(
            f"no joint of {list(joints)} is present in both recordings: no motion signal"
        )
    if isinstance(reference, SkeletonRecording):
        ref_pos = reference.canonical(names)
    else:
        ref_pos = reference.select(names)
    sig_r = motion_signal(ref_pos, names, reference.time_s, joints=names, smooth_s=smooth_s)
    sig_c = motion_signal(rec.canonical(names), names, rec.time_s, joints=names,
                          smooth_s=smooth_s)
    return estimate_offset(reference.time_s, sig_r, rec.time_s, sig_c, **kw)
