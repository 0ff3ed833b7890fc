"""Measurement noise of each camera estimated from the session's own recordings.

The paper's R is a pair of constants (``sigma_tracked_m``, ``sigma_inferred_m``) someone
chose, the same for every camera and joint. A lab's cameras differ: a side camera's far-side
joints are worse than its near-side ones, and the SDK's Inferred / LOW flag marks only some
of them. :func:`estimate_noise` estimates, for every camera of one sensor model's fused
group, a variance per fused joint and per tracking level (tracked; inferred / low confidence),
from the cameras alone (never from the mocap), pooled over every trial of the session (the
cameras do not change between trials):

* **Jitter** ``w_sjl``: a camera's own frame-to-frame noise. At each frame the residual of
  the joint's local quadratic fit over :data:`WINDOW` frames (Savitzky-Golay, centre point;
  a motion that is quadratic over the window, and the odd cubic term, leave no residual) is
  ``r = sum_k (delta_k - c_k) z_k``, of variance ``w * sum_k (delta_k - c_k)^2`` for white
  noise; ``w = median(|r|^2) / (median(chi2_3) * sum_k (delta_k - c_k)^2)`` per camera, joint
  and level, on windows of complete, evenly timed frames all at that level. The
  median: glitches and swap episodes are outliers, not noise.
* **Disagreement** of two cameras of the group on the same joint at the same instant (frames
  matched within ``delta_max_s``), in the common frame after calibration:
  ``D_c = median(|z_a - z_b|^2) / median(chi2_3)`` per pair of cameras and per combination
  ``c`` of their levels. Its expectation is ``v_a(l_a) + v_b(l_b)``: the sum of the two
  cameras' variances (bias, slow error and jitter alike: everything that makes them
  disagree).
* **The split.** Only sums are observed. With two cameras, a common shift (``+d`` to every
  level of one camera, ``-d`` to the other's) leaves every ``D_c`` unchanged, so the data
  cannot say which camera is the worse one in that direction; what they can say is how a
  camera's inferred joints compare with its tracked ones (from the frames where the other
  camera's level stays the same), and, with three cameras or more, everything. The
  unobservable direction is fixed by a prior: each variance proportional to the camera's
  own jitter, ``v_sl = kappa * w_sl`` (a camera that jitters more is assumed worse by as
  much), with one ``kappa`` per joint. :func:`split_variances` solves the weighted least
  squares of the ``D_c`` and then fits the prior along the directions they leave free: the
  observed combinations follow the data exactly, the unobserved direction the prior. Each
  variance is kept at least the camera's jitter.
* **Fallbacks.** A level a camera never shows at a joint (say, Azure without confidence)
  has no estimate and no row. A level with fewer than :data:`MIN_SAMPLES` samples takes
  the camera's other level at that joint scaled by the protocol's ratio
  ``(sigma_inferred_m / sigma_tracked_m)^2``; a joint with none, the protocol's constants.
  ``fallback`` says where. Every variance is at least :data:`VARIANCE_FLOOR_M2` (1 mm SD).

A camera alone (a group of one): only its jitter is observed; its variance is then the
jitter times the protocol's ``(sigma_tracked_m / median jitter SD)^2`` — the jitter gives
the pattern over joints and levels, the protocol the size. The estimate is a
:class:`NoiseEstimate`; :func:`kinect_eval.fusion.engine.fuse` takes it for R
(``[fusion] noise = "session"``, the default; ``"protocol"`` keeps the paper's constants).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy.signal import savgol_coeffs
from scipy.stats import chi2

from kinect_eval.alignment.timealign import match_frames
from kinect_eval.errors import FusionError

__all__ = ["LEVELS", "MIN_SAMPLES", "VARIANCE_FLOOR_M2", "WINDOW",
           "NoiseEstimate",
           "disagreement", "estimate_noise", "jitter_residuals", "split_variances"]

#: tracking levels with a variance: 1 inferred / low confidence, 2 tracked (0: absent)
LEVELS: tuple[int, ...] = (1, 2)
#: frames of the local quadratic fit of the jitter estimate (odd)
WINDOW = 5
#: samples below which a camera's level at a joint takes a fallback
MIN_SAMPLES = 30
#: floor of every variance (m^2): no camera joint is trusted beyond 1 mm SD (noise-free data
#: would otherwise get an infinite information)
VARIANCE_FLOOR_M2 = 1e-6
#: median of the chi-square with 3 degrees of freedom: |e|^2 / this estimates the per-axis
#: variance of an isotropic Gaussian e, robustly
_MED_CHI2_3 = float(chi2.median(3))


class _Stream(Protocol):
    """What the estimate reads of a camera stream (a ``SensorStream``)."""

    @property
    def sensor_id(self) -> str: ...
    @property
    def names(self) -> tuple[str, ...]: ...
    @property
    def time_s(self) -> np.ndarray: ...
    @property
    def positions_m(self) -> np.ndarray: ...
    @property
    def level(self) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class NoiseEstimate:
    """Per camera of a fused group: the variance of each joint's measurement per level.

    Attributes
    ----------
    sensor_ids : the S cameras; names : the J joints.
    variance_m2 : ``(S, J, 3)`` per-axis variance (m^2) by level index (0 absent: NaN,
        1 inferred, 2 tracked).
    jitter_m2 : ``(S, J, 3)`` the jitter part (NaN where not estimated).
    n_jitter, n_pairs : ``(S, J, 3)`` samples behind the jitter and the disagreement rows.
    fallback : ``(S, J, 3)`` bool, a fallback value (module docstring).
    trials : how many trials were pooled.
    """

    sensor_ids: tuple[str, ...]
    names: tuple[str, ...]
    variance_m2: np.ndarray
    jitter_m2: np.ndarray
    n_jitter: np.ndarray
    n_pairs: np.ndarray
    fallback: np.ndarray
    trials: int

    def variance_of(self, sensor_id: str) -> np.ndarray:
        """``(J, 3)`` variances of one camera (by level index), NaN where none."""
        try:
            return self.variance_m2[self.sensor_ids.index(sensor_id)]
        except ValueError:
            raise FusionError(f"no noise estimate for sensor {sensor_id!r} (estimated for "
                              f"{', '.join(self.sensor_ids)})") from None

    def as_dict(self) -> dict[str, Any]:
        """What ``run.json`` records: per sensor and joint, the SD (mm) per level, and the
        jitter SD, with the sample counts and fallbacks."""
        out: dict[str, Any] = {"trials": self.trials, "method": "session", "sensors": {}}
        for s, sid in enumerate(self.sensor_ids):
            joints = {}
            for j, nm in enumerate(self.names):
                row: dict[str, Any] = {}
                for lv, key in ((2, "tracked"), (1, "inferred")):
                    v = self.variance_m2[s, j, lv]
                    if np.isfinite(v):
                        row[f"{key}_sd_mm"] = round(1e3 * math.sqrt(v), 2)
                        row[f"{key}_jitter_sd_mm"] = (
                            round(1e3 * math.sqrt(self.jitter_m2[s, j, lv]), 2)
                            if np.isfinite(self.jitter_m2[s, j, lv]) else None)
                        row[f"{key}_samples"] = int(self.n_jitter[s, j, lv])
                        row[f"{key}_fallback"] = bool(self.fallback[s, j, lv])
                joints[nm] = row
            out["sensors"][sid] = joints
        return out


# --------------------------------------------------------------------------- the statistics


def jitter_residuals(positions_m: np.ndarray, time_s: np.ndarray, window: int = WINDOW
                     ) -> np.ndarray:
    """``(N, J)`` squared norm of the local-quadratic residual at each frame, divided by the
    residual's white-noise gain (so ``median / median(chi2_3)`` is the per-axis variance);
    NaN where the window is incomplete, not evenly timed (a step more than 1.5 times the
    median step), or a sample is missing."""
    pos = np.asarray(positions_m, dtype=float)
    N = pos.shape[0]
    out = np.full(pos.shape[:2], np.nan)
    h = window // 2
    if N < window:
        return out
    c = savgol_coeffs(window, 2)  # centre-point smoothing weights
    g = np.zeros(window)
    g[h] = 1.0
    g -= c
    gain = float(g @ g)
    r = np.zeros((N - 2 * h,) + pos.shape[1:])
    for k in range(window):
        r += g[k] * pos[k: N - 2 * h + k]
    dt = np.diff(np.asarray(time_s, dtype=float))
    med = float(np.median(dt)) if dt.size else 0.0
    even = np.ones(N - 2 * h, dtype=bool)
    if med > 0:
        bad = dt > 1.5 * med
        for k in range(window - 1):
            even &= ~bad[k: N - 2 * h + k]
    val = np.sum(r * r, axis=2) / gain
    val[~even] = np.nan
    out[h: N - h] = val  # NaN propagates from any missing sample of the window
    return out


def disagreement(a: _Stream, b: _Stream, delta_max_s: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For two cameras: per matched frame (nearest of b within ``delta_max_s`` of each of
    a's frames), ``(M, J)`` squared distances of the joints, and their levels in a and b."""
    idx, _dt = match_frames(np.asarray(a.time_s, dtype=float),
                            np.asarray(b.time_s, dtype=float), delta_max_s)
    ok = idx >= 0
    pa = np.asarray(a.positions_m)[ok]
    pb = np.asarray(b.positions_m)[idx[ok]]
    d2 = np.sum((pa - pb) ** 2, axis=2)
    return d2, np.asarray(a.level)[ok], np.asarray(b.level)[idx[ok]]


# --------------------------------------------------------------------------- the split


def split_variances(jitter: np.ndarray, rows: Sequence[tuple[int, int, int, int, float, int]]
                    ) -> np.ndarray:
    """One joint's variances ``(S, 3)`` (by level index) from its disagreement rows.

    jitter : ``(S, 3)`` each camera's jitter variance per level (NaN: level not seen).
    rows : ``(a, level_a, b, level_b, D, n)``: the median-based sum of variances ``D`` of
        cameras a and b on ``n`` frames at those levels.
    Two steps: the weighted least squares of ``v[a, la] + v[b, lb] = D`` (weights ``n``;
    its minimum-norm solution), then, along the directions those equations leave free (their
    null space), the prior ``v[s, l] = kappa * jitter[s, l]`` with one ``kappa`` fitted: the
    observed combinations are matched exactly, the unobserved ones follow the jitter. Each
    variance is kept at least its jitter; NaN where a level has neither a jitter nor a row.
    """
    S = jitter.shape[0]
    cells = [(s, lv) for s in range(S) for lv in LEVELS if np.isfinite(jitter[s, lv])
             or any((r[0] == s and r[1] == lv) or (r[2] == s and r[3] == lv) for r in rows)]
    out = np.full((S, 3), np.nan)
    if not cells:
        return out
    col = {c: i for i, c in enumerate(cells)}
    n = len(cells)
    A = np.zeros((len(rows), n))
    d = np.zeros(len(rows))
    for k, (a, la, b, lb, D, cnt) in enumerate(rows):
        w = math.sqrt(float(cnt))
        A[k, col[(a, la)]] += w
        A[k, col[(b, lb)]] += w
        d[k] = w * D
    if rows:
        v0, *_ = np.linalg.lstsq(A, d, rcond=None)
        _, sv, vt = np.linalg.svd(A)
        rank = int(np.sum(sv > sv.max() * 1e-10)) if sv.size else 0
        Z = vt[rank:].T  # (n, n - rank) null space of A
    else:
        v0, Z = np.zeros(n), np.eye(n)
    jit = np.array([jitter[c] if np.isfinite(jitter[c]) else 0.0 for c in cells])
    has = np.array([np.isfinite(jitter[c]) for c in cells])
    if Z.shape[1] and has.any():
        # min over (c, kappa) of |(v0 + Z c) - kappa jit|^2 on the cells with a jitter
        M = np.hstack([Z[has], -jit[has, None]])
        sol, *_ = np.linalg.lstsq(M, -v0[has], rcond=None)
        v = v0 + Z @ sol[:-1]
    else:
        v = v0
    for (s, lv), i in col.items():
        floor = jitter[s, lv] if np.isfinite(jitter[s, lv]) else 0.0
        out[s, lv] = max(float(v[i]), floor)
    return out


def _window_level(level: np.ndarray, window: int) -> np.ndarray:
    """``(N, J)`` the level of each frame whose whole window (centred) holds that one level,
    else 0: a residual mixes the window's samples, so it belongs to a level only when they
    all share it."""
    N = level.shape[0]
    h = window // 2
    out = np.zeros_like(level)
    if N < window:
        return out
    centre = level[h: N - h]
    same = np.ones(centre.shape, dtype=bool)
    for k in range(window):
        same &= level[k: N - 2 * h + k] == centre
    out[h: N - h] = np.where(same, centre, 0)
    return out


def _pooled_jitter(groups: Sequence[Sequence[_Stream]], S: int, J: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    samples: list[list[list[np.ndarray]]] = [[[] for _ in range(3)] for _ in range(S * J)]
    for streams in groups:
        for s, st in enumerate(streams):
            r = jitter_residuals(st.positions_m, st.time_s)
            lev = _window_level(np.asarray(st.level), WINDOW)
            for j in range(J):
                for lv in LEVELS:
                    m = (lev[:, j] == lv) & np.isfinite(r[:, j])
                    samples[s * J + j][lv].append(r[m, j])
    jit = np.full((S, J, 3), np.nan)
    n = np.zeros((S, J, 3), dtype=np.int64)
    for s in range(S):
        for j in range(J):
            for lv in LEVELS:
                x = np.concatenate(samples[s * J + j][lv]) if samples[s * J + j][lv] \
                    else np.zeros(0)
                n[s, j, lv] = x.size
                if x.size >= MIN_SAMPLES:
                    jit[s, j, lv] = float(np.median(x)) / _MED_CHI2_3
    return jit, n


def _pair_rows(groups: Sequence[Sequence[_Stream]], S: int, J: int, delta_max_s: float
               ) -> tuple[list[list[tuple[int, int, int, int, float, int]]], np.ndarray]:
    acc: dict[tuple[int, int, int, int, int], list[np.ndarray]] = {}
    for streams in groups:
        for a in range(S):
            for b in range(a + 1, S):
                d2, la, lb = disagreement(streams[a], streams[b], delta_max_s)
                for j in range(J):
                    fin = np.isfinite(d2[:, j])
                    for x in LEVELS:
                        for y in LEVELS:
                            m = fin & (la[:, j] == x) & (lb[:, j] == y)
                            if m.any():
                                acc.setdefault((j, a, x, b, y), []).append(d2[m, j])
    rows: list[list[tuple[int, int, int, int, float, int]]] = [[] for _ in range(J)]
    n_pairs = np.zeros((S, J, 3), dtype=np.int64)
    for (j, a, x, b, y), parts in sorted(acc.items()):
        d = np.concatenate(parts)
        if d.size < MIN_SAMPLES:
            continue
        rows[j].append((a, x, b, y, float(np.median(d)) / _MED_CHI2_3, int(d.size)))
        n_pairs[a, j, x] += d.size
        n_pairs[b, j, y] += d.size
    return rows, n_pairs


def estimate_noise(groups: Sequence[Sequence[_Stream]], *, sigma_tracked_m: float,
                   sigma_inferred_m: float, delta_max_s: float,
                   level_override: Mapping[str, int] | None = None) -> NoiseEstimate:
    """The session's noise estimate of one sensor model's fused cameras.

    groups : per trial, the cameras' streams (:class:`kinect_eval.fusion.engine.SensorStream`,
        in the common frame, the same sensor ids in the same order in every trial).
    sigma_tracked_m, sigma_inferred_m : the protocol's constants (fallbacks, module
        docstring); delta_max_s : the frame-matching tolerance.
    level_override : joint name -> level for joints whose R ignores the tracking state
        (``[fusion] state_blind_joints``: their present samples count as that level).
    """
    if not groups or not groups[0]:
        raise FusionError("noise estimate: no camera stream")
    ids = tuple(st.sensor_id for st in groups[0])
    names = tuple(groups[0][0].names)
    for streams in groups:
        if tuple(st.sensor_id for st in streams) != ids or any(
                tuple(st.names) != names for st in streams):
            raise FusionError("noise estimate: every trial must hold the same cameras "
                              f"({', '.join(ids)}) with the same joints")
    if level_override:
        groups = [[_override_levels(st, names, level_override) for st in streams]
                  for streams in groups]
    S, J = len(ids), len(names)
    jit, n_jit = _pooled_jitter(groups, S, J)
    rows, n_pairs = _pair_rows(groups, S, J, delta_max_s) if S > 1 else ([[]] * J,
                                                                          np.zeros((S, J, 3),
                                                                                   np.int64))
    var = np.full((S, J, 3), np.nan)
    if S > 1:
        for j in range(J):
            var[:, j] = split_variances(jit[:, j], rows[j])
    else:
        fin = jit[np.isfinite(jit)]
        if fin.size and float(np.median(fin)) > 0:
            var = jit * (sigma_tracked_m ** 2 / float(np.median(fin)))
    fallback = np.zeros((S, J, 3), dtype=bool)
    ratio = (sigma_inferred_m / sigma_tracked_m) ** 2
    seen = n_jit + n_pairs
    for s in range(S):
        for j in range(J):
            for lv, other, f in ((1, 2, ratio), (2, 1, 1.0 / ratio)):
                if seen[s, j, lv] == 0:
                    var[s, j, lv] = np.nan  # never seen at that level: no row, no estimate
                elif not np.isfinite(var[s, j, lv]) or seen[s, j, lv] < MIN_SAMPLES:
                    if np.isfinite(var[s, j, other]) and seen[s, j, other] >= MIN_SAMPLES:
                        var[s, j, lv] = var[s, j, other] * f
                    else:
                        var[s, j, lv] = (sigma_inferred_m if lv == 1 else sigma_tracked_m) ** 2
                    fallback[s, j, lv] = True
    var = np.where(np.isfinite(var), np.maximum(var, VARIANCE_FLOOR_M2), var)
    return NoiseEstimate(sensor_ids=ids, names=names, variance_m2=var, jitter_m2=jit,
                         n_jitter=n_jit, n_pairs=n_pairs, fallback=fallback,
                         trials=len(groups))


@dataclass(frozen=True, eq=False)
class _Leveled:
    sensor_id: str
    names: tuple[str, ...]
    time_s: np.ndarray
    positions_m: np.ndarray
    level: np.ndarray


def _override_levels(st: _Stream, names: Sequence[str], override: Mapping[str, int]
                     ) -> _Leveled:
    lev = np.array(st.level, dtype=np.int8, copy=True)
    for j, nm in enumerate(names):
        if nm in override:
            lev[:, j] = np.where(lev[:, j] > 0, override[nm], lev[:, j])
    return _Leveled(st.sensor_id, tuple(st.names), np.asarray(st.time_s),
                    np.asarray(st.positions_m), lev)
