"""Extended Kalman filter steps as pure functions on arrays (paper eq. 2-6), the filter loop
over a whole trial (:func:`batch_filter`, with per-frame hooks), and the Rauch-Tung-Striebel
backward pass.

Textbook names: state ``x`` ``(n,)``, covariance ``P`` ``(n, n)``, state transition ``F``,
process noise ``Q``, measurement Jacobian ``H`` ``(m, n)``, measurement noise ``R`` (diagonal,
given as its diagonal ``r`` ``(m,)``), gain ``K`` ``(n, m)``. The covariance update is the
Joseph form ``P = (I - K H) P (I - K H)^T + K R K^T``, symmetric positive definite by
construction for any gain (and symmetrised against rounding).

:func:`batch_filter` runs, by default, the same update in the *whitened information form*
(:func:`information_update`): with ``P = L L^T`` (Cholesky) and ``W = R^-1``, the posterior is
``P+ = L (I + L^T H^T W H L)^-1 L^T``: a ``(n, n)`` system instead of the ``(m, m)`` innovation
covariance, missing rows are just ``W = 0`` (no row selection), and every sensor's NIS follows
from the same factors (Woodbury). It is algebraically equal to the Joseph form
(``tests/test_ekf.py`` checks both against a textbook Joseph update written in the test);
``batch_filter(..., form="joseph")`` runs :func:`update` instead.

None of these functions modifies its inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy.linalg import lapack

from kinect_eval.errors import FusionError
from kinect_eval.fusion import kernels

__all__ = ["FilterHook", "FilterOutput", "Frame", "MeasurementFunction", "PackedCovariances",
           "batch_filter",
           "combine", "information_update", "kalman_gain",
           "ou_velocity_discretisation", "predict", "project_bounds", "rts_smooth", "solve_spd",
           "update", "whiten"]


def predict(
    x: np.ndarray, P: np.ndarray, Q: np.ndarray, F: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Prediction (eq. 2-3): ``x = F x``, ``P = F P F^T + Q``.

    ``Q`` is ``(n, n)`` or its diagonal ``(n,)``; ``F`` ``(n, n)`` or None for the identity
    (the paper's random walk, F = I).
    """
    if F is None:
        xp = np.array(x, dtype=float, copy=True)
        Pp = np.array(P, dtype=float, copy=True)
    else:
        xp = F @ x
        Pp = F @ P @ F.T
    if Q.ndim == 1:
        Pp.reshape(-1)[:: Pp.shape[0] + 1] += Q
    else:
        Pp += Q
    return xp, Pp


def ou_velocity_discretisation(
    dt: float, tau: float, q_position: np.ndarray, q_velocity: np.ndarray
) -> tuple[float, float, np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation of the damped constant-velocity model, per coordinate.

    Continuous model: ``dx = v dt + dW_x``, ``dv = -v/tau dt + dW_v`` (an Ornstein-Uhlenbeck
    velocity), white-noise spectral densities ``q_position`` and ``q_velocity``. Over a step
    ``dt``, with ``e = exp(-dt/tau)``::

        F = [[1, tau (1 - e)], [0, e]]
        Q11 = q_x dt + q_v tau^2 (dt - 2 tau (1 - e) + tau (1 - e^2) / 2)
        Q12 = q_v tau^2 (1 - e)^2 / 2
        Q22 = q_v tau (1 - e^2) / 2

    (``Q = int_0^dt e^{A s} Qc e^{A^T s} ds``; tested against Van Loan's matrix exponential).
    Returns ``F12, F22`` (scalars) and ``Q11, Q12, Q22`` (arrays like ``q_velocity``).
    """
    one_e = -math.expm1(-dt / tau)  # 1 - e, accurate for small dt
    one_e2 = -math.expm1(-2.0 * dt / tau)  # 1 - e^2
    qv = np.asarray(q_velocity, dtype=float)
    q11 = np.asarray(q_position, float) + 0.0 * qv
    q11 = q11 * dt + qv * tau ** 2 * (dt - 2.0 * tau * one_e + 0.5 * tau * one_e2)
    q12 = qv * (0.5 * tau ** 2 * one_e ** 2)
    q22 = qv * (0.5 * tau * one_e2)
    return tau * one_e, 1.0 - one_e, q11, q12, q22


def solve_spd(S: np.ndarray, B: np.ndarray, what: str = "innovation covariance") -> np.ndarray:
    """``S^-1 B`` for a symmetric positive definite ``S`` (Cholesky, LAPACK dposv).

    No fallback: in this filter ``S`` is ``H P H^T + R`` with ``R > 0`` and ``P`` positive
    semi-definite by construction (Joseph form, projection by conditioning), or ``P + Q`` with
    ``Q > 0``; a Cholesky failure therefore means a broken covariance (or a non-finite input),
    and raises :class:`FusionError` instead of hiding it behind a least-squares solve.
    """
    _, sol, info = lapack.dposv(S, B, lower=1)
    if info != 0:
        raise FusionError(
            f"{what} is not positive definite (Cholesky failed at column {info}; "
            f"{'non-finite values' if not np.isfinite(S).all() else 'indefinite matrix'})"
        )
    return np.asarray(sol)


def update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    H: np.ndarray,
    r: np.ndarray,
    *,
    PHt: np.ndarray | None = None,
    HPHt: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Measurement update (eq. 4-6) with a diagonal ``R`` and the Joseph form.

    Parameters
    ----------
    x, P : prior state ``(n,)`` and covariance ``(n, n)``.
    y : innovation ``z - h(x)`` ``(m,)``.
    H : ``(m, n)`` measurement Jacobian at ``x``.
    r : ``(m,)`` diagonal of ``R`` (variances, > 0).
    PHt : optional precomputed ``P H^T`` ``(n, m)``.
    HPHt : optional precomputed ``H P H^T`` ``(m, m)`` (not modified).

    Returns
    -------
    x, P : posterior state and covariance (new arrays).
    nis : normalised innovation squared ``y^T S^-1 y`` (chi-square with m degrees of freedom
        when the filter is consistent).
    """
    n = x.shape[0]
    m = y.shape[0]
    if PHt is None:
        PHt = P @ H.T
    S = H @ PHt if HPHt is None else np.array(HPHt, copy=True)  # (m, m)
    S.reshape(-1)[:: m + 1] += r
    rhs = np.empty((m, n + 1))
    rhs[:, :n] = PHt.T
    rhs[:, n] = y
    sol = solve_spd(S, rhs)  # S^-1 [H P, y]
    K = sol[:, :n].T  # P H^T S^-1, (n, m)
    Siy = sol[:, n]
    x_new = x + PHt @ Siy
    nis = float(y @ Siy)
    A = -(K @ H)  # I - K H, formed in place
    A.reshape(-1)[:: n + 1] += 1.0
    P_new = A @ P @ A.T + (K * r) @ K.T
    P_new += P_new.T
    P_new *= 0.5
    return x_new, P_new, nis


def information_update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    H: np.ndarray,
    w: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Measurement update in the whitened information form, equal to :func:`update`.

    With ``P = L L^T`` (Cholesky), ``W = diag(w) = R^-1`` and ``Hw = H L``::

        P+ = (P^-1 + H^T W H)^-1 = L G^-1 L^T,          G = I + Hw^T W Hw
        x+ = x + P+ H^T W y      = x + L G^-1 u,          u = Hw^T W y
        NIS = y^T (H P H^T + R)^-1 y = y^T W y - u^T G^-1 u        (Woodbury)

    so the only systems are ``(n_h, n_h)`` and a row with ``w = 0`` simply does not count: no
    row selection. ``P+ = Y Y^T`` with ``Y = L C^-T`` (``C C^T = G``) is symmetric positive
    semi-definite by construction, like the Joseph form. Computed by the compiled
    :func:`kinect_eval.fusion.kernels.update_frame` (which :func:`batch_filter` calls with each
    sensor's NIS too).

    Parameters
    ----------
    x, P : prior state ``(n,)`` and covariance ``(n, n)`` (positive definite).
    y : ``(m,)`` innovation ``z - h(x)``; any finite value where ``w`` is 0.
    H : ``(m, n_h)`` Jacobian with respect to the leading ``n_h <= n`` states (the others do
        not enter ``h``; ``(m, n)`` is the usual case).
    w : ``(m,)`` information, the diagonal of ``R^-1`` (>= 0; 0 = no row).

    Returns
    -------
    x, P : posterior state and covariance (new arrays).
    nis : normalised innovation squared ``y^T S^-1 y`` over the rows with ``w > 0``.

    Raises :class:`FusionError` when ``P`` is not positive definite (the Joseph form, which
    accepts a semi-definite ``P``, is the fallback of :func:`batch_filter`).
    """
    f = _f64
    m, nh = H.shape
    none = np.empty((0, m))
    status, x_new, P_new, nis, _, _ = kernels.update_frame(
        f(x), f(P), f(H), np.zeros(m), f(y), f(w), none, none, _NO_FACTOR, np.empty((m, nh)))
    _raise_status(status)
    return x_new, P_new, float(nis)


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


_NO_FACTOR = np.empty((0, 0))


def _raise_status(status: int) -> None:
    if status == 1:
        raise FusionError("prior covariance is not positive definite")
    if status == 2:
        raise FusionError("non-finite values in the update (a NaN or infinite measurement, "
                          "Jacobian or covariance)")


def whiten(P: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``L`` (lower Cholesky factor of ``P``) and ``Hw = H L[:n_h, :n_h]``, so that
    ``H P H^T = Hw Hw^T`` (``H`` ``(m, n_h)`` of the leading states). Raises
    :class:`FusionError` when ``P`` is not positive definite."""
    info, L, Hw = kernels.whiten(_f64(P), _f64(H))
    if info != 0:
        raise FusionError(f"prior covariance is not positive definite (Cholesky column {info})")
    return L, Hw


def project_bounds(
    x: np.ndarray, P: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Keep ``x[:len(lower)]`` within bounds by estimate projection (Simon & Chia 2002).

    The violated bounds ``A`` become equality constraints: the state moves by the
    ``P``-weighted least change, ``x - P[:, A] P[A, A]^-1 (x[A] - b[A])``, so states correlated
    with a clamped one follow it (a clamped hip rotation moves the other leg angles with it,
    keeping the joint centres) instead of jumping, and the covariance is conditioned on the
    constraint, ``P - P[:, A] P[A, A]^-1 P[A, :]`` (positive semi-definite, zero in the clamped
    directions until the next prediction adds ``Q``; this keeps a smoother from undoing the
    clamp). Both come from one Cholesky factor ``C`` of ``P[A, A]`` and ``V = C^-1 P[A, :]``
    (``P[:, A] P[A, A]^-1 P[A, :] = V^T V``, exactly symmetric). A final clip guards against
    rounding and against states whose bound is violated with zero variance, or whose
    ``P[A, A]`` is only semi-definite (no Cholesky factor: the clip alone). Returns new arrays,
    or the inputs when no bound is violated. Computed by the compiled
    :func:`kinect_eval.fusion.kernels.project_bounds`.
    """
    xs, Ps = _f64(x), _f64(P)
    out, P_new = kernels.project_bounds(xs, Ps, _f64(lower), _f64(upper))
    if out is xs and P_new is Ps:
        return x, P
    return out, P_new


def kalman_gain(P: np.ndarray, H: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``K = P H^T (H P H^T + R)^-1`` (eq. 4), for tests and diagnostics."""
    S = H @ P @ H.T + np.diag(r)
    return np.asarray(solve_spd(S, H @ P).T)


class PackedCovariances:
    """``N`` symmetric ``(n, n)`` covariances kept as their upper triangles (``n(n+1)/2``
    values each, in ``dtype``): about half the memory of the full matrices. Indexing gives
    the full float64 matrix (``P[k]``, negative ``k`` too); assigning ``P[k] = M`` keeps the
    upper triangle of ``M`` (a covariance is symmetric: the lower one is its mirror).
    """

    def __init__(self, n_frames: int, n: int, dtype: Any = np.float32) -> None:
        rows, cols = np.triu_indices(n)
        # flat positions of the upper triangle and of its mirror: 1-D takes and puts are
        # about three times cheaper than 2-D fancy indexing (this runs every frame)
        self._upper = (rows * n + cols).astype(np.intp)
        self._lower = (cols * n + rows).astype(np.intp)
        self.data = np.zeros((n_frames, rows.size), dtype=dtype)
        self.n = int(n)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.data.shape[0], self.n, self.n)

    @property
    def dtype(self) -> np.dtype[Any]:
        return self.data.dtype

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def __setitem__(self, k: int, value: np.ndarray) -> None:
        self.data[k] = np.ravel(value)[self._upper]

    def __getitem__(self, k: int) -> np.ndarray:
        full = np.empty(self.n * self.n)
        full[self._upper] = self.data[k]
        full[self._lower] = self.data[k]
        return full.reshape(self.n, self.n)

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = np.stack([self[k] for k in range(len(self))]) if len(self) else np.zeros(
            self.shape)
        return out if dtype is None else out.astype(dtype)


def rts_smooth(
    x_f: np.ndarray,
    P_f: np.ndarray | PackedCovariances,
    Q: np.ndarray,
    F: np.ndarray | None = None,
    *,
    return_covariance: bool = False,
    schedule: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Rauch-Tung-Striebel backward pass over a filtered trajectory.

    Parameters
    ----------
    x_f : ``(N, n)`` filtered (posterior) states.
    P_f : ``(N, n, n)`` filtered covariances (or a :class:`PackedCovariances`).
    Q : process noise added when predicting frame k from k-1: ``(N, n)`` diagonals or
        ``(N, n, n)`` (row 0 unused).
    F : None (identity), ``(n, n)`` constant or ``(N, n, n)`` per frame (``F[k]``: k-1 -> k).
    schedule : ``(N,)`` int; when given, frame k uses ``Q[schedule[k]]`` and
        ``F[schedule[k]]`` (``(U, ...)`` tables, as :func:`batch_filter` takes them).

    Returns
    -------
    x_s : ``(N, n)`` smoothed states; P_s ``(N, n, n)`` when ``return_covariance``, else None.
    The prediction ``P_p[k+1] = F P_f[k] F^T + Q[k+1]`` is recomputed, not stored.
    """
    N, n = x_f.shape
    x_s = np.array(x_f, dtype=float, copy=True)
    P_s_all = np.array(P_f, dtype=float, copy=True) if return_covariance else None
    if N == 0:
        return x_s, P_s_all
    Ps_next = np.array(P_f[-1], dtype=float, copy=True)
    for k in range(N - 2, -1, -1):
        u = k + 1 if schedule is None else int(schedule[k + 1])
        Fk = None if F is None else (F if F.ndim == 2 else F[u])
        Pf = np.asarray(P_f[k], dtype=float)  # float64 arithmetic whatever the storage
        if Fk is None:
            FP = Pf
            x_pred = x_f[k]
        else:
            FP = Fk @ Pf
            x_pred = Fk @ x_f[k]
        Pp = FP @ Fk.T if Fk is not None else np.array(Pf, copy=True)
        Qk = Q[u]
        if Qk.ndim == 1:
            Pp.reshape(-1)[:: n + 1] += Qk
        else:
            Pp = Pp + Qk
        # C^T = P_p^-1 F P_f   (C = P_f F^T P_p^-1)
        Ct = solve_spd(Pp, FP, "RTS prediction covariance")
        C = Ct.T
        x_s[k] = x_f[k] + C @ (x_s[k + 1] - x_pred)
        Ps = Pf + C @ (Ps_next - Pp) @ Ct
        Ps += Ps.T
        Ps *= 0.5
        Ps_next = Ps
        if P_s_all is not None:
            P_s_all[k] = Ps
    return x_s, P_s_all


# --------------------------------------------------------------------------------------------
# the filter loop

class MeasurementFunction(Protocol):
    """``h`` of the filter: ``evaluate(x) -> (h, H)`` with ``h`` ``(m,)`` and ``H = dh/dx``
    ``(m, n_h)`` at ``x`` ``(n_h,)``, the leading ``n_h`` entries of the state (the other
    states, e.g. velocities, do not enter ``h``). The arrays may be work buffers that the next
    call overwrites (:class:`kinect_eval.fusion.kinematics.Kinematics` is one)."""

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class FilterHook(Protocol):
    """Per-frame hooks of :func:`batch_filter` (both methods optional; see :class:`Frame`).

    ``before_update(frame)`` runs after the prediction and the evaluation of ``h`` and ``H``,
    before the gate and the combination of the sensors: it may change ``frame.z`` and
    ``frame.info`` (``(S, m)``, this frame's per-sensor measurements and information 1/R)
    in place, e.g. exchange a swapped limb chain or rescale R from the innovations.
    ``after_update(frame)`` runs after the update and the projection, with ``frame.x_post``,
    ``frame.P_post`` and ``frame.info_used`` (the information that went into the update,
    after the gate) set, e.g. to learn an adaptive R from this frame's innovations.
    """

    def before_update(self, frame: Frame) -> None: ...

    def after_update(self, frame: Frame) -> None: ...


class Frame:
    """What a hook sees of one frame (one object, reused for every frame of a run: copy what
    you keep). Arrays are ``(S, m)`` per sensor, ``m = 3 J`` rows (joint ``j`` = rows
    ``3j:3j+3``).

    Attributes
    ----------
    k : frame index.
    x, P : prior (predicted) state ``(n,)`` and covariance ``(n, n)`` (read only).
    h, H : prediction ``h(x)`` ``(m,)`` and Jacobian ``(m, n)`` at the prior (read only).
    z : ``(S, m)`` this frame's measurements per sensor (writable; 0 where absent).
    info : ``(S, m)`` their information, the diagonal of ``R_s^-1`` (writable; 0 = no
        measurement). Set a row to 0 to drop it.
    gated : ``(S, J)`` bool, joints the gate removed this frame (after ``before_update``).
    info_used, x_post, P_post : set for ``after_update``: the information used (after the
        gate) and the posterior (read only).
    """

    def __init__(self, n_sensors: int, m: int) -> None:
        self.k = -1
        self.x = np.zeros(0)
        self.P = np.zeros((0, 0))
        self.h = np.zeros(m)
        self.H = np.zeros((m, 0))
        self.z = np.zeros((n_sensors, m))
        self.info = np.zeros((n_sensors, m))
        self.gated = np.zeros((n_sensors, m // 3), dtype=bool)
        self.info_used = np.zeros((n_sensors, m))
        self.x_post = np.zeros(0)
        self.P_post = np.zeros((0, 0))
        self._B: np.ndarray | None = None

    def innovations(self) -> np.ndarray:
        """``(S, m)`` per-sensor innovations ``z_s - h(x)`` (new array; rows without a
        measurement are meaningless, see ``info``)."""
        return self.z - self.h

    def joint_covariance(self) -> np.ndarray:
        """``(J, 3, 3)`` prediction covariance of each joint, ``H_j P H_j^T`` (cached for the
        frame); a sensor's innovation covariance for joint j is this plus ``R_sj``."""
        if self._B is None:
            m, n = self.H.shape
            H3 = self.H.reshape(m // 3, 3, n)
            HP = self.H @ self.P
            self._B = np.matmul(H3, HP.reshape(m // 3, 3, n).transpose(0, 2, 1))
        return self._B


@dataclass(frozen=True, eq=False)
class FilterOutput:
    """Result of :func:`batch_filter`.

    Attributes
    ----------
    x : ``(N, n)`` posterior means.
    P : ``(N, n, n)`` posterior covariances when asked (``keep_covariances``; a
        :class:`PackedCovariances` with ``packed_covariances``), else None.
    P_final : ``(n, n)`` last posterior covariance.
    nis : ``(N,)`` normalised innovation squared ``y^T S^-1 y`` of each frame's update (NaN
        when no update).
    n_rows : ``(N,)`` measurement rows used per frame.
    gated : ``(N, S, J)`` bool, the joints the gate removed.
    sensor_nis : ``(N, S)`` NIS of each sensor's own innovation against the prediction,
        ``nu_s^T (H P H^T + R_s)^-1 nu_s`` over the rows it gave the update (after the gate;
        NaN when none): chi-square with ``sensor_rows`` degrees of freedom when consistent.
    sensor_rows : ``(N, S)`` those rows.
    """

    x: np.ndarray
    P: np.ndarray | PackedCovariances | None
    P_final: np.ndarray
    nis: np.ndarray
    n_rows: np.ndarray
    gated: np.ndarray
    sensor_nis: np.ndarray
    sensor_rows: np.ndarray


def combine(z: np.ndarray, info: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measurement fusion with diagonal R (paper eq. 7 and 9), elementwise over axis 0: the
    information-weighted mean of ``z`` (NaN where no sensor has the row) and its information
    ``sum_s 1/R_s``."""
    tot = info.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        zf = np.where(tot > 0, (info * z).sum(axis=0) / tot, np.nan)
    return zf, tot


def batch_filter(
    x0: np.ndarray,
    P0: np.ndarray,
    z: np.ndarray,
    info: np.ndarray,
    hx: MeasurementFunction,
    Q: np.ndarray,
    *,
    F: np.ndarray | None = None,
    schedule: np.ndarray | None = None,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    gate_threshold: float | None = None,
    keep_covariances: bool = False,
    covariance_dtype: type[np.floating[Any]] | np.dtype[Any] = np.float64,
    packed_covariances: bool = False,
    n_h: int | None = None,
    hooks: Sequence[FilterHook] = (),
    z_fused: np.ndarray | None = None,
    info_fused: np.ndarray | None = None,
    sensor_nis: bool = True,
    form: str = "information",
) -> FilterOutput:
    """The EKF over a whole trial, on arrays (in the spirit of filterpy's ``batch_filter``).

    Per frame k: predict (k > 0), evaluate ``h`` and ``H`` at the prior, run the hooks'
    ``before_update``, gate, fuse the sensors (eq. 7-9, :func:`combine`), update (Joseph form,
    :func:`update`) on the rows that have information, project on the bounds
    (:func:`project_bounds`), run the hooks' ``after_update``. A frame without information
    is only predicted.

    Parameters
    ----------
    x0, P0 : initial state ``(n,)`` and covariance ``(n, n)`` (frame 0's prior).
    z : ``(S, N, m)`` measurements per sensor and frame (finite; any value where absent).
    info : ``(S, N, m)`` their information ``1/R`` (diagonal R; 0 = no measurement).
    hx : the measurement function (:class:`MeasurementFunction`) of the leading ``n_h``
        states; ``H`` is padded with zero columns for the others.
    Q : process noise of the prediction into frame k, ``Q[schedule[k]]``: ``(U, n)``
        diagonals or ``(U, n, n)`` (entry of frame 0 unused).
    F : None (identity: the paper's random walk) or ``(U, n, n)``, ``F[schedule[k]]``.
    schedule : ``(N,)`` int index into ``Q`` / ``F``; default ``arange(N)`` (one per frame).
    lower, upper : ``(n_b,)`` bounds of the leading ``n_b`` states (default none).
    gate_threshold : per sensor and joint, a 3-row innovation whose NIS
        ``nu^T (H_j P H_j^T + R_sj)^-1 nu`` exceeds it is left out of that frame (None: no
        gate).
    keep_covariances : keep ``P`` of every frame (for a smoother).
    covariance_dtype : dtype they are kept in (``numpy.float32`` halves the memory; the
        smoother computes in float64 from them).
    packed_covariances : keep only their upper triangles (:class:`PackedCovariances`):
        half the memory again.
    n_h : number of leading states ``hx`` takes (default all ``n``).
    hooks : :class:`FilterHook` objects, called in order every frame that has information.
    z_fused, info_fused : ``(N, m)`` :func:`combine` of ``z``, ``info`` precomputed (optional;
        used on frames where neither a hook nor the gate changed anything).
    sensor_nis : compute each sensor's NIS per frame (``form="joseph"``: one Cholesky of
        ``H P H^T + R_s`` on its rows per sensor and frame; ``"information"``: one
        ``(n_h, n_h)`` Cholesky per sensor and frame, :func:`information_update`).
    form : ``"information"`` (default): :func:`information_update`, the whitened information
        form (falls back to the Joseph form on a frame whose prior ``P`` is only semi-definite);
        ``"joseph"``: :func:`update`, the textbook Joseph form on the rows that have
        information. Algebraically equal (``tests/test_ekf.py``: < 1e-9 m on the human model).

    Returns
    -------
    :class:`FilterOutput`. Inputs are not modified.
    """
    S, N, m = z.shape
    n = x0.shape[0]
    nh = n if n_h is None else int(n_h)
    if form not in ("information", "joseph"):
        raise ValueError(f"form must be 'information' or 'joseph', got {form!r}")
    run = _Run(x0, P0, z, info, hx, Q, F, schedule, lower, upper, gate_threshold, nh, hooks,
               z_fused, info_fused, sensor_nis, joseph=form == "joseph",
               keep_covariances=keep_covariances, covariance_dtype=covariance_dtype,
               packed_covariances=packed_covariances)
    return _joseph_filter(run) if form == "joseph" else _information_filter(run)


class _Run:
    """One run of :func:`batch_filter`: its inputs, the arrays the loop reads every frame and
    the outputs it fills (``(N, ...)``, as :class:`FilterOutput`). Shared by the two loops,
    :func:`_joseph_filter` and :func:`_information_filter`."""

    def __init__(
        self, x0: np.ndarray, P0: np.ndarray, z: np.ndarray, info: np.ndarray,
        hx: MeasurementFunction, Q: np.ndarray, F: np.ndarray | None,
        schedule: np.ndarray | None, lower: np.ndarray | None, upper: np.ndarray | None,
        gate_threshold: float | None, nh: int, hooks: Sequence[FilterHook],
        z_fused: np.ndarray | None, info_fused: np.ndarray | None, sensor_nis: bool, *,
        joseph: bool, keep_covariances: bool, covariance_dtype: Any, packed_covariances: bool,
    ) -> None:
        S, N, m = z.shape
        self.S, self.N, self.m, self.J = S, N, m, m // 3
        self.n, self.nh = x0.shape[0], nh
        self.z, self.info, self.hx, self.Q, self.F = z, info, hx, Q, F
        self.schedule: np.ndarray = np.arange(N) if schedule is None else schedule
        if z_fused is None or info_fused is None:
            z_fused, info_fused = combine(z, info)
        self.z_fused, self.info_fused = z_fused, info_fused
        self.gate_threshold, self.sensor_nis = gate_threshold, sensor_nis
        self.before = [hk.before_update for hk in hooks if hasattr(hk, "before_update")]
        self.after = [hk.after_update for hk in hooks if hasattr(hk, "after_update")]
        self.per_sensor = bool(self.before) or gate_threshold is not None
        self.frame = Frame(S, m)
        self.x = np.array(x0, dtype=float, copy=True)  # frame 0's prior
        self.P = np.array(P0, dtype=float, copy=True)
        self.xs = np.zeros((N, self.n))
        self.Ps: np.ndarray | PackedCovariances | None = None
        if keep_covariances:
            self.Ps = (PackedCovariances(N, self.n, covariance_dtype) if packed_covariances
                       else np.zeros((N, self.n, self.n), dtype=covariance_dtype))
        self.nis = np.full(N, np.nan)
        self.n_rows = np.zeros(N, dtype=np.int64)
        self.gated = np.zeros((N, S, self.J), dtype=bool)
        self.s_nis = np.full((N, S), np.nan)
        self.s_rows = np.zeros((N, S), dtype=np.int64)
        with np.errstate(divide="ignore"):
            self.r_all = np.where(info_fused > 0,
                                  1.0 / np.where(info_fused > 0, info_fused, 1.0), np.inf)
        self.has_info: np.ndarray = (np.ones(N, dtype=bool) if self.before or self.after
                                     else np.asarray(info_fused.any(axis=1)))
        if not joseph:
            # information form: the compiled update (kernels.update_frame) also gives each
            # sensor's NIS against the same prior; it takes each frame's (S, m) measurements
            # contiguous
            self.zf_clean = np.where(info_fused > 0, z_fused, 0.0)
            self.rows_fused = np.count_nonzero(info_fused > 0, axis=1)
            self.no_sensor = np.empty((0, m))
            self.hw_buf = np.empty((m, nh))
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None
        if lower is not None and upper is not None:
            self.bounds = (np.ascontiguousarray(lower, dtype=np.float64),
                           np.ascontiguousarray(upper, dtype=np.float64))
        # H padded with zero columns for the states hx does not take (when something needs
        # the full (m, n) H: the Joseph form, the hooks, the gate)
        self.pad_H = joseph or self.per_sensor or bool(self.after)
        self.Hbuf: np.ndarray | None = None
        self.diag = slice(None, None, self.n + 1)
        self.joints = np.arange(self.J, dtype=np.int64)

    def output(self, P: np.ndarray) -> FilterOutput:
        return FilterOutput(x=self.xs, P=self.Ps, P_final=P, nis=self.nis, n_rows=self.n_rows,
                            gated=self.gated, sensor_nis=self.s_nis, sensor_rows=self.s_rows)


def _joseph_filter(run: _Run) -> FilterOutput:
    """:func:`batch_filter` with ``form="joseph"``: per frame, predict, evaluate ``h`` and
    ``H``, the hooks and the gate, :func:`combine`, the Joseph-form :func:`update` on the
    rows that have information (each sensor's NIS from ``H P H^T + R_s``), the bounds, the
    ``after_update`` hooks."""
    x, P = run.x, run.P
    for k in range(run.N):
        if k > 0:
            x, P = _predict(run, k, x, P)
        if not run.has_info[k]:
            _store(run, k, x, P)
            continue
        h, _, H = _evaluate(run, x)
        HP = H @ P  # (m, n)
        z_k, inf_used = run.z[:, k], run.info[:, k]
        changed = False
        if run.per_sensor:
            z_k, inf_used, changed = _hooks_and_gate(run, k, x, P, h, H, None)
        zk, tot = _combined(run, k, z_k, inf_used, changed)
        n_fused = int(np.count_nonzero(tot > 0))
        nis_k = np.nan
        if n_fused:
            x, P, nis_k = _joseph_update(run, k, x, P, h, H, HP, zk, tot, changed, z_k,
                                         inf_used)
        x, P = _finish(run, k, x, P, n_fused, nis_k)
    return run.output(P)


def _information_filter(run: _Run) -> FilterOutput:
    """:func:`batch_filter` with ``form="information"``: per frame, predict, evaluate ``h``
    and ``H``, the Cholesky factor of the prior and ``H L`` (for the hooks and the gate, and
    reused by the update), the hooks and the gate, :func:`combine`, the compiled
    information-form update with each sensor's NIS (:func:`kernels.update_frame`; the Joseph
    form on a frame whose prior is only semi-definite), the bounds, the ``after_update``
    hooks."""
    x, P = run.x, run.P
    J, nh = run.J, run.nh
    for k in range(run.N):
        if k > 0:
            x, P = _predict(run, k, x, P)
        if not run.has_info[k]:
            _store(run, k, x, P)
            continue
        h, Hh, H = _evaluate(run, x)
        z_k, inf_used = run.z[:, k], run.info[:, k]
        changed = False
        factor: tuple[np.ndarray, np.ndarray] | None = None
        if run.per_sensor:
            # the gate and the hooks need H_j P H_j^T: from the factor the update reuses
            B: np.ndarray | None = None
            try:
                factor = whiten(P, Hh)
            except FusionError:
                factor = None
            else:
                Hw3 = factor[1].reshape(J, 3, nh)
                B = np.matmul(Hw3, Hw3.transpose(0, 2, 1))
            z_k, inf_used, changed = _hooks_and_gate(run, k, x, P, h, H, B)
        zk, tot = _combined(run, k, z_k, inf_used, changed)
        n_fused = int(np.count_nonzero(tot > 0)) if changed else int(run.rows_fused[k])
        nis_k = np.nan
        done = False
        if n_fused:
            done, x, P, nis_k = _information_update(run, k, x, P, h, Hh, zk, tot, changed,
                                                    z_k, inf_used, factor)
        if n_fused and not done:  # a prior only semi-definite (e.g. Q = 0 after a projection)
            if H.shape[1] < run.n:  # the Joseph form needs H over all n states
                H = np.hstack([H, np.zeros((H.shape[0], run.n - H.shape[1]))])
            x, P, nis_k = _joseph_update(run, k, x, P, h, H, None, zk, tot, changed, z_k,
                                         inf_used)
        x, P = _finish(run, k, x, P, n_fused, nis_k)
    return run.output(P)


def _predict(run: _Run, k: int, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The prediction into frame ``k > 0`` (``P`` is the loop's own: a random walk adds
    ``Q`` to it in place)."""
    u = run.schedule[k]
    if run.F is None:
        Qk = run.Q[u]
        if Qk.ndim == 1:
            P.reshape(-1)[run.diag] += Qk
        else:
            P += Qk
        return x, P
    return predict(x, P, run.Q[u], run.F[u])


def _evaluate(run: _Run, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``h`` ``(m,)``, ``H`` of the leading ``n_h`` states ``(m, n_h)`` and ``H`` padded to
    ``(m, n)`` where the run needs it (else the same ``(m, n_h)``), at the prior ``x``."""
    nh = run.nh
    h, Hh = run.hx.evaluate(x[:nh])
    h = np.ascontiguousarray(h, dtype=np.float64)  # (no copy for the model's buffers)
    Hh = np.ascontiguousarray(Hh, dtype=np.float64)
    if nh < run.n and run.pad_H:
        if run.Hbuf is None:
            run.Hbuf = np.zeros((run.m, run.n))
        run.Hbuf[:, :nh] = Hh
        return h, Hh, run.Hbuf
    return h, Hh, Hh


def _hooks_and_gate(
    run: _Run, k: int, x: np.ndarray, P: np.ndarray, h: np.ndarray, H: np.ndarray,
    B: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """The hooks' ``before_update`` and the gate on frame ``k``'s per-sensor measurements
    (:class:`Frame`; ``B`` ``(J, 3, 3)`` its joint covariances when already known). Returns
    the ``(S, m)`` measurements and information for the update and whether they differ from
    the inputs'."""
    frame = run.frame
    frame.k, frame.x, frame.P, frame.h, frame.H = k, x, P, h, H
    frame._B = B
    frame.z[...] = run.z[:, k]
    frame.info[...] = run.info[:, k]
    for fn in run.before:
        fn(frame)
    inf_s = frame.info
    changed = bool(run.before)
    if run.gate_threshold is not None:
        inf_s, any_gated = _gate(run, k, h, inf_s, run.gate_threshold)
        changed = changed or any_gated
    frame.info_used = inf_s
    return frame.z, inf_s, changed


def _gate(
    run: _Run, k: int, h: np.ndarray, inf_s: np.ndarray, threshold: float
) -> tuple[np.ndarray, bool]:
    """Per sensor and joint: the NIS of the 3-vector innovation against ``threshold``
    (chi2(3)); the information ``inf_s`` ``(S, m)`` without the joints over it (recorded in
    ``run.gated[k]`` and ``frame.gated``) and whether any was."""
    frame, S, J = run.frame, run.S, run.J
    B = np.ascontiguousarray(frame.joint_covariance())
    inf_k = inf_s[:, ::3]  # (S, J)
    present = inf_k > 0
    with np.errstate(divide="ignore"):
        rv = np.where(present, 1.0 / np.where(present, inf_k, 1.0), 1.0)
    d2 = kernels.joint_nis(
        frame.z.reshape(S, J, 3), rv, h.reshape(1, J, 3), B[None], run.joints, run.joints)
    g = present & (d2 > threshold)
    frame.gated[...] = g
    if g.any():
        run.gated[k] = g
        return inf_s * ~np.repeat(g, 3, axis=1), True
    return inf_s, False


def _combined(
    run: _Run, k: int, z_k: np.ndarray, inf_used: np.ndarray, changed: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``k``'s fused measurement and information ``(m,)`` (eq. 7, 9): precomputed
    unless the hooks or the gate changed the sensors'."""
    if changed:
        return combine(z_k, inf_used)
    return run.z_fused[k], run.info_fused[k]


def _information_update(
    run: _Run, k: int, x: np.ndarray, P: np.ndarray, h: np.ndarray, Hh: np.ndarray,
    zk: np.ndarray, tot: np.ndarray, changed: bool, z_k: np.ndarray, inf_used: np.ndarray,
    factor: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[bool, np.ndarray, np.ndarray, float]:
    """The compiled information-form update of frame ``k`` (:func:`kernels.update_frame`),
    each sensor's NIS into ``run``. Returns ``(done, x, P, nis)``; ``done`` False (and the
    prior unchanged) when the prior is only semi-definite."""
    if changed:  # the hooks' or the gate's measurements
        zs_k, ws_k = (z_k, inf_used) if run.sensor_nis else (run.no_sensor, run.no_sensor)
        zf_k = zk
    else:
        # one frame's (S, m) copied contiguous here, not all frames' at once: a copy of the
        # whole (N, S, m) pair is ~65 MB for 10 minutes of 3 cameras
        zs_k, ws_k = ((np.ascontiguousarray(z_k, dtype=np.float64),
                       np.ascontiguousarray(inf_used, dtype=np.float64))
                      if run.sensor_nis else (run.no_sensor, run.no_sensor))
        zf_k = run.zf_clean[k]
    fL, fHw = (_NO_FACTOR, run.hw_buf) if factor is None else factor
    status, x_i, P_i, nis_k, sn, sr = kernels.update_frame(
        x, P, Hh, h, zf_k, tot, zs_k, ws_k, fL, fHw)
    if status == 2:
        _raise_status(status)
    if status != 0:  # the prior is only semi-definite: the caller's Joseph form
        return False, x, P, nis_k
    if run.sensor_nis:
        run.s_nis[k] = sn
        run.s_rows[k] = sr
    return True, x_i, P_i, nis_k


def _joseph_update(
    run: _Run, k: int, x: np.ndarray, P: np.ndarray, h: np.ndarray, H: np.ndarray,
    HP: np.ndarray | None, zk: np.ndarray, tot: np.ndarray, changed: bool, z_k: np.ndarray,
    inf_used: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The Joseph-form :func:`update` of frame ``k`` on the rows with ``tot > 0`` (``HP`` =
    ``H P`` when already computed), each sensor's NIS into ``run``."""
    m = run.m
    if HP is None:
        HP = H @ P
    if changed:
        with np.errstate(divide="ignore"):
            rk = np.where(tot > 0, 1.0 / np.where(tot > 0, tot, 1.0), np.inf)
    else:
        rk = run.r_all[k]
    rows = np.flatnonzero(tot > 0)
    HPHt: np.ndarray | None = None
    if run.sensor_nis:
        HPHt = HP @ H.T
        _sensor_nis(HPHt, h, z_k, inf_used, run.s_nis[k], run.s_rows[k])
    if rows.size == m:
        return update(x, P, zk - h, H, rk, PHt=HP.T, HPHt=HPHt)
    return update(x, P, zk[rows] - h[rows], H[rows], rk[rows], PHt=HP[rows].T,
                  HPHt=None if HPHt is None else HPHt[np.ix_(rows, rows)])


def _sensor_nis(
    HPHt: np.ndarray, h: np.ndarray, z_k: np.ndarray, inf_used: np.ndarray,
    s_nis: np.ndarray, s_rows: np.ndarray,
) -> None:
    """Each sensor's NIS ``nu_s^T (H P H^T + R_s)^-1 nu_s`` over its rows with information
    (``z_k``, ``inf_used`` ``(S, m)``), into ``s_nis`` and ``s_rows`` ``(S,)``."""
    S, m = inf_used.shape
    for si in range(S):
        present_s = inf_used[si] > 0
        nr = int(np.count_nonzero(present_s))
        if nr == m:
            Ss = HPHt.copy()
            Ss.reshape(-1)[:: m + 1] += 1.0 / inf_used[si]
            nu_s = z_k[si] - h
        elif nr:
            rs = np.flatnonzero(present_s)
            Ss = HPHt[np.ix_(rs, rs)]
            Ss.reshape(-1)[:: nr + 1] += 1.0 / inf_used[si, rs]
            nu_s = z_k[si, rs] - h[rs]
        else:
            continue
        s_nis[si] = float(nu_s @ solve_spd(Ss, nu_s))
        s_rows[si] = nr


def _finish(
    run: _Run, k: int, x: np.ndarray, P: np.ndarray, n_fused: int, nis_k: float
) -> tuple[np.ndarray, np.ndarray]:
    """After frame ``k``'s update (``n_fused`` rows, NIS ``nis_k``): the projection on the
    bounds, the bookkeeping, the ``after_update`` hooks; stores and returns the posterior."""
    if n_fused:
        if run.bounds is not None:
            x, P = kernels.project_bounds(x, P, *run.bounds)
        run.nis[k] = nis_k
        run.n_rows[k] = n_fused
    if run.after:
        frame = run.frame
        frame.x_post, frame.P_post = x, P
        for fn in run.after:
            fn(frame)
    _store(run, k, x, P)
    return x, P


def _store(run: _Run, k: int, x: np.ndarray, P: np.ndarray) -> None:
    run.xs[k] = x
    if run.Ps is not None:
        run.Ps[k] = P
