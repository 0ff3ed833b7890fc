"""Compiled per-frame kernels of the filter (numba).

At the filter's sizes (46 states, up to 60 measurement rows) a frame is a few dozen BLAS and
LAPACK calls of 5-10 µs each, and numpy's and f2py's own cost per call (argument checks,
temporary arrays) was as large as the arithmetic: ``docs/fusion.md``, "Performance". These
kernels do a frame's arithmetic in one compiled call: the joint centres and their Jacobian
from pinocchio's joint Jacobians (:func:`point_jacobian`), the segment-length rows
(:func:`length_rows`), the information-form update with each sensor's NIS
(:func:`update_frame`) and the projection on the bounds (:func:`project_bounds`). They call
the same BLAS as numpy and scipy for the Gram matrices and the triangular solve (scipy's
``cython_blas``; one thread under ``threadpoolctl``); the Cholesky factor and the whitening
``H L`` are loops of their own, faster than LAPACK at these sizes (:func:`_cholesky`,
:func:`_times_lower`). The update and the projection are those of
:mod:`kinect_eval.fusion.ekf` (``information_update``, ``project_bounds``), and each sensor's NIS
the one against the prior (``tests/test_kernels.py`` checks them against the textbook
Joseph-form update, a direct ``S = H P H^T + R`` NIS and the projection's closed form).

Arrays: float64, C-contiguous; matrices row-major. The BLAS routines are
column-major: a row-major matrix is seen as its transpose, which the wrappers below account
for. Compiled once and cached on disk (numba ``cache=True``, in ``__pycache__``).
"""

from __future__ import annotations

from typing import Any

import llvmlite.binding as _llvm
import numpy as np
from numba import njit, types
from numba.extending import get_cython_function_address

__all__ = ["length_rows", "point_jacobian", "point_positions", "project_bounds", "update_frame",
           "whiten"]

# BLAS from scipy's Cython bindings, as named external symbols: compiled code that
# calls them by name can be cached (a ctypes function pointer cannot)
for _lib, _name in (("blas", "dtrsm"), ("blas", "dsyrk")):
    _llvm.add_symbol(f"kinect_eval_{_name}",
                     get_cython_function_address(f"scipy.linalg.cython_{_lib}", _name))
_vp = types.voidptr
_dtrsm: Any = types.ExternalFunction("kinect_eval_dtrsm", types.void(*([_vp] * 11)))
_dsyrk: Any = types.ExternalFunction("kinect_eval_dsyrk", types.void(*([_vp] * 10)))

_U, _N = ord("U"), ord("N")


#: LLVM may reassociate and fuse the sums of these loops (so that they vectorise), but not
#: assume finite values: the NaN and infinity checks below stay exact
_FAST = {"reassoc", "contract", "nsz", "arcp"}


@njit(cache=True, fastmath=_FAST)
def _cholesky(A: Any) -> int:
    """In place: ``A`` (n, n) symmetric becomes its lower factor ``L`` (``L L^T = A``, zeros
    above the diagonal; only the lower triangle of ``A`` is read). Returns 0, the failing
    column + 1 when ``A`` is not positive definite (LAPACK's ``info``), or -1 when a value is
    not finite (NaN anywhere in the lower triangle reaches the diagonal of its row).

    The dot-product (Cholesky-Crout) order, row by row: each entry is one contiguous dot
    product of two rows of ``L``. At the filter's sizes (45-60) it takes 5.2 µs against
    LAPACK ``dpotrf``'s 6.2 (measured in a compiled loop, n = 45)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not np.isfinite(s):  # NaN, or an infinity in this row of A or of L
            return -1
        if not s > 0.0:
            return j + 1
        d = np.sqrt(s)
        A[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t * inv
    for i in range(n):
        for j in range(i + 1, n):
            A[i, j] = 0.0
    return 0


@njit(cache=True)
def _gram(A: Any, out: Any, outer: bool) -> None:
    """``out <- A^T A`` (``outer`` False: ``A`` (m, n), ``out`` (n, n)) or ``A A^T``
    (``outer``: ``out`` (m, m)), full and exactly symmetric: one BLAS ``dsyrk``."""
    r, c = A.shape
    # column-major, A is A^T (c, r) with leading dimension c: syrk "N" gives A^T A, "T"
    # gives A A^T, in the upper triangle (column-major), the lower one row-major; mirrored
    n, k = (r, c) if outer else (c, r)
    uplo = np.array([_U], np.uint8)
    tr = np.array([ord("T") if outer else _N], np.uint8)
    nn = np.array([n], np.int32)
    kk = np.array([k], np.int32)
    lda = np.array([c], np.int32)
    alpha = np.ones(1)
    beta = np.zeros(1)
    _dsyrk(uplo.ctypes, tr.ctypes, nn.ctypes, kk.ctypes, alpha.ctypes, A.ctypes, lda.ctypes,
           beta.ctypes, out.ctypes, nn.ctypes)
    for i in range(n):
        for j in range(i + 1, n):
            out[i, j] = out[j, i]


@njit(cache=True)
def _times_lower(H: Any, L: Any, out: Any) -> None:
    """``out <- H L[:n_h, :n_h]``: ``H`` (m, n_h), ``L`` lower triangular (n, n), ``out``
    (m, n_h). Row ``i`` of the product is the sum over the non-zero ``H[i, c]`` of
    ``H[i, c] L[c, :c+1]``: a joint centre depends only on its chain's states (a quarter of
    ``H`` is non-zero on the human model), and ``L`` is triangular, so this is about a tenth of
    the multiply-adds of the dense product."""
    m, nh = H.shape
    for i in range(m):
        for j in range(nh):
            out[i, j] = 0.0
        for c in range(nh):
            a = H[i, c]
            if a != 0.0:
                for j in range(c + 1):
                    out[i, j] += a * L[c, j]


@njit(cache=True)
def _times_inverse_upper(C: Any, Y: Any, k: int) -> None:
    """In place ``Y[:, :k] <- Y[:, :k] C^-T``: ``C`` (k, k) lower triangular, ``Y`` (n, ld)
    row-major with ``ld >= k``."""
    n, ld = Y.shape
    # column-major, Y[:, :k] is its transpose (k, n) with leading dimension ld, and C is C^T
    # (upper): solve op(C^T) X = Y[:, :k]^T with op = transpose, i.e. C X = Y^T
    side = np.array([ord("L")], np.uint8)
    uplo = np.array([_U], np.uint8)
    tr = np.array([ord("T")], np.uint8)
    dg = np.array([_N], np.uint8)
    kk = np.array([k], np.int32)
    nn = np.array([n], np.int32)
    ldb = np.array([ld], np.int32)
    alpha = np.ones(1)
    _dtrsm(side.ctypes, uplo.ctypes, tr.ctypes, dg.ctypes, kk.ctypes, nn.ctypes,
           alpha.ctypes, C.ctypes, kk.ctypes, Y.ctypes, ldb.ctypes)


@njit(cache=True)
def _whiten_into(P: Any, H: Any, Hw: Any) -> tuple[int, Any]:
    """``(info, L)``: ``L`` the lower Cholesky factor of ``P`` (a new array; ``info`` of
    :func:`_cholesky`) and, when ``info == 0``, ``Hw <- H L[:n_h, :n_h]``."""
    L = P.copy()
    info = _cholesky(L)
    if info == 0:
        _times_lower(H, L, Hw)
    return info, L


@njit(cache=True)
def _quad_inverse(G: Any, u: Any) -> tuple[int, Any]:
    """``u^T G^-1 u`` and ``G^-1 u`` for a symmetric positive definite ``G`` (overwritten by
    its lower factor). Returns ``(info, v)``; ``info != 0``: not positive definite."""
    nh = u.shape[0]
    info = _cholesky(G)
    v = u.copy()
    if info != 0:
        return info, v
    for i in range(nh):  # forward: C t = u
        s = v[i]
        for j in range(i):
            s -= G[i, j] * v[j]
        v[i] = s / G[i, i]
    for i in range(nh - 1, -1, -1):  # back: C^T v = t
        s = v[i]
        for j in range(i + 1, nh):
            s -= G[j, i] * v[j]
        v[i] = s / G[i, i]
    return 0, v


@njit(cache=True)
def update_frame(x: Any, P: Any, H: Any, h: Any, zf: Any, wf: Any, zs: Any, ws: Any,
                 factor: Any, Hw: Any) -> tuple[int, Any, Any, float, Any, Any]:
    """One frame's measurement update in the whitened information form, with each sensor's
    NIS against the same prior (the Woodbury identity of
    :func:`kinect_eval.fusion.ekf.information_update`), in one call.

    Parameters
    ----------
    x, P : prior ``(n,)``, ``(n, n)`` (positive definite).
    H : ``(m, n_h)`` Jacobian of the leading ``n_h <= n`` states; ``h`` ``(m,)`` at ``x``.
    zf, wf : ``(m,)`` fused measurement (eq. 7, any finite value where ``wf = 0``) and its
        information (eq. 9).
    zs, ws : ``(S, m)`` each sensor's measurement and information (``S = 0``: no sensor NIS);
        ``zs`` may hold anything (NaN too) where ``ws = 0``.
    factor : ``(n, n)`` lower Cholesky factor of ``P`` when already computed (the gate's), or
        a ``(0, 0)`` array; ``Hw`` then ``(m, n_h)`` ``H L`` (else any ``(m, n_h)`` buffer,
        which receives it).

    Returns
    -------
    status : 0; 1 when ``P`` is not positive definite (nothing else is computed: the caller
        falls back to the Joseph form); 2 when a value is not finite (NaN or infinite in
        ``P``, ``H``, or a measurement that has information), or the information matrix
        ``I + Hw^T W Hw`` is not positive definite (only non-finite values get there).
    x, P : posterior (new arrays).
    nis : fused NIS over the rows with ``wf > 0``.
    s_nis, s_rows : ``(S,)`` each sensor's NIS against the prior over its rows with
        ``ws > 0`` (NaN without rows), and their number.
    """
    n = x.shape[0]
    m, nh = H.shape
    S = ws.shape[0]
    s_nis = np.full(S, np.nan)
    s_rows = np.zeros(S, np.int64)
    if factor.shape[0] == n:
        L = factor
    else:
        info, L = _whiten_into(P, H, Hw)
        if info != 0:
            return 2 if info < 0 else 1, x, P, np.nan, s_nis, s_rows
    # fused update: G = I + Hw^T W Hw, u = Hw^T W y
    A = np.empty((m, nh))
    u = np.zeros(nh)
    yWy = _fused_information(Hw, h, zf, wf, A, u)
    G = np.empty((nh, nh))
    _gram(A, G, False)
    for j in range(nh):
        G[j, j] += 1.0
    Gs_last = G.copy() if S > 1 else G  # the last sensor's G is the remainder
    C = G.copy()
    info, v = _quad_inverse(C, u)
    if info != 0:
        return 2, x, P, np.nan, s_nis, s_rows
    nis = _woodbury_nis(yWy, u, v)
    if not np.isfinite(nis):
        return 2, x, P, np.nan, s_nis, s_rows
    x_new, P_new = _posterior(x, L, C, v)
    # each sensor's NIS against the prior, by the same Woodbury identity
    if _sensor_nis(h, Hw, zs, ws, nis, A, Gs_last, s_nis, s_rows) != 0:
        return 2, x, P, np.nan, s_nis, s_rows
    return 0, x_new, P_new, nis, s_nis, s_rows


@njit(cache=True)
def _fused_information(Hw: Any, h: Any, zf: Any, wf: Any, A: Any, u: Any) -> float:
    """The fused rows' information, for :func:`update_frame`: ``A <- W^1/2 Hw`` ``(m, n_h)``
    (zero rows where ``wf = 0``), ``u <- u + Hw^T W y`` ``(n_h,)`` with ``y = zf - h``;
    returns ``y^T W y``."""
    m, nh = Hw.shape
    yWy = 0.0
    for i in range(m):
        w = wf[i]
        if w > 0.0:
            y = zf[i] - h[i]
            sw = np.sqrt(w)
            yWy += w * y * y
            wy = w * y
            for j in range(nh):
                A[i, j] = sw * Hw[i, j]
                u[j] += wy * Hw[i, j]
        else:
            for j in range(nh):
                A[i, j] = 0.0
    return yWy


@njit(cache=True)
def _woodbury_nis(yWy: float, u: Any, v: Any) -> float:
    """``y^T W y - u^T G^-1 u`` from ``y^T W y``, ``u`` and ``v = G^-1 u`` ``(n_h,)``."""
    nis = yWy
    for j in range(u.shape[0]):
        nis -= u[j] * v[j]
    return nis


@njit(cache=True)
def _posterior(x: Any, L: Any, C: Any, v: Any) -> tuple[Any, Any]:
    """``(x+, P+)`` of :func:`update_frame`: ``P+ = Y Y^T`` with ``Y`` = ``L`` ``(n, n)``
    whose first ``n_h`` columns are times ``C^-T`` (``C C^T = G``; ``P+ = L G^-1 L^T`` on
    them), ``x+ = x + L[:, :n_h] v`` (new arrays)."""
    n = x.shape[0]
    nh = v.shape[0]
    Y = L.copy()
    _times_inverse_upper(C, Y, nh)
    P_new = np.empty((n, n))
    _gram(Y, P_new, True)
    x_new = x.copy()
    for i in range(n):
        s = 0.0
        for j in range(min(i + 1, nh)):
            s += L[i, j] * v[j]
        x_new[i] += s
    return x_new, P_new


@njit(cache=True)
def _sensor_nis(h: Any, Hw: Any, zs: Any, ws: Any, nis: float, A: Any, Gs_last: Any,
                s_nis: Any, s_rows: Any) -> int:
    """Each sensor's NIS against the prior for :func:`update_frame`, into ``s_nis`` and
    ``s_rows`` ``(S,)``: one sensor's is the fused ``nis``; with several, sensor ``s``'s
    ``G_s = I + Hw^T W_s Hw`` is built from ``A`` (a ``(m, n_h)`` work buffer), the last
    one's is the remainder ``Gs_last`` (the fused ``G`` less the others' information,
    overwritten). Returns 0, or 2 when a ``G_s`` is not positive definite."""
    S, m = ws.shape
    if S == 1:  # the sensor's rows and R are the fused ones: the update's own NIS
        rows = 0
        for i in range(m):
            if ws[0, i] > 0.0:
                rows += 1
        s_rows[0] = rows
        if rows > 0:
            s_nis[0] = nis
        return 0
    for s in range(S):
        rows, y_w_y, us = _sensor_information(h, Hw, zs[s], ws[s])
        s_rows[s] = rows
        if s < S - 1:
            Gs = _sensor_gram(Hw, ws[s], A, Gs_last)
        else:
            Gs = Gs_last
        if rows == 0:
            continue
        info, vs = _quad_inverse(Gs, us)
        if info != 0:
            return 2
        s_nis[s] = _woodbury_nis(y_w_y, us, vs)
    return 0


@njit(cache=True)
def _sensor_information(h: Any, Hw: Any, z: Any, w: Any) -> tuple[int, float, Any]:
    """One sensor's rows with ``w > 0``: their number, ``y^T W y`` and ``u = Hw^T W y``
    ``(n_h,)`` (``y = z - h``; ``z`` ``(m,)`` may hold anything where ``w = 0``)."""
    m, nh = Hw.shape
    rows = 0
    y_w_y = 0.0
    us = np.zeros(nh)
    for i in range(m):
        wi = w[i]
        if wi > 0.0:
            rows += 1
            y = z[i] - h[i]
            y_w_y += wi * y * y
            for j in range(nh):
                us[j] += wi * y * Hw[i, j]
    return rows, y_w_y, us


@njit(cache=True)
def _sensor_gram(Hw: Any, w: Any, A: Any, Gs_last: Any) -> Any:
    """``G_s = I + Hw^T W_s Hw`` ``(n_h, n_h)`` of one sensor (information ``w`` ``(m,)``;
    ``A`` the ``(m, n_h)`` work buffer), taken out of the remainder ``Gs_last`` in place."""
    m, nh = Hw.shape
    for i in range(m):
        sw = np.sqrt(w[i]) if w[i] > 0.0 else 0.0
        for j in range(nh):
            A[i, j] = sw * Hw[i, j]
    Gs = np.empty((nh, nh))
    _gram(A, Gs, False)
    for i in range(nh):  # the remainder loses this sensor's information
        for j in range(nh):
            Gs_last[i, j] -= Gs[i, j]
        Gs[i, i] += 1.0
    return Gs


@njit(cache=True)
def project_bounds(x: Any, P: Any, lower: Any, upper: Any) -> tuple[Any, Any]:
    """:func:`kinect_eval.fusion.ekf.project_bounds` compiled (the same rule: the violated bounds as
    equality constraints, the ``P``-weighted least change of the state, the covariance
    conditioned on them, a final clip). Returns new arrays, or the inputs when no bound is
    violated."""
    k = lower.shape[0]
    n = x.shape[0]
    a = 0
    for i in range(k):
        if x[i] < lower[i] or x[i] > upper[i]:
            a += 1
    if a == 0:
        return x, P
    idx = np.empty(a, np.int64)
    a = 0
    for i in range(k):
        if x[i] < lower[i] or x[i] > upper[i]:
            idx[a] = i
            a += 1
    out = x.copy()
    P_new = P
    positive = True
    for r in range(a):
        if not P[idx[r], idx[r]] > 0.0:
            positive = False
    if positive:
        C = np.empty((a, a))
        for r in range(a):
            for c in range(a):
                C[r, c] = P[idx[r], idx[c]]
        if _cholesky(C) == 0:
            # V = C^-1 [P[A, :], x[A] - b] by forward substitution (a is small)
            V = np.empty((a, n + 1))
            for r in range(a):
                i = idx[r]
                for j in range(n):
                    V[r, j] = P[i, j]
                V[r, n] = x[i] - min(max(x[i], lower[i]), upper[i])
            for r in range(a):
                for c in range(r):
                    f = C[r, c]
                    for j in range(n + 1):
                        V[r, j] -= f * V[c, j]
                d = C[r, r]
                for j in range(n + 1):
                    V[r, j] /= d
            for j in range(n):
                s = 0.0
                for r in range(a):
                    s += V[r, n] * V[r, j]
                out[j] -= s
            P_new = P.copy()
            for i in range(n):
                for j in range(i + 1):
                    s = 0.0
                    for r in range(a):
                        s += V[r, i] * V[r, j]
                    P_new[i, j] -= s
                    P_new[j, i] = P_new[i, j]
            for r in range(a):  # exactly conditioned: no variance left along the bound
                i = idx[r]
                for j in range(n):
                    P_new[i, j] = 0.0
                    P_new[j, i] = 0.0
    for i in range(k):
        out[i] = min(max(out[i], lower[i]), upper[i])
    return out, P_new


@njit(cache=True)
def point_positions(J: Any, q: Any, pmask: Any, out: Any) -> None:
    """Joint centres ``out`` ``(npt, 3)``: ``p_j = sum_i pmask[j, i] q_i J_lin[:, i]``, from
    pinocchio's WORLD joint Jacobians ``J`` ``(6, nv)`` (the positions part of
    :func:`point_jacobian`)."""
    npt, nv = pmask.shape
    for j in range(npt):
        px = 0.0
        py = 0.0
        pz = 0.0
        for i in range(nv):
            f = pmask[j, i] * q[i]
            if f != 0.0:
                px += f * J[0, i]
                py += f * J[1, i]
                pz += f * J[2, i]
        out[j, 0] = px
        out[j, 1] = py
        out[j, 2] = pz


@njit(cache=True)
def point_jacobian(J: Any, q: Any, pmask: Any, col: Any, sign: Any, h: Any, H: Any) -> None:
    """Joint centres and their state Jacobian from pinocchio's WORLD joint Jacobians, for a
    model whose joint placements are identities (:class:`kinect_eval.fusion.kinematics.Kinematics`).

    ``J`` ``(6, nv)`` (linear rows, then angular), ``q`` ``(nv,)``; ``pmask`` ``(npt, nv)``
    1 where a prismatic joint supports the point; ``col``, ``sign`` ``(3 npt, n)``: state
    ``s``'s column of point row ``r`` is ``sign * (J_lin - skew(p) J_ang)[a, col]``
    (``sign`` 0 where the point does not depend on ``s``). Writes ``h`` ``(3 npt,)``
    (``p_j = sum_i pmask[j, i] q_i J_lin[:, i]``) and ``H`` ``(3 npt, n)``.
    """
    npt = pmask.shape[0]
    n = sign.shape[1]
    point_positions(J, q, pmask, h.reshape(npt, 3))
    for j in range(npt):
        px = h[3 * j]
        py = h[3 * j + 1]
        pz = h[3 * j + 2]
        for a in range(3):
            r = 3 * j + a
            for s in range(n):
                sg = sign[r, s]
                if sg == 0.0:
                    H[r, s] = 0.0
                    continue
                c = col[r, s]
                wx, wy, wz = J[3, c], J[4, c], J[5, c]
                # (J_lin - skew(p) J_ang)[a]: -skew(p) = [[0, pz, -py], [-pz, 0, px], [py, -px, 0]]
                if a == 0:
                    val = J[0, c] + pz * wy - py * wz
                elif a == 1:
                    val = J[1, c] - pz * wx + px * wz
                else:
                    val = J[2, c] + py * wx - px * wy
                H[r, s] = sg * val


@njit(cache=True)
def length_rows(h: Any, H: Any, first_a: Any, first_b: Any, out_h: Any, out_H: Any) -> None:
    """:class:`kinect_eval.fusion.engine.SegmentLengthRows`'s rows: ``out_h`` ``(3 (J + K),)`` and
    ``out_H`` ``(3 (J + K), n)`` are ``h`` ``(3 J,)``, ``H`` ``(3 J, n)`` followed, per segment
    ``k`` (first rows ``first_a[k]``, ``first_b[k]`` of its two points), by
    ``[|p_b - p_a|, 0, 0]`` and the Jacobian row ``u^T (H_b - H_a)`` (then two zero rows)."""
    m, n = H.shape
    K = first_a.shape[0]
    out_h[:m] = h
    out_H[:m] = H
    for k in range(K):
        a = first_a[k]
        b = first_b[k]
        dx = h[b] - h[a]
        dy = h[b + 1] - h[a + 1]
        dz = h[b + 2] - h[a + 2]
        L = np.sqrt(dx * dx + dy * dy + dz * dz)
        r = m + 3 * k
        out_h[r] = L
        out_h[r + 1] = 0.0
        out_h[r + 2] = 0.0
        Lg = max(L, 1e-9)
        ux, uy, uz = dx / Lg, dy / Lg, dz / Lg
        for s in range(n):
            out_H[r, s] = (ux * (H[b, s] - H[a, s]) + uy * (H[b + 1, s] - H[a + 1, s])
                           + uz * (H[b + 2, s] - H[a + 2, s]))
            out_H[r + 1, s] = 0.0
            out_H[r + 2, s] = 0.0


@njit(cache=True)
def whiten(P: Any, H: Any) -> tuple[int, Any, Any]:
    """``(info, L, Hw)``: the lower Cholesky factor of ``P`` ``(n, n)`` and ``Hw = H L``
    (``H`` ``(m, n_h)`` of the leading states, so ``H P H^T = Hw Hw^T``); ``info != 0`` when
    ``P`` is not positive definite."""
    Hw = np.zeros((H.shape[0], H.shape[1]))
    info, L = _whiten_into(P, H, Hw)
    return info, L, Hw


@njit(cache=True)
def _quad3(a00: float, a01: float, a02: float, a11: float, a12: float, a22: float,
           b0: float, b1: float, b2: float) -> float:
    """``b^T A^-1 b`` for a symmetric 3x3 ``A`` (adjugate over determinant; NaN when
    singular)."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0:
        return np.nan
    q = (b0 * (c00 * b0 + c01 * b1 + c02 * b2) + b1 * (c01 * b0 + c11 * b1 + c12 * b2)
         + b2 * (c02 * b0 + c12 * b1 + c22 * b2))
    return q / det


@njit(cache=True)
def joint_nis(z: Any, r: Any, ref: Any, C: Any, src: Any, dst: Any) -> Any:
    """``(S, K)`` ``nu^T (C[s, dst_k] + r[s, src_k] I)^-1 nu`` with
    ``nu = z[s, src_k] - ref[s, dst_k]``: the swap detector's per-joint statistic
    (:mod:`kinect_eval.fusion.swaps`) and the gate's (``src = dst``). ``z`` ``(S, J, 3)``, ``r``
    ``(S, J)`` variances (a non-finite one counts as 1: its term is left out by the caller),
    ``ref`` ``(S, J, 3)``, ``C`` ``(S, J, 3, 3)``, or ``(1, J, 3)`` and ``(1, J, 3, 3)``
    shared by the sensors."""
    S = z.shape[0]
    K = src.shape[0]
    out = np.empty((S, K))
    for s in range(S):
        sr = s if ref.shape[0] > 1 else 0
        sc = s if C.shape[0] > 1 else 0
        for k in range(K):
            i = src[k]
            j = dst[k]
            rv = r[s, i]
            if not np.isfinite(rv):
                rv = 1.0
            c = C[sc, j]
            out[s, k] = _quad3(c[0, 0] + rv, c[0, 1], c[0, 2], c[1, 1] + rv, c[1, 2],
                               c[2, 2] + rv, z[s, i, 0] - ref[sr, j, 0],
                               z[s, i, 1] - ref[sr, j, 1], z[s, i, 2] - ref[sr, j, 2])
    return out


@njit(cache=True)
def _inv3(a: Any, out: Any) -> None:
    """``out <- a^-1`` for a 3x3 ``a`` (adjugate over determinant)."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
    c02 = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    c10 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c11 = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    c12 = a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]
    c20 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    c21 = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    c22 = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    det = a[0, 0] * c00 + a[0, 1] * c10 + a[0, 2] * c20
    out[0, 0] = c00 / det
    out[0, 1] = c01 / det
    out[0, 2] = c02 / det
    out[1, 0] = c10 / det
    out[1, 1] = c11 / det
    out[1, 2] = c12 / det
    out[2, 0] = c20 / det
    out[2, 1] = c21 / det
    out[2, 2] = c22 / det


@njit(cache=True)
def leave_one_out_reference(B: Any, h: Any, z: Any, iso: Any) -> tuple[Any, Any]:
    """Per sensor ``s`` and joint ``j``, the prediction ``h_j`` (covariance ``B_j``) combined
    with the *other* sensors' measurements ``z_oj`` (isotropic information ``iso_oj``):
    ``C_sj = (B_j^-1 + sum_o iso_oj I)^-1``, ``m_sj = C_sj (B_j^-1 h_j + sum_o iso_oj z_oj)``
    (:mod:`kinect_eval.fusion.swaps`, step 1; ``B_j`` regularised by ``1e-12 I``). ``B`` ``(J, 3,
    3)``, ``h`` ``(J, 3)``, ``z`` ``(S, J, 3)``, ``iso`` ``(S, J)``; returns ``m`` ``(S, J,
    3)`` and ``C`` ``(S, J, 3, 3)``."""
    S, J, _ = z.shape
    m = np.empty((S, J, 3))
    C = np.empty((S, J, 3, 3))
    Bi = np.empty((3, 3))
    A = np.empty((3, 3))
    Bh = np.empty(3)
    for j in range(J):
        for a in range(3):
            for b in range(3):
                A[a, b] = B[j, a, b] + (1e-12 if a == b else 0.0)
        _inv3(A, Bi)
        for a in range(3):
            Bh[a] = Bi[a, 0] * h[j, 0] + Bi[a, 1] * h[j, 1] + Bi[a, 2] * h[j, 2]
        tot = 0.0
        totz0 = 0.0
        totz1 = 0.0
        totz2 = 0.0
        for s in range(S):
            w = iso[s, j]
            tot += w
            totz0 += w * z[s, j, 0]
            totz1 += w * z[s, j, 1]
            totz2 += w * z[s, j, 2]
        for s in range(S):
            w = iso[s, j]
            lo = tot - w
            for a in range(3):
                for b in range(3):
                    A[a, b] = Bi[a, b] + (lo if a == b else 0.0)
            _inv3(A, C[s, j])
            v0 = Bh[0] + totz0 - w * z[s, j, 0]
            v1 = Bh[1] + totz1 - w * z[s, j, 1]
            v2 = Bh[2] + totz2 - w * z[s, j, 2]
            for a in range(3):
                m[s, j, a] = C[s, j, a, 0] * v0 + C[s, j, a, 1] * v1 + C[s, j, a, 2] * v2
    return m, C


@njit(cache=True)
def swap_sums(z: Any, r: Any, ref: Any, C: Any, src: Any, dst: Any, left: Any, right: Any,
              chain_of_pair: Any, n_chains: int) -> tuple[Any, Any, Any]:
    """The swap detector's ``d_straight``, ``d_swapped`` and number of joint pairs tested,
    ``(S, n_chains)`` each (:meth:`kinect_eval.fusion.swaps.SwapDetector.statistics`, every
    chain pair at once): ``src``/``dst`` are the pairs' (L, L), (R, R), (R, L), (L, R)
    joints stacked (:func:`joint_nis`), ``left``/``right`` ``(n,)`` the pairs' joints,
    ``chain_of_pair`` ``(n,)`` their chain; a pair counts where both its joints are present
    (finite ``r``)."""
    S = z.shape[0]
    n = left.shape[0]
    d = joint_nis(z, r, ref, C, src, dst)
    st = np.zeros((S, n_chains))
    sw = np.zeros((S, n_chains))
    npair = np.zeros((S, n_chains), np.int64)
    for s in range(S):
        for p in range(n):
            if np.isfinite(r[s, left[p]]) and np.isfinite(r[s, right[p]]):
                c = chain_of_pair[p]
                st[s, c] += d[s, p] + d[s, n + p]
                sw[s, c] += d[s, 2 * n + p] + d[s, 3 * n + p]
                npair[s, c] += 1
    return st, sw, npair


@njit(cache=True)
def swap_decide(st: Any, sw: Any, npair: Any, state: Any, on: float, off: float,
                max_swapped: int) -> tuple[Any, Any, Any]:
    """The swap detector's hysteresis and at-most rule (:mod:`kinect_eval.fusion.swaps`, step 3) on
    :func:`swap_sums`'s output and the current ``state`` ``(S, n_chains)`` bool: returns the
    new state, ``delta`` (NaN where not tested: fewer than two joint pairs) and the rising
    edges. Where more than ``max_swapped`` cameras qualify for a chain, the ones with the
    largest ``delta`` are kept (ties: the lower sensor index)."""
    S, Cn = st.shape
    new = np.zeros((S, Cn), np.bool_)
    deltas = np.full((S, Cn), np.nan)
    rising = np.zeros((S, Cn), np.bool_)
    for c in range(Cn):
        count = 0
        for s in range(S):
            delta = st[s, c] - sw[s, c]
            tested = npair[s, c] >= 2
            if tested:
                deltas[s, c] = delta
            if state[s, c]:
                cand = tested and delta >= off
            else:
                cand = tested and delta > on
            new[s, c] = cand
            if cand:
                count += 1
        if count > max_swapped:
            keep = np.zeros(S, np.bool_)
            for _ in range(max_swapped):
                best = -1
                for s in range(S):
                    if new[s, c] and not keep[s]:
                        if best < 0 or st[s, c] - sw[s, c] > st[best, c] - sw[best, c]:
                            best = s
                keep[best] = True
            for s in range(S):
                new[s, c] = keep[s]
        for s in range(S):
            rising[s, c] = new[s, c] and not state[s, c]
    return new, deltas, rising
