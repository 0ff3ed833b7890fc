"""Extended Kalman filter steps as pure functions on arrays (paper eq. 2-6), and the
Rauch-Tung-Striebel backward pass.

Textbook names: state ``x`` ``(n,)``, covariance ``P`` ``(n, n)``, state transition ``F``,
process noise ``Q``, measurement Jacobian ``H`` ``(m, n)``, measurement noise ``R`` (diagonal,
given as its diagonal ``r`` ``(m,)``), gain ``K`` ``(n, m)``. The covariance update is the
Joseph form ``P = (I - K H) P (I - K H)^T + K R K^T``, symmetric positive definite by
construction for any gain (and symmetrised against rounding).

None of these functions modifies its inputs.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from kinect_eval.errors import FusionError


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


def solve_spd(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``S^-1 B`` for a symmetric positive definite ``S`` (Cholesky, LAPACK dposv)."""
    _, sol, info = lapack.dposv(S, B, lower=1)
    if info != 0:
        # not positive definite to working precision: fall back on a least-squares solve
        sol = np.linalg.lstsq(S, B, rcond=None)[0]
        if not np.isfinite(sol).all():
            raise FusionError("innovation covariance is singular")
    return np.asarray(sol)


def update(
    x: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    H: np.ndarray,
    r: np.ndarray,
    *,
    PHt: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Measurement update (eq. 4-6) with a diagonal ``R`` and the Joseph form.

    Parameters
    ----------
    x, P : prior state ``(n,)`` and covariance ``(n, n)``.
    y : innovation ``z - h(x)`` ``(m,)``.
    H : ``(m, n)`` measurement Jacobian at ``x``.
    r : ``(m,)`` diagonal of ``R`` (variances, > 0).
    PHt : optional precomputed ``P H^T`` ``(n, m)``.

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
    S = H @ PHt  # (m, m)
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
    clamp). A final clip guards against rounding and against states whose bound is violated
    with zero variance. Returns new arrays, or the inputs when no bound is violated.
    """
    k = lower.shape[0]
    xs = x[:k]
    A = np.flatnonzero((xs < lower) | (xs > upper))
    if A.size == 0:
        return x, P
    b = np.clip(xs[A], lower[A], upper[A])
    PAA = P[np.ix_(A, A)]
    out = np.array(x, dtype=float, copy=True)
    P_new = P
    if np.all(np.diag(PAA) > 0):
        try:
            G = np.linalg.solve(PAA, P[A, :])  # P[A,A]^-1 P[A,:]
        except np.linalg.LinAlgError:
            G = None
        if G is not None:
            out -= G.T @ (xs[A] - b)
            P_new = P - P[:, A] @ G
            P_new += P_new.T
            P_new *= 0.5
            P_new[A, :] = 0.0  # exactly conditioned: no variance left along the bound
            P_new[:, A] = 0.0
    np.clip(out[:k], lower, upper, out=out[:k])
    return out, P_new


def kalman_gain(P: np.ndarray, H: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``K = P H^T (H P H^T + R)^-1`` (eq. 4), for tests and diagnostics."""
    S = H @ P @ H.T + np.diag(r)
    return np.asarray(solve_spd(S, H @ P).T)


def rts_smooth(
    x_f: np.ndarray,
    P_f: np.ndarray,
    Q: np.ndarray,
    F: np.ndarray | None = None,
    *,
    return_covariance: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Rauch-Tung-Striebel backward pass over a filtered trajectory.

    Parameters
    ----------
    x_f : ``(N, n)`` filtered (posterior) states.
    P_f : ``(N, n, n)`` filtered covariances.
    Q : process noise added when predicting frame k from k-1: ``(N, n)`` diagonals or
        ``(N, n, n)`` (row 0 unused).
    F : None (identity), ``(n, n)`` constant or ``(N, n, n)`` per frame (``F[k]``: k-1 -> k).

    Returns
    -------
    x_s : ``(N, n)`` smoothed states; P_s ``(N, n, n)`` when ``return_covariance``, else None.
    The prediction ``P_p[k+1] = F P_f[k] F^T + Q[k+1]`` is recomputed, not stored.
    """
    N, n = x_f.shape
    x_s = np.array(x_f, dtype=float, copy=True)
    P_s_all = np.array(P_f, copy=True) if return_covariance else None
    if N == 0:
        return x_s, P_s_all
    Ps_next = np.array(P_f[-1], dtype=float, copy=True)
    for k in range(N - 2, -1, -1):
        Fk = None if F is None else (F if F.ndim == 2 else F[k + 1])
        Pf = P_f[k]
        if Fk is None:
            FP = Pf
            x_pred = x_f[k]
        else:
            FP = Fk @ Pf
            x_pred = Fk @ x_f[k]
        Pp = FP @ Fk.T if Fk is not None else np.array(Pf, copy=True)
        Qk = Q[k + 1]
        if Qk.ndim == 1:
            Pp.reshape(-1)[:: n + 1] += Qk
        else:
            Pp = Pp + Qk
        Ct = solve_spd(Pp, FP)  # C^T = P_p^-1 F P_f   (C = P_f F^T P_p^-1)
        C = Ct.T
        x_s[k] = x_f[k] + C @ (x_s[k + 1] - x_pred)
        Ps = Pf + C @ (Ps_next - Pp) @ Ct
        Ps += Ps.T
        Ps *= 0.5
        Ps_next = Ps
        if P_s_all is not None:
            P_s_all[k] = Ps
    return x_s, P_s_all
