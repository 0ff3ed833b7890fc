"""Extrinsic calibration between skeletons (paper §2.4, eq. 14-17).

Two sensors see the same body; its joints are paired 3-D points. The rigid transform that maps
the points of sensor B onto those of sensor A, ``p_A = R p_B + t``, is the weighted orthogonal
Procrustes solution (Haralick et al. 1989, as in the paper)::

    z̄_A = Σ w_j a_j / Σ w_j,   z̄_B = Σ w_j b_j / Σ w_j
    D    = Σ w_j (b_j - z̄_B)(a_j - z̄_A)^T / Σ w_j              (eq. 14)
    D    = U S V^T                                              (eq. 15)
    R    = V diag(1, 1, det(V U^T)) U^T                         (eq. 16)
    t    = z̄_A - R z̄_B                                          (eq. 17)

(The paper writes eq. 16 as ``U diag(1,1,det(U V^T)) V^T``, which is the same matrix for
``D`` built as ``Σ w (a - z̄_A)(b - z̄_B)^T``; with its eq. 14 as printed the transpose is needed.
The determinant term is the reflection fix: R is always a proper rotation, det +1.)

Points are accumulated over frames and the transform re-solved after every frame until it
stops changing (the paper's convergence rule). Weights are the paper's: Kinect 2 joints count
(w = 1) when Tracked in both sensors, else 0; for Azure Kinect (or a recording without states)
the median rule: per frame, the 50 % of joints whose distance to the spine base agrees best
between the two sensors get w = 1.

The same routine registers a camera to the mocap frame (:func:`register_to_reference`).
Everything here is pure: arrays in, arrays out, metres and seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from kinect_eval.alignment.timealign import match_frames, resample
from kinect_eval.errors import CalibrationError
from kinect_eval.joints import CANONICAL_JOINTS
from kinect_eval.recordings import JointCentres, SkeletonRecording

__all__ = ["CalibrationResult", "MATCHES", "SkeletonPairs", "WEIGHTINGS", "apply_transform",
    "calibrate_points", "calibrate_pooled", "calibrate_skeletons", "interpolate_frames",
    "invert_transform", "median_rule_weights", "register_centres", "register_to_reference",
    "rotation_angle", "skeleton_pairs", "weighted_procrustes"]

#: Weighting rules accepted by :func:`calibrate_skeletons` (``"auto"`` picks one).
WEIGHTINGS = ("auto", "state", "median", "all")


#: How :func:`calibrate_skeletons` pairs B's frames with A's.
MATCHES = ("interpolate", "nearest")


# --------------------------------------------------------------------------- transforms
def apply_transform(positions_m: np.ndarray, rotation: np.ndarray,
                    translation_m: np.ndarray) -> np.ndarray:
    """``R p + t`` for every point of ``positions_m`` ``(..., 3)`` (metres); NaN stays NaN."""
    p = np.asarray(positions_m, dtype=float)
    return p @ np.asarray(rotation, dtype=float).T + np.asarray(translation_m, dtype=float)


def invert_transform(rotation: np.ndarray,
                     translation_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of ``p -> R p + t``: ``(R^T, -R^T t)``."""
    r = np.asarray(rotation, dtype=float)
    return r.T.copy(), -(r.T @ np.asarray(translation_m, dtype=float))


def rotation_angle(rotation: np.ndarray) -> float:
    """Angle (radians, 0..π) of a rotation matrix ``(3, 3)``."""
    c = 0.5 * (float(np.trace(rotation)) - 1.0)
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


# --------------------------------------------------------------------------- Procrustes
@dataclass
class _Sums:
    """Sufficient statistics of weighted point pairs (shifted for numerical accuracy)."""

    shift_a: np.ndarray
    shift_b: np.ndarray
    w: float = 0.0
    sa: np.ndarray | None = None
    sb: np.ndarray | None = None
    sba: np.ndarray | None = None
    n_points: int = 0

    @classmethod
    def new(cls, shift_a: np.ndarray, shift_b: np.ndarray) -> _Sums:
        return cls(shift_a, shift_b, 0.0, np.zeros(3), np.zeros(3), np.zeros((3, 3)), 0)

    def add(self, a: np.ndarray, b: np.ndarray, w: np.ndarray) -> None:
        """Add pairs ``a``, ``b`` ``(P, 3)`` with weights ``w`` ``(P,)`` (finite, > 0)."""
        assert self.sa is not None and self.sb is not None and self.sba is not None
        da = a - self.shift_a
        db = b - self.shift_b
        self.w += float(w.sum())
        self.sa += w @ da
        self.sb += w @ db
        self.sba += (db * w[:, None]).T @ da
        self.n_points += int(w.size)

    def solve(self, min_sv_ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(R, t, singular values of D)``; CalibrationError when degenerate."""
        assert self.sa is not None and self.sb is not None and self.sba is not None
        if self.w <= 0 or self.n_points < 3:
            raise CalibrationError(
                f"need at least 3 weighted points, have {self.n_points}"
            )
        ma = self.sa / self.w
        mb = self.sb / self.w
        d = self.sba / self.w - np.outer(mb, ma)
        return _solve_d(d, ma + self.shift_a, mb + self.shift_b, min_sv_ratio)


def _solve_d(d: np.ndarray, mean_a: np.ndarray, mean_b: np.ndarray,
             min_sv_ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u, s, vt = np.linalg.svd(d)
    if not np.all(np.isfinite(s)) or s[0] <= 0 or s[1] < min_sv_ratio * s[0]:
        ratio = s[1] / s[0] if s[0] > 0 else 0.0
        raise CalibrationError(
            "rotation undetermined: the weighted points are (nearly) collinear or all "
            f"identical (singular values of D {s[0]:.3g}, {s[1]:.3g}, {s[2]:.3g}; "
            f"ratio {ratio:.2g} < {min_sv_ratio:g}); the pose or the joints used do not span "
            "a plane"
        )
    v = vt.T
    fix = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(v @ u.T)) or 1.0)])
    r = v @ fix @ u.T
    t = mean_a - r @ mean_b
    return r, t, s


def weighted_procrustes(
    points_a: np.ndarray,
    points_b: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    min_sv_ratio: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transform with ``p_A = R p_B + t`` minimising ``Σ w |a - (R b + t)|²`` (eq. 14-17).

    ``points_a``, ``points_b``: paired points ``(..., 3)`` in metres (any leading shape, e.g.
    ``(N, J, 3)``); ``weights``: ``(...)`` non-negative, default all ones. Pairs with a NaN in
    either point, or with zero weight, are ignored. Returns ``rotation`` ``(3, 3)`` (proper,
    det +1: the reflection case is fixed) and ``translation_m`` ``(3,)``.

    Raises :class:`CalibrationError` with fewer than 3 weighted points, or when they are
    collinear (second singular value of ``D`` below ``min_sv_ratio`` times the first): the
    rotation is then undetermined.
    """
    a = np.asarray(points_a, dtype=float)
    b = np.asarray(points_b, dtype=float)
    if a.shape != b.shape or a.shape[-1] != 3:
        raise ValueError(f"points must have the same shape (..., 3): {a.shape} vs {b.shape}")
    a = a.reshape(-1, 3)
    b = b.reshape(-1, 3)
    w = np.ones(a.shape[0]) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if w.shape[0] != a.shape[0]:
        raise ValueError(f"weights must have {a.shape[0]} entries, got {w.shape[0]}")
    if np.any(w < 0):
        raise ValueError("weights must be non-negative")
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1) & np.isfinite(w) & (w > 0)
    if ok.sum() < 3:
        raise CalibrationError(f"need at least 3 weighted points, have {int(ok.sum())}")
    sums = _Sums.new(a[ok].mean(axis=0), b[ok].mean(axis=0))
    sums.add(a[ok], b[ok], w[ok])
    r, t, _ = sums.solve(min_sv_ratio)
    return r, t


# --------------------------------------------------------------------------- weights
def median_rule_weights(pos_a: np.ndarray, pos_b: np.ndarray, names: Sequence[str],
                        fraction: float = 0.5) -> np.ndarray:
    """The paper's median rule for sensors without tracking states.

    ``pos_a``, ``pos_b``: ``(M, K, 3)`` matched frames of the same ``K`` canonical joints in
    each sensor's frame. Per frame, each joint's distance to the spine base is computed in both
    sensors (frame-invariant, so comparable before calibration); the ``fraction`` of joints
    (rounded up, among those seen by both) whose distances agree best get weight 1, the others
    0. The spine base itself, the anchor of the rule, cannot be checked this way (its distance
    is 0 in both) and gets weight 0: a frame whose spine base is off would otherwise bring a
    wrong point with full weight. Returns ``(M, K)``.
    """
    names = list(names)
    if "spine_base" not in names:
        raise CalibrationError("the median weighting rule needs the spine base in both sensors")
    i0 = names.index("spine_base")
    da = np.linalg.norm(pos_a - pos_a[:, i0 : i0 + 1], axis=2)
    db = np.linalg.norm(pos_b - pos_b[:, i0 : i0 + 1], axis=2)
    err = np.abs(da - db)  # NaN where either is missing (or the spine base is)
    err[:, i0] = np.nan  # the rule's anchor is not a candidate: it cannot be checked
    w = np.zeros(err.shape)
    for m in range(err.shape[0]):
        seen = np.flatnonzero(np.isfinite(err[m]))
        if seen.size == 0:
            continue
        keep = int(np.ceil(fraction * seen.size))
        best = seen[np.argsort(err[m, seen], kind="stable")[:keep]]
        w[m, best] = 1.0
    return w


# --------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Transform of sensor B into sensor A's frame: ``p_A = R p_B + t``.

    rotation : ``(3, 3)`` proper rotation.
    translation_m : ``(3,)`` metres.
    residual_mm : median distance, mm, between A's joints and B's transformed joints over every
        joint seen by both in the frames used (weighted or not).
    frames_used : matched frames that contributed points (at least 3 weighted).
    converged : True when, by the end, the transform had stopped changing: rotation change
        (rad) and translation change (m) after each added frame below ``tol`` for ``window``
        frames in a row, up to the last frame used.
    converged_after_frames : number of frames accumulated when that final stable run began
        (``None`` when not converged).
    history : ``(S, 3)`` per re-solve: frames accumulated, rotation change (rad), translation
        change (m) from the previous solve.
    weighting : the weighting rule used (``"state"``, ``"median"`` or ``"all"``).
    joints : the canonical joints paired.
    residual_weighted_mm : the same median over the weighted points only.
    frames_matched : frames of A that found a frame of B within ``max_dt_s``.
    singular_values : of the final ``D`` (m²), for conditioning.
    points_used : weighted joint pairs in the final solve.
    """

    rotation: np.ndarray
    translation_m: np.ndarray
    residual_mm: float
    frames_used: int
    converged: bool
    converged_after_frames: int | None
    history: np.ndarray
    weighting: str = ""
    joints: tuple[str, ...] = ()
    residual_weighted_mm: float = float("nan")
    frames_matched: int = 0
    singular_values: np.ndarray | None = None
    points_used: int = 0

    def apply(self, positions_m: np.ndarray) -> np.ndarray:
        """B-frame points ``(..., 3)`` expressed in A's frame."""
        return apply_transform(positions_m, self.rotation, self.translation_m)

    def inverse(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` of the inverse transform (A into B)."""
        return invert_transform(self.rotation, self.translation_m)

    def as_json_dict(self) -> dict[str, object]:
        """The ``kinect-eval calibrate --json`` document (exactly these keys)."""
        return {
            "rotation": [[float(x) for x in row] for row in self.rotation],
            "translation_m": [float(x) for x in self.translation_m],
            "residual_mm": float(self.residual_mm),
            "frames_used": int(self.frames_used),
            "converged": bool(self.converged),
        }


# --------------------------------------------------------------------------- core
def calibrate_points(
    pos_a: np.ndarray,
    pos_b: np.ndarray,
    weights: np.ndarray,
    *,
    tol: float = 1e-3,
    window: int = 30,
    min_frames: int = 10,
    min_sv_ratio: float = 1e-3,
    stop_when_converged: bool = False,
    reject_k: float | None = 3.0,
    reject_floor_m: float = 0.01,
    weighting: str = "",
    joints: Sequence[str] = (),
    frames_matched: int | None = None,
) -> CalibrationResult:
    """Accumulating weighted Procrustes over matched frames.

    ``pos_a``, ``pos_b``: ``(M, K, 3)`` the same joints in matched frames, metres, each in its
    sensor's frame; ``weights``: ``(M, K)`` (0 ignores a pair). Frames are added in order; the
    transform is re-solved after each frame with at least 3 weighted points, and its change
    (rotation angle in rad, translation in m) compared with ``tol``. Convergence means the
    change stayed below ``tol`` for ``window`` consecutive frames up to the last one used
    (with ``stop_when_converged`` accumulation stops there, as in the paper's on-line use;
    by default every frame is used and the convergence point is reported).

    Outlier rejection (an addition to the paper, off with ``reject_k=None``): after a pass,
    weighted pairs whose distance after alignment exceeds ``max(reject_k × median,
    reject_floor_m)`` get weight 0 and the accumulation is run again (at most 3 times, until
    the set of pairs stops changing). It removes the joints the weighting rule let through
    although they are grossly wrong (for the median rule: a frame whose spine base is off).

    Raises :class:`CalibrationError` when fewer than ``min_frames`` frames have 3 weighted
    points, or when the accumulated points leave the rotation undetermined.
    """
    a = np.asarray(pos_a, dtype=float)
    b = np.asarray(pos_b, dtype=float)
    w = np.asarray(weights, dtype=float)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3 or w.shape != a.shape[:2]:
        raise ValueError(f"shapes must be (M, K, 3), (M, K, 3), (M, K): {a.shape}, {b.shape}, "
                         f"{w.shape}")
    ok = np.isfinite(a).all(axis=2) & np.isfinite(b).all(axis=2) & np.isfinite(w) & (w > 0)
    w = np.where(ok, w, 0.0)
    fit = _accumulate(a, b, w, tol, window, min_frames, min_sv_ratio, stop_when_converged)
    if reject_k is not None:
        for _ in range(3):
            used_idx = fit.frames
            dist = np.linalg.norm(a[used_idx] - apply_transform(b[used_idx], fit.r, fit.t),
                                  axis=2)
            wu = w[used_idx] > 0
            limit = max(reject_k * float(np.median(dist[wu])), reject_floor_m)
            drop = wu & (dist > limit)
            if not drop.any():
                break
            w2 = w.copy()
            sub = w2[used_idx]
            sub[drop] = 0.0
            w2[used_idx] = sub
            try:
                fit2 = _accumulate(a, b, w2, tol, window, min_frames, min_sv_ratio,
                                   stop_when_converged)
            except CalibrationError:
                break  # rejection would leave too little: keep the unrejected fit
            w, fit = w2, fit2
    used_idx = fit.frames
    dist = np.linalg.norm(a[used_idx] - apply_transform(b[used_idx], fit.r, fit.t), axis=2)
    seen = np.isfinite(dist)
    resid = float(np.median(dist[seen])) * 1e3 if seen.any() else float("nan")
    wsel = w[used_idx] > 0
    resid_w = float(np.median(dist[wsel])) * 1e3 if wsel.any() else float("nan")
    return CalibrationResult(
        rotation=fit.r,
        translation_m=fit.t,
        residual_mm=resid,
        frames_used=int(used_idx.size),
        converged=fit.converged,
        converged_after_frames=fit.converged_after,
        history=fit.history,
        weighting=weighting,
        joints=tuple(joints),
        residual_weighted_mm=resid_w,
        frames_matched=int(a.shape[0] if frames_matched is None else frames_matched),
        singular_values=fit.s,
        points_used=int(wsel.sum()),
    )


@dataclass(frozen=True, eq=False)
class _Fit:
    r: np.ndarray
    t: np.ndarray
    s: np.ndarray
    frames: np.ndarray  # indices of the frames used, in order
    history: np.ndarray
    converged: bool
    converged_after: int | None


def _accumulate(a: np.ndarray, b: np.ndarray, w: np.ndarray, tol: float, window: int,
                min_frames: int, min_sv_ratio: float, stop_when_converged: bool) -> _Fit:
    """Add the usable frames in order, re-solving after each one.

    Vectorised over frames (prefix sums of the per-frame statistics, one stacked SVD): the
    same transforms as adding each frame to :class:`_Sums` and solving, without a Python
    loop of small linear-algebra calls per frame (linear time, ~50× faster on long trials).
    """
    ok = w > 0
    good_frames = np.flatnonzero(ok.sum(axis=1) >= 3)
    if good_frames.size < max(1, min_frames):
        raise CalibrationError(
            f"too few usable frames: {good_frames.size} matched frame(s) with at least 3 "
            f"weighted joints seen by both sensors, need {max(1, min_frames)}"
        )
    first = good_frames[0]
    shift_a = a[first][ok[first]].mean(axis=0)
    shift_b = b[first][ok[first]].mean(axis=0)
    sel = ok[good_frames]
    wg = np.where(sel, w[good_frames], 0.0)
    da = np.where(sel[..., None], a[good_frames] - shift_a, 0.0)
    db = np.where(sel[..., None], b[good_frames] - shift_b, 0.0)
    cw = np.cumsum(wg.sum(axis=1))
    ma = np.cumsum(np.einsum("mk,mki->mi", wg, da), axis=0) / cw[:, None]
    mb = np.cumsum(np.einsum("mk,mki->mi", wg, db), axis=0) / cw[:, None]
    d = (np.cumsum(np.einsum("mk,mki,mkj->mij", wg, db, da), axis=0) / cw[:, None, None]
         - mb[:, :, None] * ma[:, None, :])
    u, s, vt = np.linalg.svd(d)
    valid = np.isfinite(s).all(axis=1) & (s[:, 0] > 0) & ~(s[:, 1] < min_sv_ratio * s[:, 0])
    v = np.swapaxes(vt, 1, 2)
    sign = np.sign(np.linalg.det(v @ np.swapaxes(u, 1, 2)))
    sign[sign == 0] = 1.0
    v[:, :, 2] *= sign[:, None]
    r_all = v @ np.swapaxes(u, 1, 2)
    t_all = (ma + shift_a) - np.einsum("mij,mj->mi", r_all, mb + shift_b)
    # change from the previous prefix's transform (rotation angle, translation)
    cos = 0.5 * ((r_all[:-1] * r_all[1:]).sum(axis=(1, 2)) - 1.0)
    dang = np.concatenate([[np.nan], np.arccos(np.clip(cos, -1.0, 1.0))])
    dtr = np.concatenate([[np.nan], np.linalg.norm(np.diff(t_all, axis=0), axis=1)])
    history: list[tuple[float, float, float]] = []
    run = 0
    run_start: int | None = None
    used = 0
    prev_ok = False
    n = int(good_frames.size)
    valid_l = valid.tolist()
    small = ((dang < tol) & (dtr < tol)).tolist()
    for i in range(n):
        used = i + 1
        if not valid_l[i]:
            prev_ok = False
            run, run_start = 0, None
            continue
        if prev_ok:
            history.append((float(used), float(dang[i]), float(dtr[i])))
            if small[i]:
                if run == 0:
                    run_start = used - 1
                run += 1
            else:
                run, run_start = 0, None
            if stop_when_converged and run >= window:
                break
        prev_ok = True
    last = used - 1
    # the transform reported: solved again from the accumulated statistics (raises the
    # degenerate-geometry error when the last prefix leaves the rotation undetermined)
    r, t, s_last = _solve_d(d[last], ma[last] + shift_a, mb[last] + shift_b, min_sv_ratio)
    converged = run >= window
    return _Fit(
        r=r, t=t, s=np.asarray(s_last, dtype=float), frames=good_frames[:used],
        history=np.array(history, dtype=float).reshape(-1, 3), converged=bool(converged),
        converged_after=int(run_start) if converged and run_start is not None else None,
    )


def _common_joints(rec_a: SkeletonRecording, rec_b: SkeletonRecording | None,
                   names_a: Sequence[str] | None, joints: Sequence[str] | None) -> list[str]:
    cand = list(joints) if joints is not None else list(CANONICAL_JOINTS)
    out = []
    for j in cand:
        in_a = rec_a.layout.canonical_index(j) is not None
        in_b = (j in names_a) if names_a is not None else (
            rec_b is not None and rec_b.layout.canonical_index(j) is not None)
        if in_a and in_b:
            out.append(j)
    return out


def _choose_weighting(weighting: str, state_ok: bool) -> str:
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    if weighting == "auto":
        return "state" if state_ok else "median"
    if weighting == "state" and not state_ok:
        raise CalibrationError(
            "tracking-state weighting needs Kinect 2 recordings with tracking states"
        )
    return weighting


def _weights(rule: str, pa: np.ndarray, pb: np.ndarray, names: list[str],
             tracked_a: np.ndarray | None, tracked_b: np.ndarray | None) -> np.ndarray:
    finite = np.isfinite(pa).all(axis=2) & np.isfinite(pb).all(axis=2)
    if rule == "state":
        w = finite.copy()
        if tracked_a is not None:
            w &= tracked_a
        if tracked_b is not None:
            w &= tracked_b
        return w.astype(float)
    if rule == "median":
        return median_rule_weights(pa, pb, names)
    return finite.astype(float)


def _is_kinect2_with_state(rec: SkeletonRecording) -> bool:
    return rec.sensor_model == "kinect2" and rec.has_state and rec.layout.state_kind != "none"


def interpolate_frames(
    time_s: np.ndarray,
    positions_m: np.ndarray,
    tracked: np.ndarray,
    query_s: np.ndarray,
    *,
    max_gap_s: float,
    end_tol_s: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A skeleton ``(N, K, 3)`` stamped ``time_s`` linearly interpolated at ``query_s``.

    Returns ``(positions (M, K, 3), tracked (M, K), inside (M,))``: a query is inside when it
    lies within the recorded span (``end_tol_s`` of slack at the ends, for float stamps) and
    its two bracketing frames are at most ``max_gap_s`` apart (lost frames are never
    bridged); a joint is NaN when either bracketing sample is, and tracked only when both
    are. A query on a frame takes that frame.
    """
    t = np.asarray(time_s, dtype=float)
    p = np.asarray(positions_m, dtype=float)
    trk = np.asarray(tracked, dtype=bool)
    q = np.asarray(query_s, dtype=float)
    m = q.size
    out = np.full((m,) + p.shape[1:], np.nan)
    tr_out = np.zeros((m,) + trk.shape[1:], dtype=bool)
    if t.size < 2 or m == 0:
        return out, tr_out, np.zeros(m, dtype=bool)
    qc = np.where((q < t[0]) & (q >= t[0] - end_tol_s), t[0], q)
    qc = np.where((qc > t[-1]) & (qc <= t[-1] + end_tol_s), t[-1], qc)
    i0 = np.clip(np.searchsorted(t, qc, side="right") - 1, 0, t.size - 2)
    i1 = i0 + 1
    frac = (qc - t[i0]) / (t[i1] - t[i0])
    inside = (qc >= t[0]) & (qc <= t[-1]) & ((t[i1] - t[i0]) <= max_gap_s + 1e-12)
    # exactly on a frame: that frame alone (its neighbour may be missing)
    on0, on1 = frac <= 0.0, frac >= 1.0
    inside |= ((qc >= t[0]) & (qc <= t[-1])) & (on0 | on1)
    f = frac[:, None, None]
    lerp = (1.0 - f) * p[i0] + f * p[i1]
    pos = np.where(on0[:, None, None], p[i0], np.where(on1[:, None, None], p[i1], lerp))
    trk_q = np.where(on0[:, None], trk[i0], np.where(on1[:, None], trk[i1],
                                                     trk[i0] & trk[i1]))
    out[inside] = pos[inside]
    tr_out[inside] = trk_q[inside]
    return out, tr_out, inside


def calibrate_skeletons(
    rec_a: SkeletonRecording,
    rec_b: SkeletonRecording,
    *,
    time_offset_b_s: float = 0.0,
    max_dt_s: float = 0.02,
    joints: Sequence[str] | None = None,
    tol: float = 1e-3,
    window: int = 30,
    min_frames: int = 10,
    weighting: str = "auto",
    min_sv_ratio: float = 1e-3,
    stop_when_converged: bool = False,
    reject_k: float | None = 3.0,
    match: str = "interpolate",
    max_gap_periods: float = 2.5,
) -> CalibrationResult:
    """Calibrate camera B to camera A from their skeletons: ``p_A = R p_B + t``.

    Frames are matched in time: B's sample stamped ``t_B`` happened at A's time
    ``t_B - time_offset_b_s`` (B clock minus A clock). With ``match="interpolate"`` (default)
    B's joints are linearly interpolated at each frame of A (:func:`interpolate_frames`: a
    joint only between two samples of B at most ``max_gap_periods`` frame periods apart, its
    tracking state the worse of the two), so that a sub-frame offset counts; with
    ``"nearest"`` each frame of A takes the nearest frame of B within ``max_dt_s`` seconds
    (one-to-one). The joints paired are ``joints`` (canonical
    names, default every canonical joint both layouts map). Weights (``weighting="auto"``):
    the tracking state when both are Kinect 2 recordings with states (w = 1 when Tracked in
    both), else the median rule (:func:`median_rule_weights`); ``"all"`` weighs every joint seen
    by both. See :func:`calibrate_points` for ``tol``, ``window``, ``min_frames``,
    ``reject_k`` (outlier rejection after the weighted fit; None for the paper's rule alone).

    Raises :class:`CalibrationError` for recordings with no common joint, too few matched
    frames, or a geometry (e.g. a static pose with collinear joints) that leaves the rotation
    undetermined.
    """
    pairs = skeleton_pairs(rec_a, rec_b, time_offset_b_s=time_offset_b_s, max_dt_s=max_dt_s,
                           joints=joints, min_frames=min_frames, weighting=weighting,
                           match=match, max_gap_periods=max_gap_periods)
    return calibrate_points(
        pairs.pos_a_m, pairs.pos_b_m, pairs.weights, tol=tol, window=window,
        min_frames=min_frames, min_sv_ratio=min_sv_ratio,
        stop_when_converged=stop_when_converged, reject_k=reject_k, weighting=pairs.weighting,
        joints=pairs.joints, frames_matched=pairs.n_frames,
    )


@dataclass(frozen=True)
class SkeletonPairs:
    """The matched joint pairs of two skeleton recordings, ready for Procrustes.

    ``pos_a_m``, ``pos_b_m``: ``(M, K, 3)`` metres, each in its camera's frame (A's
    matched frames, B interpolated or nearest); ``weights`` ``(M, K)``; ``joints`` the K
    canonical joints; ``weighting`` the rule that gave the weights.
    """

    pos_a_m: np.ndarray
    pos_b_m: np.ndarray
    weights: np.ndarray
    joints: tuple[str, ...]
    weighting: str

    @property
    def n_frames(self) -> int:
        return int(self.pos_a_m.shape[0])

    def compact(self) -> SkeletonPairs:
        """The same pairs in float32 (half the memory, ~1e-7 m rounding): what a session's
        first pass keeps of every trial for :func:`calibrate_pooled`."""
        return SkeletonPairs(pos_a_m=self.pos_a_m.astype(np.float32),
                             pos_b_m=self.pos_b_m.astype(np.float32),
                             weights=self.weights.astype(np.float32), joints=self.joints,
                             weighting=self.weighting)


def skeleton_pairs(
    rec_a: SkeletonRecording,
    rec_b: SkeletonRecording,
    *,
    time_offset_b_s: float = 0.0,
    max_dt_s: float = 0.02,
    joints: Sequence[str] | None = None,
    min_frames: int = 10,
    weighting: str = "auto",
    match: str = "interpolate",
    max_gap_periods: float = 2.5,
) -> SkeletonPairs:
    """The frames and joint pairs :func:`calibrate_skeletons` solves on (same arguments)."""
    names = _common_joints(rec_a, rec_b, None, joints)
    if len(names) < 3:
        raise CalibrationError(
            f"the two recordings share {len(names)} joint(s) ({', '.join(names) or 'none'}); "
            "need at least 3"
        )
    if match not in MATCHES:
        raise ValueError(f"match must be one of {MATCHES}, got {match!r}")
    ta = np.asarray(rec_a.time_s, dtype=float)
    tb = np.asarray(rec_b.time_s, dtype=float) - float(time_offset_b_s)
    if match == "nearest":
        idx, _ = match_frames(ta, tb, max_dt_s, one_to_one=True)
        ia = np.flatnonzero(idx >= 0)
        ib = idx[ia]
        pb = rec_b.canonical(names)[ib]
        tracked_b = rec_b.canonical_tracked(names)[ib]
        how = f"have a frame of B within {max_dt_s * 1e3:.0f} ms"
    else:
        pb_all, tracked_all, ok = interpolate_frames(
            tb, rec_b.canonical(names), rec_b.canonical_tracked(names), ta,
            max_gap_s=max_gap_periods * float(np.median(np.diff(tb))) if tb.size > 1 else 0.0)
        ia = np.flatnonzero(ok)
        pb, tracked_b = pb_all[ia], tracked_all[ia]
        how = "fall inside B's frames (no lost-frame gap bridged)"
    if ia.size < max(1, min_frames):
        raise CalibrationError(
            f"too few matched frames: {ia.size} frame(s) of A {how} (time offset of B "
            f"{time_offset_b_s:+.3f} s), need {max(1, min_frames)}; A spans {_span(ta)}, "
            f"B (shifted) spans {_span(tb)}"
        )
    pa = rec_a.canonical(names)[ia]
    state_ok = _is_kinect2_with_state(rec_a) and _is_kinect2_with_state(rec_b)
    rule = _choose_weighting(weighting, state_ok)
    w = _weights(rule, pa, pb, names, rec_a.canonical_tracked(names)[ia], tracked_b)
    return SkeletonPairs(pos_a_m=pa, pos_b_m=pb, weights=w, joints=tuple(names),
                         weighting=rule)


def calibrate_pooled(pairs: Sequence[SkeletonPairs], *, tol: float = 1e-3, window: int = 30,
                     min_frames: int = 10, reject_k: float | None = 3.0) -> CalibrationResult:
    """One camera-to-camera calibration from the matched pairs of several recordings of the
    same two static cameras (e.g. every trial of a session): their frames are pooled, in
    order, into one accumulating weighted Procrustes (:func:`calibrate_points`)."""
    if not pairs:
        raise CalibrationError("no recordings to calibrate from")
    joints = pairs[0].joints
    if any(p.joints != joints for p in pairs):
        raise CalibrationError("the recordings to pool pair different joints")
    pa = np.concatenate([p.pos_a_m for p in pairs]).astype(float)
    pb = np.concatenate([p.pos_b_m for p in pairs]).astype(float)
    w = np.concatenate([p.weights for p in pairs]).astype(float)
    return calibrate_points(pa, pb, w, tol=tol, window=window, min_frames=min_frames,
                            reject_k=reject_k, weighting=pairs[0].weighting, joints=joints,
                            frames_matched=int(pa.shape[0]))


def register_to_reference(
    rec: SkeletonRecording,
    reference: JointCentres,
    *,
    time_offset_s: float = 0.0,
    joints: Sequence[str] | None = None,
    tol: float = 1e-3,
    window: int = 30,
    min_frames: int = 10,
    weighting: str = "auto",
    min_sv_ratio: float = 1e-3,
    stop_when_converged: bool = False,
    reject_k: float | None = 3.0,
) -> CalibrationResult:
    """Register a camera to the mocap frame: ``p_mocap = R p_cam + t``.

    The reference joint centres are resampled (:func:`kinect_eval.alignment.timealign.resample`, no
    extrapolation, no bridging of gaps) onto the camera's stamps mapped to the mocap clock,
    ``t_cam - time_offset_s``; then the same accumulating weighted Procrustes as
    :func:`calibrate_skeletons` runs with A = mocap, B = camera. ``weighting="auto"``: the
    camera's tracking state for a Kinect 2 with states (mocap joints count wherever present),
    else the median rule.
    """
    names = _common_joints(rec, None, reference.names, joints)
    if len(names) < 3:
        raise CalibrationError(
            f"the camera and the reference share {len(names)} joint(s) "
            f"({', '.join(names) or 'none'}); need at least 3"
        )
    t_ref = np.asarray(rec.time_s, dtype=float) - float(time_offset_s)
    ref = resample(reference, t_ref)
    pa = ref.select(names)
    pb = rec.canonical(names)
    covered = np.isfinite(pa).all(axis=2).any(axis=1)
    if covered.sum() < max(1, min_frames):
        raise CalibrationError(
            f"too few camera frames within the reference's time span: {int(covered.sum())} "
            f"(time offset {time_offset_s:+.3f} s; reference spans "
            f"{_span(np.asarray(reference.time_s))}, camera (shifted) spans {_span(t_ref)}), "
            f"need {max(1, min_frames)}"
        )
    rule = _choose_weighting(weighting, _is_kinect2_with_state(rec))
    w = _weights(rule, pa, pb, names, None, rec.canonical_tracked(names))
    return calibrate_points(
        pa[covered], pb[covered], w[covered], tol=tol, window=window, min_frames=min_frames,
        min_sv_ratio=min_sv_ratio, stop_when_converged=stop_when_converged, reject_k=reject_k,
        weighting=rule, joints=names, frames_matched=int(covered.sum()),
    )


def register_centres(
    positions_m: np.ndarray,
    names: Sequence[str],
    reference_m: np.ndarray,
    reference_names: Sequence[str],
    *,
    tol: float = 1e-3,
    window: int = 30,
    min_frames: int = 10,
    reject_k: float | None = 3.0,
) -> CalibrationResult:
    """Register joint centres that carry no tracking state (a fused skeleton) to the mocap
    frame: ``p_mocap = R p + t``.

    ``positions_m`` ``(N, J, 3)`` (``names``) and ``reference_m`` ``(N, K, 3)``
    (``reference_names``) are already matched frame by frame (the reference resampled onto
    the skeleton's instants). Every canonical joint both have counts with weight 1 where both
    are finite (weighting ``"all"``); the same accumulating Procrustes with outlier rejection
    as :func:`register_to_reference`.
    """
    names = list(names)
    ref_names = list(reference_names)
    common = [j for j in CANONICAL_JOINTS if j in names and j in ref_names]
    if len(common) < 3:
        raise CalibrationError(
            f"the skeleton and the reference share {len(common)} joint(s); need at least 3")
    pb = np.asarray(positions_m, dtype=float)[:, [names.index(j) for j in common]]
    pa = np.asarray(reference_m, dtype=float)[:, [ref_names.index(j) for j in common]]
    w = _weights("all", pa, pb, common, None, None)
    covered = w.any(axis=1)
    if covered.sum() < max(1, min_frames):
        raise CalibrationError(
            f"too few frames with the skeleton and the reference both present: "
            f"{int(covered.sum())}, need {max(1, min_frames)}")
    return calibrate_points(
        pa[covered], pb[covered], w[covered], tol=tol, window=window, min_frames=min_frames,
        reject_k=reject_k, weighting="all", joints=common, frames_matched=int(covered.sum()))


def _span(t: np.ndarray) -> str:
    if t.size == 0:
        return "nothing"
    return f"{t[0]:.3f}..{t[-1]:.3f} s"
