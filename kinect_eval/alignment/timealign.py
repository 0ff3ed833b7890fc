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
from typing import Any

import numpy as np

from kinect_eval.errors import CalibrationError
from kinect_eval.recordings import JointCentres, SkeletonRecording

__all__ = ["ANGLE_CHANNELS", "AlignmentPair", "FEATURE_CHANNELS", "FEATURE_JOINTS",
    "MOTION_JOINTS", "OffsetEstimate", "SHORT_EPISODE_S", "TRUST_MAX_CI_HALFWIDTH_S",
    "TRUST_MIN_MOTION", "TRUST_MIN_PEAK_MARGIN", "TRUST_MIN_QUALITY", "alignment_pair",
    "estimate_joint_offset", "estimate_offset", "estimate_offset_between", "interpolate",
    "match_frames", "motion_features", "motion_signal", "resample"]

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


# --------------------------------------------------------------------------- features
#: A camera recording spanning less than this (s) is a short episode: its motion features
#: add :data:`ANGLE_CHANNELS` (:func:`alignment_pair`).
SHORT_EPISODE_S = 6.0

#: Joints the motion features are built from (those present in both recordings are used).
FEATURE_JOINTS: tuple[str, ...] = ("spine_base", "head", "wrist_l", "wrist_r", "ankle_l",
                                   "ankle_r", "neck", "shoulder_l", "shoulder_r", "elbow_l",
                                   "elbow_r", "hip_l", "hip_r", "knee_l", "knee_r")

_KNEES = ("hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
_ELBOWS = ("shoulder_l", "elbow_l", "wrist_l", "shoulder_r", "elbow_r", "wrist_r")
_HIPS = ("spine_base", "neck", "hip_l", "knee_l", "spine_base", "neck", "hip_r", "knee_r")

#: The channels of :func:`motion_features`: name, kind, joints. Every channel is invariant to
#: the sensor's position, orientation and axis convention (speeds, distances and angles), does
#: not depend on a calibration, and is symmetric in left and right (a Kinect 2 that swaps the
#: sides of the body gives the same channel).
FEATURE_CHANNELS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("speed:spine_base", "speed", ("spine_base",)),
    ("speed:head", "speed", ("head",)),
    ("speed:wrists", "speed", ("wrist_l", "wrist_r")),
    ("speed:ankles", "speed", ("ankle_l", "ankle_r")),
    ("dist:wrist_l-wrist_r", "dist", ("wrist_l", "wrist_r")),
    ("dist:ankle_l-ankle_r", "dist", ("ankle_l", "ankle_r")),
    ("dist:wrists-spine_base", "dist2", ("spine_base", "wrist_l", "wrist_r")),
    ("dist:head-ankles", "mid", ("head", "ankle_l", "ankle_r")),
    ("asym:head-ankles", "asym", ("head", "ankle_l", "ankle_r")),
)

#: Channels added on a short episode (:data:`SHORT_EPISODE_S`): the joint angles (knee and
#: elbow flexion, hip flexion against the trunk, left plus right; radians) and their angular
#: speeds (rad/s). They carry one squat, one step or one arm raise as one swing, not the two
#: humps of a speed, and do not depend on where each skeleton puts its joint centres along a
#: segment, so an episode with a single repetition has one clear best lag. On the protocol's
#: long trials they move the estimates by 2.6 ms (median) without making them better
#: (docs/calibration.md), so longer recordings keep :data:`FEATURE_CHANNELS` alone.
ANGLE_CHANNELS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("angle:knees", "angle", _KNEES),
    ("angle:elbows", "angle", _ELBOWS),
    ("angle:hips", "vangle", _HIPS),
    ("angspeed:knees", "angspeed", _KNEES),
    ("angspeed:elbows", "angspeed", _ELBOWS),
    ("angspeed:hips", "vangspeed", _HIPS),
)


def _span_frames(t: np.ndarray, smooth_s: float) -> int:
    n = t.size
    period = float(np.median(np.diff(t)))
    k = max(1, int(round(0.5 * smooth_s / period)))
    if 2 * k >= n:
        k = max(1, (n - 1) // 2)
    return k


def _speeds(p: np.ndarray, t: np.ndarray, k: int) -> np.ndarray:
    """Central-difference speeds ``(N, J)`` over ``k`` frames each side (NaN at the ends)."""
    n = t.size
    out = np.full(p.shape[:2], np.nan)
    dp = p[2 * k :] - p[: n - 2 * k]
    dtt = (t[2 * k :] - t[: n - 2 * k])[:, None]
    out[k : n - k] = _running_median(np.linalg.norm(dp, axis=2) / dtt, 2 * k + 1)
    return out


def _side_angles(p: np.ndarray, cols: Sequence[int], vectors: bool) -> np.ndarray:
    """``(N, 2)`` angles (rad) of the left and the right side. ``vectors=False``: the angle
    at the middle joint of each triple ``(a, b, c)`` of ``cols`` (between ``a - b`` and
    ``c - b``); ``True``: between the vectors ``j1 - j0`` and ``j3 - j2`` of each quadruple."""
    n = 4 if vectors else 3
    out = []
    for side in (cols[:n], cols[n:]):
        if vectors:
            u, w = p[:, side[1]] - p[:, side[0]], p[:, side[3]] - p[:, side[2]]
        else:
            u, w = p[:, side[0]] - p[:, side[1]], p[:, side[2]] - p[:, side[1]]
        with np.errstate(invalid="ignore"):
            out.append(np.arctan2(np.linalg.norm(np.cross(u, w), axis=1),
                                  np.sum(u * w, axis=1)))
    return np.stack(out, axis=1)


def _angular_speed(a: np.ndarray, t: np.ndarray, k: int) -> np.ndarray:
    """``|da/dt|`` ``(N, ...)`` (rad/s) by central differences over ``k`` frames each side
    (NaN at the ends)."""
    n = t.size
    out = np.full(a.shape, np.nan)
    dtt = (t[2 * k:] - t[: n - 2 * k]).reshape((-1,) + (1,) * (a.ndim - 1))
    out[k: n - k] = np.abs(a[2 * k:] - a[: n - 2 * k]) / dtt
    return out


def motion_features(
    positions_m: np.ndarray,
    names: Sequence[str],
    time_s: np.ndarray,
    *,
    smooth_s: float = 0.1,
    angles: bool = False,
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Motion features ``(N, C)`` and their channel names, for clock-offset estimation.

    The channels of :data:`FEATURE_CHANNELS` (and of :data:`ANGLE_CHANNELS` with ``angles``:
    joint angles and their speeds, same smoothing) whose joints are all in ``names``: joint speeds
    (m/s; central differences over about ``smooth_s`` seconds, running median over the same
    span against one-frame glitches; left and right summed) and distances between joints that
    are not segment ends (m: wrist to wrist, ankle to ankle, wrists to pelvis, head to the
    mid-ankles and the left/right difference of the head-to-ankle distances; running median
    too). None depends on the sensor's frame, axes or calibration, and all are unchanged by a
    left/right swap. NaN where a joint is missing.
    """
    p = np.asarray(positions_m, dtype=float)
    t = np.asarray(time_s, dtype=float)
    _check_increasing(t, "motion_features")
    names = list(names)
    chans = [c for c in FEATURE_CHANNELS + (ANGLE_CHANNELS if angles else ())
             if all(j in names for j in c[2])]
    if not chans:
        raise CalibrationError(
            f"motion features need joints among {list(FEATURE_JOINTS)}; have {names}"
        )
    n = t.size
    out = np.full((n, len(chans)), np.nan)
    if n < 3:
        return out, tuple(c[0] for c in chans)
    k = _span_frames(t, smooth_s)
    speed = _speeds(p, t, k)

    def col(j: str) -> int:
        return names.index(j)

    def dist(a: str, b: np.ndarray | str) -> np.ndarray:
        pb = p[:, col(b)] if isinstance(b, str) else b
        return np.linalg.norm(p[:, col(a)] - pb, axis=1)

    for c, (_name, kind, js) in enumerate(chans):
        if kind == "speed":
            out[:, c] = sum(speed[:, col(j)] for j in js)
            continue
        if kind in ("angle", "vangle", "angspeed", "vangspeed"):
            v = _side_angles(p, [col(j) for j in js], kind.startswith("v"))  # (N, 2) rad
            if kind.endswith("speed"):
                v = _angular_speed(v, t, k)
            out[:, c] = _running_median(v, 2 * k + 1).sum(axis=1)
            continue
        if kind == "dist":
            v = dist(js[0], js[1])
        elif kind == "dist2":
            v = dist(js[1], js[0]) + dist(js[2], js[0])
        elif kind == "mid":
            v = dist(js[0], 0.5 * (p[:, col(js[1])] + p[:, col(js[2])]))
        else:  # asym
            v = np.abs(dist(js[0], js[1]) - dist(js[0], js[2]))
        out[:, c] = _running_median(v[:, None], 2 * k + 1)[:, 0]
    return out, tuple(c[0] for c in chans)


# --------------------------------------------------------------------------- offset
@dataclass(frozen=True)
class OffsetEstimate:
    """A clock offset from cross-correlating motion.

    ``offset_s``: camera clock minus reference clock (a camera sample stamped ``t`` happened at
    reference time ``t - offset_s``); always inside the search window ``±window_s``, NaN when
    ``found`` is False (the correlation's best lag sat on the window's edge, or the signals do
    not overlap long enough). ``ci_low_s``/``ci_high_s``: the bootstrap confidence interval
    (level ``ci_level``) from resampling blocks of the recordings. ``quality``: the peak
    correlation (mean over channels and pairs of the Pearson correlation), -1..1.
    ``trustworthy``: the trust rule (see :func:`estimate_joint_offset`); ``reason`` says why
    not (empty when trustworthy). ``second_peak``: the highest other local maximum of the
    correlation; ``grid_step_s``: the step of the offset grid before sub-step refinement;
    ``motion_energy``: the largest, over channels and pairs, of the smaller of the reference's
    and the camera's standard deviations (m/s for a speed, m for a distance: a static trial
    has none above noise); ``n_pairs``: recordings pooled.
    """

    offset_s: float
    quality: float
    trustworthy: bool
    reason: str = ""
    second_peak: float = float("nan")
    grid_step_s: float = float("nan")
    motion_energy: float = float("nan")
    found: bool = True
    ci_low_s: float = float("nan")
    ci_high_s: float = float("nan")
    ci_level: float = 0.95
    window_s: float = float("nan")
    n_pairs: int = 1

    @property
    def ci_halfwidth_s(self) -> float:
        """Half the width of the confidence interval (s); NaN when not found."""
        return 0.5 * (self.ci_high_s - self.ci_low_s)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready fields (NaN as None is the caller's choice)."""
        return {"offset_s": self.offset_s, "ci_s": [self.ci_low_s, self.ci_high_s],
                "ci_level": self.ci_level, "quality": self.quality, "found": self.found,
                "trustworthy": self.trustworthy, "reason": self.reason,
                "window_s": self.window_s, "n_pairs": self.n_pairs}


#: Default trust rule (:func:`estimate_joint_offset`); chosen on simulated calibration seeds,
#: see docs/calibration.md "Trust rule".
TRUST_MAX_CI_HALFWIDTH_S = 0.020
TRUST_MIN_QUALITY = 0.2
TRUST_MIN_PEAK_MARGIN = 0.05
TRUST_MIN_MOTION = 0.05


@dataclass(frozen=True)
class AlignmentPair:
    """One camera's features against the reference's, each on its own clock.

    ``ref_features`` ``(N, C)`` at ``ref_time_s`` ``(N,)``; ``cam_features`` ``(M, C)`` at
    ``cam_time_s`` ``(M,)``; the same ``C`` channels in the same order.
    """

    ref_time_s: np.ndarray
    ref_features: np.ndarray
    cam_time_s: np.ndarray
    cam_features: np.ndarray


def _as_2d(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return a[:, None] if a.ndim == 1 else a


def _check_pair(pr: AlignmentPair) -> AlignmentPair:
    tr = np.asarray(pr.ref_time_s, dtype=float)
    tc = np.asarray(pr.cam_time_s, dtype=float)
    _check_increasing(tr, "estimate_offset (reference)")
    _check_increasing(tc, "estimate_offset (camera)")
    if tr.size < 3 or tc.size < 3:
        raise CalibrationError("estimate_offset: each signal needs at least 3 samples")
    fr, fc = _as_2d(pr.ref_features), _as_2d(pr.cam_features)
    if fr.shape[0] != tr.size or fc.shape[0] != tc.size:
        raise ValueError("estimate_offset: each signal must have the length of its time array")
    if fr.shape[1] != fc.shape[1]:
        raise ValueError(f"estimate_offset: {fr.shape[1]} reference channel(s) against "
                         f"{fc.shape[1]} camera channel(s)")
    return AlignmentPair(tr, fr, tc, fc)


def _span_s(t: np.ndarray) -> float:
    return float(t[-1] - t[0]) if t.size > 1 else 0.0


def _pair_stats(pr: AlignmentPair, offsets: np.ndarray, block_s: float) -> np.ndarray:
    """Per offset, channel and block of camera samples: ``(n, Σx, Σy, Σx², Σy², Σxy)`` of the
    camera features ``x`` and the reference features ``y`` interpolated (linearly, never
    across a gap or beyond the ends) at the camera stamps mapped to the reference clock.
    Returns ``(D, C, B, 6)``."""
    tc = pr.cam_time_s
    x = pr.cam_features
    block = np.floor((tc - tc[0]) / block_s).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, np.diff(block) > 0])  # non-empty blocks, in order
    out = np.zeros((offsets.size, x.shape[1], starts.size, 6))
    fx = np.isfinite(x)
    for i, d in enumerate(offsets):
        y = interpolate(pr.ref_time_s, pr.ref_features, tc - d)
        v = fx & np.isfinite(y)
        xv = np.where(v, x, 0.0)
        yv = np.where(v, y, 0.0)
        arr = np.stack([v.astype(float), xv, yv, xv * xv, yv * yv, xv * yv], axis=-1)
        out[i] = np.add.reduceat(arr, starts, axis=0).transpose(1, 0, 2)
    return out


def _pearson(s: np.ndarray, min_n: float) -> np.ndarray:
    """Pearson correlation from sums ``(..., 6)``; NaN with fewer than ``min_n`` pairs or no
    variance."""
    n = s[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = s[..., 5] - s[..., 1] * s[..., 2] / n
        vx = s[..., 3] - s[..., 1] ** 2 / n
        vy = s[..., 4] - s[..., 2] ** 2 / n
        r = cov / np.sqrt(vx * vy)
    ok = (n >= min_n) & (vx > 1e-12 * np.maximum(n, 1)) & (vy > 1e-12 * np.maximum(n, 1))
    return np.where(ok, r, np.nan)


def _curve(stats: Sequence[np.ndarray], weights: Sequence[np.ndarray] | None,
           min_n: Sequence[float]) -> np.ndarray:
    """Correlation against offset: the mean over pairs and channels of the Pearson
    correlation. ``stats[p]`` ``(D, C, B, 6)``; ``weights[p]`` ``(K, B)`` block counts of
    ``K`` bootstrap replicates (None: every block once); ``min_n[p]`` the fewest samples a
    correlation of pair ``p`` needs. Returns ``(K, D)`` (K = 1 without weights)."""
    total = None
    count = None
    for p, st in enumerate(stats):
        if weights is None:
            s = st.sum(axis=2)[None]  # (1, D, C, 6)
        else:
            s = np.tensordot(weights[p], st, axes=([1], [2]))  # (K, D, C, 6)
        r = _pearson(s, min_n[p])  # (K, D, C)
        fin = np.isfinite(r)
        rs = np.where(fin, r, 0.0).sum(axis=2)
        cs = fin.sum(axis=2)
        total = rs if total is None else total + rs
        count = cs if count is None else count + cs
    assert total is not None and count is not None
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _refine(c: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Parabolic sub-step position (-0.5..0.5) of the peak at interior indices ``k`` of the
    rows of ``c`` ``(K, D)``."""
    rows = np.arange(c.shape[0])
    km = np.clip(k - 1, 0, c.shape[1] - 1)
    kp = np.clip(k + 1, 0, c.shape[1] - 1)
    c0, cm, cp = c[rows, k], c[rows, km], c[rows, kp]
    # a row without a finite peak (every lag -inf) or a peak beside one: no refinement, and
    # no "invalid value" warning from inf - inf
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        den = cm - 2.0 * c0 + cp
        frac = np.where(den < 0, 0.5 * (cm - cp) / den, 0.0)
    interior = ((k > 0) & (k < c.shape[1] - 1) & np.isfinite(cm) & np.isfinite(cp)
                & np.isfinite(c0))
    return np.where(interior & np.isfinite(frac), np.clip(frac, -0.5, 0.5), 0.0)


@dataclass(frozen=True)
class _Grid:
    """The candidate offsets and how each pair is cut and counted (see
    :func:`estimate_joint_offset`)."""

    offsets: np.ndarray      # (D,) s, exactly spanning [-max_lag_s, +max_lag_s]
    step_s: float
    block_s: list[float]     # per pair
    min_n: list[float]       # per pair: samples a correlation needs
    min_overlap_s: float     # the smallest of the pairs' overlaps asked for (s)


def _grid(prs: Sequence[AlignmentPair], max_lag_s: float, grid_step_s: float | None,
          min_overlap_s: float, min_overlap_fraction: float, block_s: float,
          min_blocks: int) -> _Grid:
    """The offset grid; per pair the bootstrap block (``block_s``, shortened so that the
    camera recording has at least ``min_blocks`` blocks) and the overlap a correlation needs
    (``min_overlap_s``, at most ``min_overlap_fraction`` of the camera recording's span)."""
    step = grid_step_s
    if step is None:
        step = 0.25 * min(float(np.median(np.diff(p.cam_time_s))) for p in prs)
    if not step > 0:
        raise ValueError(f"grid step must be > 0, got {step}")
    n_grid = max(3, int(np.ceil(2.0 * max_lag_s / step)) + 1)
    offsets = np.linspace(-max_lag_s, max_lag_s, n_grid)
    blocks, min_n, overlaps = [], [], []
    for p in prs:
        span = _span_s(p.cam_time_s)
        period = float(np.median(np.diff(p.cam_time_s)))
        overlap = min(min_overlap_s, min_overlap_fraction * span)
        overlaps.append(overlap)
        min_n.append(max(3.0, overlap / period))
        blocks.append(max(min(block_s, span / max(min_blocks, 1)), period))
    return _Grid(offsets, float(offsets[1] - offsets[0]), blocks, min_n, min(overlaps))


def _motion_energy(prs: Sequence[AlignmentPair]) -> float:
    """The largest, over pairs and channels, of the smaller of the two sides' SDs."""
    energies = []
    for p in prs:
        for ch in range(p.ref_features.shape[1]):
            a, b = p.ref_features[:, ch], p.cam_features[:, ch]
            if np.isfinite(a).sum() > 1 and np.isfinite(b).sum() > 1:
                energies.append(min(float(np.nanstd(a)), float(np.nanstd(b))))
    return float(np.max(energies)) if energies else float("nan")


def _second_peak(c: np.ndarray, k: int) -> float:
    """The highest local maximum of ``c`` outside the main lobe around ``k`` (NaN: none)."""
    lobe = _lobe(c, k)
    others = [float(c[i]) for i in range(1, c.size - 1)
              if not (lobe[0] <= i <= lobe[1]) and c[i] >= c[i - 1] and c[i] >= c[i + 1]
              and np.isfinite(c[i])]
    return max(others) if others else float("nan")


def _bootstrap_ci(stats: Sequence[np.ndarray], grid: _Grid, n_boot: int, ci_level: float,
                  seed: int) -> tuple[float, float]:
    """The central ``ci_level`` of the peaks of ``n_boot`` replicates that resample every
    pair's blocks with replacement (all pairs' blocks pooled); an edge peak counts as the
    edge."""
    rng = np.random.default_rng(seed)
    sizes = [st.shape[2] for st in stats]
    n_total = int(sum(sizes))
    counts = rng.multinomial(n_total, np.full(n_total, 1.0 / n_total), size=n_boot).astype(float)
    wts = np.split(counts, np.cumsum(sizes)[:-1], axis=1)
    cb = _curve(stats, wts, grid.min_n)
    cb = np.where(np.isfinite(cb), cb, -np.inf)
    kb = np.argmax(cb, axis=1)
    ob = grid.offsets[kb] + _refine(cb, kb) * grid.step_s
    ob = np.where(np.isfinite(cb.max(axis=1)), ob, np.nan)
    ob = np.where(np.isfinite(ob), ob, grid.offsets[kb])
    alpha = 0.5 * (1.0 - ci_level)
    lo, hi = (float(x) for x in np.quantile(ob, [alpha, 1.0 - alpha]))
    return lo, hi


def _distrust(energy: float, peak: float, second: float, half_s: float, *,
              max_ci_halfwidth_s: float, min_quality: float, min_peak_margin: float,
              min_motion: float) -> list[str]:
    """Why an estimate found is not trustworthy (the trust rule); empty: trustworthy."""
    reasons = []
    if not np.isfinite(energy) or energy < min_motion:
        reasons.append(f"too little motion (signal std {energy:.3g} < {min_motion:g}): a "
                       "static trial?")
    if peak < min_quality:
        reasons.append(f"weak correlation peak ({peak:.2f} < {min_quality:g})")
    if np.isfinite(second) and peak - second < min_peak_margin:
        reasons.append(f"ambiguous peak: another lag correlates almost as well ({second:.2f} "
                       f"vs {peak:.2f})")
    if half_s > max_ci_halfwidth_s:
        reasons.append(f"wide confidence interval (±{half_s * 1e3:.1f} ms > "
                       f"±{max_ci_halfwidth_s * 1e3:g} ms)")
    return reasons


def _not_found_reason(max_lag_s: float, grid: _Grid, prs: Sequence[AlignmentPair],
                      edge: bool) -> str:
    """Why no offset was found, and what the user can do."""
    shortest = min(_span_s(p.cam_time_s) for p in prs)
    if not edge:
        return ("not found: the signals do not overlap long enough within the search window "
                f"(±{max_lag_s:g} s; a correlation needs {grid.min_overlap_s:.2f} s of "
                f"overlap, the shortest camera recording spans {shortest:.2f} s)")
    room = shortest - grid.min_overlap_s
    wider = ("widen it ([alignment].max_offset_s, --max-offset-s) or give the offset "
             "(time_offsets_s)")
    if max_lag_s >= room:
        wider = (f"beyond ±{room:.2f} s the recordings would overlap by less than "
                 f"{grid.min_overlap_s:.2f} s, so a wider window cannot help; give the offset "
                 "(time_offsets_s)")
    return (f"not found: the best correlation is at the edge of the search window "
            f"(±{max_lag_s:g} s) or of the lags with {grid.min_overlap_s:.2f} s of overlap; "
            + wider)


def estimate_joint_offset(
    pairs: Sequence[AlignmentPair],
    *,
    max_lag_s: float = 2.0,
    grid_step_s: float | None = None,
    min_overlap_s: float = 2.0,
    min_overlap_fraction: float = 0.5,
    block_s: float = 2.0,
    min_blocks: int = 8,
    n_boot: int = 200,
    ci_level: float = 0.95,
    seed: int = 0,
    max_ci_halfwidth_s: float = TRUST_MAX_CI_HALFWIDTH_S,
    min_quality: float = TRUST_MIN_QUALITY,
    min_peak_margin: float = TRUST_MIN_PEAK_MARGIN,
    min_motion: float = TRUST_MIN_MOTION,
) -> OffsetEstimate:
    """One clock offset shared by every pair (cameras on one clock against the mocap, the
    trials of one recording run, or a single camera), by cross-correlating features.

    For every candidate offset ``d`` on a grid of step ``grid_step_s`` (default a quarter of
    the finest camera frame period) spanning exactly ``[-max_lag_s, +max_lag_s]``, each
    pair's reference features are interpolated (linearly) at the camera stamps minus ``d``
    and correlated with the camera's; the curve is the mean Pearson correlation over pairs
    and channels. A correlation needs ``min_overlap_s`` of overlap, or
    ``min_overlap_fraction`` of the camera recording's span when that is shorter (an episode
    of 2 s). Its maximum is refined by a parabola through the neighbouring grid points.
    The estimate is therefore always inside the window; a maximum on the window's first or
    last grid point (or beside a lag without enough overlap) is **not found**
    (``found=False``, ``offset_s`` NaN), never an edge value; the reason says whether a wider
    window can help.

    Confidence interval: ``n_boot`` bootstrap replicates (``numpy.random.default_rng(seed)``)
    resample the blocks of camera samples (all pairs' blocks pooled) with replacement; a
    block lasts ``block_s``, or a ``min_blocks``-th of the camera recording when that is
    shorter; each replicate's curve gives a peak (an edge peak counts as the edge); the
    interval is the central ``ci_level`` of those peaks.

    Trust rule (defaults chosen on simulated calibration seeds, docs/calibration.md):
    trustworthy when found, the interval's half-width is at most ``max_ci_halfwidth_s``, the
    peak correlation is at least ``min_quality``, no other local maximum comes within
    ``min_peak_margin`` of it, and the motion energy (:class:`OffsetEstimate`) is at least
    ``min_motion``.
    """
    if not pairs:
        raise ValueError("estimate_joint_offset: no pair given")
    if not max_lag_s > 0:
        raise ValueError(f"max_lag_s must be > 0, got {max_lag_s}")
    prs = [_check_pair(p) for p in pairs]
    grid = _grid(prs, max_lag_s, grid_step_s, min_overlap_s, min_overlap_fraction, block_s,
                 min_blocks)
    stats = [_pair_stats(p, grid.offsets, b) for p, b in zip(prs, grid.block_s, strict=True)]
    curve = _curve(stats, None, grid.min_n)[0]
    energy = _motion_energy(prs)
    common: dict[str, Any] = {"grid_step_s": grid.step_s, "motion_energy": energy,
                              "ci_level": ci_level, "window_s": float(max_lag_s),
                              "n_pairs": len(prs)}
    if not np.any(np.isfinite(curve)):
        return OffsetEstimate(float("nan"), float("nan"), False,
                              _not_found_reason(max_lag_s, grid, prs, edge=False),
                              found=False, **common)
    c = np.where(np.isfinite(curve), curve, -np.inf)
    k = int(np.argmax(c))
    peak = float(c[k])
    second = _second_peak(c, k)
    if k == 0 or k == c.size - 1 or not (np.isfinite(c[k - 1]) and np.isfinite(c[k + 1])):
        return OffsetEstimate(float("nan"), peak, False,
                              _not_found_reason(max_lag_s, grid, prs, edge=True),
                              second_peak=second, found=False, **common)
    offset = float(grid.offsets[k] + _refine(c[None], np.array([k]))[0] * grid.step_s)
    lo, hi = _bootstrap_ci(stats, grid, n_boot, ci_level, seed)
    lo, hi = min(lo, offset), max(hi, offset)
    reasons = _distrust(energy, peak, second, 0.5 * (hi - lo),
                        max_ci_halfwidth_s=max_ci_halfwidth_s, min_quality=min_quality,
                        min_peak_margin=min_peak_margin, min_motion=min_motion)
    return OffsetEstimate(
        offset_s=offset, quality=peak, trustworthy=not reasons, reason="; ".join(reasons),
        second_peak=second, found=True, ci_low_s=lo, ci_high_s=hi, **common)


def estimate_offset(
    ref_time_s: np.ndarray,
    ref_signal: np.ndarray,
    cam_time_s: np.ndarray,
    cam_signal: np.ndarray,
    *,
    max_lag_s: float = 2.0,
    **kw: Any,
) -> OffsetEstimate:
    """Clock offset of a camera against a reference from their signals (``(N,)`` or
    ``(N, C)`` each, e.g. :func:`motion_signal` or :func:`motion_features`, NaN allowed):
    :func:`estimate_joint_offset` with one pair; ``kw`` go there."""
    return estimate_joint_offset(
        [AlignmentPair(np.asarray(ref_time_s, dtype=float), np.asarray(ref_signal, float),
                       np.asarray(cam_time_s, dtype=float), np.asarray(cam_signal, float))],
        max_lag_s=max_lag_s, **kw)


def _lobe(c: np.ndarray, k: int) -> tuple[int, int]:
    """Index range of the main lobe around ``k``: down to the first local minimum each side."""
    lo = k
    while lo > 0 and np.isfinite(c[lo - 1]) and c[lo - 1] <= c[lo]:
        lo -= 1
    hi = k
    while hi < c.size - 1 and np.isfinite(c[hi + 1]) and c[hi + 1] <= c[hi]:
        hi += 1
    return lo, hi


def _positions(src: JointCentres | SkeletonRecording, names: Sequence[str]) -> np.ndarray:
    if isinstance(src, SkeletonRecording):
        return src.canonical(list(names))
    return src.select(list(names))


def _has(src: JointCentres | SkeletonRecording, j: str) -> bool:
    if isinstance(src, SkeletonRecording):
        return src.layout.canonical_index(j) is not None
    return j in src.names


def alignment_pair(
    reference: JointCentres | SkeletonRecording,
    rec: SkeletonRecording,
    *,
    smooth_s: float = 0.1,
    angles: bool | None = None,
) -> AlignmentPair:
    """The :class:`AlignmentPair` of camera ``rec`` against ``reference`` (mocap joint
    centres, or another camera taken as the reference clock): :func:`motion_features` of the
    joints of :data:`FEATURE_JOINTS` both have, with the joint angles (``angles``; None: when
    ``rec`` spans less than :data:`SHORT_EPISODE_S`)."""
    names = [j for j in FEATURE_JOINTS if _has(reference, j) and _has(rec, j)]
    if not names:
        raise CalibrationError(
            f"no joint of {list(FEATURE_JOINTS)} is present in both recordings: no motion "
            "signal")
    if angles is None:
        t = np.asarray(rec.time_s, dtype=float)
        angles = _span_s(t) < SHORT_EPISODE_S
    fr, _ = motion_features(_positions(reference, names), names, reference.time_s,
                            smooth_s=smooth_s, angles=angles)
    fc, _ = motion_features(_positions(rec, names), names, rec.time_s, smooth_s=smooth_s,
                            angles=angles)
    return AlignmentPair(np.asarray(reference.time_s, dtype=float), fr,
                         np.asarray(rec.time_s, dtype=float), fc)


def estimate_offset_between(
    reference: JointCentres | SkeletonRecording,
    rec: SkeletonRecording,
    *,
    smooth_s: float = 0.1,
    **kw: Any,
) -> OffsetEstimate:
    """Offset of camera ``rec`` against ``reference`` (mocap joint centres, or another camera
    taken as the reference clock) from their :func:`motion_features`; ``kw`` go to
    :func:`estimate_joint_offset`. Offset = ``rec`` clock minus ``reference`` clock.
    """
    return estimate_joint_offset([alignment_pair(reference, rec, smooth_s=smooth_s)], **kw)
