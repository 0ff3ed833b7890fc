"""EKF steps against a plain Kalman filter, the Joseph form, RTS against the batch solution."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.errors import FusionError
from kinect_eval.fusion import ekf, kernels
from kinect_eval.fusion.model import load_model


def _spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def test_linear_model_equals_plain_kalman_filter(rng):
    n, m = 6, 4
    F = np.eye(n) + 0.05 * rng.normal(size=(n, n))
    Q = _spd(rng, n, 0.01)
    x = rng.normal(size=n)
    P = _spd(rng, n)
    xk, Pk = x.copy(), P.copy()
    for _ in range(50):
        H = rng.normal(size=(m, n))
        r = rng.uniform(0.1, 1.0, m)
        z = rng.normal(size=m)
        x, P = ekf.predict(x, P, Q, F)
        x, P, nis = ekf.update(x, P, z - H @ x, H, r)
        # textbook Kalman filter, standard covariance form
        xk = F @ xk
        Pk = F @ Pk @ F.T + Q
        S = H @ Pk @ H.T + np.diag(r)
        K = Pk @ H.T @ np.linalg.inv(S)
        np.testing.assert_allclose(ekf.kalman_gain(Pk, H, r), K, rtol=1e-9, atol=1e-12)
        y = z - H @ xk
        xk = xk + K @ y
        Pk = (np.eye(n) - K @ H) @ Pk
        np.testing.assert_allclose(x, xk, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P, Pk, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(nis, y @ np.linalg.solve(S, y), rtol=1e-9)


def test_predict_forms(rng):
    x = rng.normal(size=3)
    P = _spd(rng, 3)
    q = np.array([0.1, 0.2, 0.3])
    x1, P1 = ekf.predict(x, P, q)
    x2, P2 = ekf.predict(x, P, np.diag(q), np.eye(3))
    np.testing.assert_allclose(x1, x2)
    np.testing.assert_allclose(P1, P2)
    np.testing.assert_allclose(P1, P + np.diag(q))
    assert not np.shares_memory(P1, P)


def test_update_does_not_modify_inputs(rng):
    x = rng.normal(size=4)
    P = _spd(rng, 4)
    H = rng.normal(size=(3, 4))
    y = rng.normal(size=3)
    r = np.ones(3)
    copies = [a.copy() for a in (x, P, H, y, r)]
    ekf.update(x, P, y, H, r)
    for a, b in zip((x, P, H, y, r), copies, strict=True):
        np.testing.assert_array_equal(a, b)


def test_covariance_stays_spd_over_a_long_nonlinear_run():
    """The EKF on the human model, 1500 noisy frames with tiny and huge variances mixed."""
    model = load_model()
    act = model.observable
    kin = type(model.kinematics())(model, act)
    rng = np.random.default_rng(7)
    x = model.default_x[act].copy()
    n = x.size
    P = np.eye(n) * 0.04
    q = np.full(n, 1e-3)
    q[-model.n_lengths:] = 1e-9  # lengths nearly constant: a badly conditioned P
    truth = model.default_x[act].copy()
    for k in range(1500):
        truth[3:-model.n_lengths] += rng.normal(0, 0.02, n - 3 - model.n_lengths)
        truth = np.clip(truth, model.lower[act], model.upper[act])
        z = kin.positions(truth).ravel() + rng.normal(0, 0.03, 54)
        x, P = ekf.predict(x, P, q)
        if k % 50 == 0:
            np.linalg.cholesky(P)  # the prior is positive definite
        h, H = kin.evaluate(x)
        r = np.where(rng.random(54) < 0.1, 1e2, 1e-4)  # some rows nearly ignored
        x, P, _ = ekf.update(x, P, z - h, H, r)
        x, P = ekf.project_bounds(x, P, model.lower[act], model.upper[act])
        assert np.all(x >= model.lower[act]) and np.all(x <= model.upper[act])
        if k % 50 == 0 or k == 1499:
            np.testing.assert_array_equal(P, P.T)
            # positive definite, or semi-definite only along a bound just projected on
            ev = np.linalg.eigvalsh(P)
            assert ev.min() > -1e-12 * ev.max()
            free = np.diag(P) > 0
            np.linalg.cholesky(P[np.ix_(free, free)])


def test_rts_equals_batch_posterior_mean(rng):
    """For a linear-Gaussian random walk the RTS smoother equals the exact batch posterior."""
    N, p0, q, rv = 30, 2.0, 0.3, 0.5
    z = np.cumsum(rng.normal(0, np.sqrt(q), N)) + rng.normal(0, np.sqrt(rv), N)
    x, P = np.zeros(1), np.array([[p0]])
    xf = np.zeros((N, 1))
    Pf = np.zeros((N, 1, 1))
    Qs = np.full((N, 1), q)
    for k in range(N):
        if k > 0:
            x, P = ekf.predict(x, P, Qs[k])
        x, P, _ = ekf.update(x, P, z[k : k + 1] - x, np.ones((1, 1)), np.array([rv]))
        xf[k], Pf[k] = x, P
    xs, Ps = ekf.rts_smooth(xf, Pf, Qs, return_covariance=True)
    # batch: information matrix of the joint Gaussian over x_0..x_{N-1}
    L = np.zeros((N, N))
    L[0, 0] += 1 / p0
    for k in range(1, N):
        L[k, k] += 1 / q
        L[k - 1, k - 1] += 1 / q
        L[k, k - 1] -= 1 / q
        L[k - 1, k] -= 1 / q
    L += np.eye(N) / rv
    mean = np.linalg.solve(L, z / rv)
    np.testing.assert_allclose(xs[:, 0], mean, atol=1e-10)
    np.testing.assert_allclose(Ps[:, 0, 0], np.diag(np.linalg.inv(L)), atol=1e-10)
    # with a constant F given explicitly the result is the same
    xs2, _ = ekf.rts_smooth(xf, Pf, Qs, np.eye(1))
    np.testing.assert_allclose(xs2, xs, atol=1e-12)


def test_project_bounds_moves_correlated_states():
    P = np.array([[1.0, 0.9], [0.9, 1.0]])
    x = np.array([2.0, 1.0])
    lo, hi = np.array([-1.0, -5.0]), np.array([1.0, 5.0])
    out, Pc = ekf.project_bounds(x, P, lo, hi)
    assert out[0] == 1.0
    np.testing.assert_allclose(out[1], 1.0 - 0.9 * 1.0)
    # covariance conditioned on x0 = 1: the Schur complement
    np.testing.assert_allclose(Pc, [[0.0, 0.0], [0.0, 1.0 - 0.81]], atol=1e-15)
    same, Ps = ekf.project_bounds(out, Pc, lo, hi)
    assert same is out and Ps is Pc


def test_project_bounds_several_bounds_is_the_conditional_gaussian():
    """Two violated bounds of a random 6-state Gaussian: the projected mean and covariance are
    the conditional ones, computed here with an explicit inverse (an independent route)."""
    rng = np.random.default_rng(3)
    M = rng.normal(size=(6, 6))
    P = M @ M.T + 0.5 * np.eye(6)
    x = np.array([1.5, 0.2, -2.0, 0.3, 0.1, 0.0])
    lo, hi = np.full(4, -1.0), np.full(4, 1.0)  # bounds on the first 4 states
    out, Pc = ekf.project_bounds(x, P, lo, hi)
    A, b = [0, 2], np.array([1.0, -1.0])
    Pinv = np.linalg.inv(P[np.ix_(A, A)])
    np.testing.assert_allclose(out, x - P[:, A] @ Pinv @ (x[A] - b), atol=1e-12)
    cond = P - P[:, A] @ Pinv @ P[A, :]
    cond[A, :] = 0.0
    cond[:, A] = 0.0
    np.testing.assert_allclose(Pc, cond, atol=1e-12)
    assert np.array_equal(Pc, Pc.T)
    assert lo[0] <= out[0] <= hi[0] and lo[2] <= out[2] <= hi[2]


def test_project_bounds_semidefinite_block_is_only_clipped():
    """Two violated bounds on perfectly correlated states (``P[A, A]`` singular): no factor,
    so the state is clipped and the covariance left as it is."""
    P = np.array([[1.0, 1.0, 0.5], [1.0, 1.0, 0.5], [0.5, 0.5, 1.0]])
    x = np.array([2.0, 3.0, 0.0])
    out, Pc = ekf.project_bounds(x, P, np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    np.testing.assert_array_equal(out, [1.0, 1.0, 0.0])
    assert Pc is P


def test_ou_velocity_discretisation_equals_van_loan():
    """Exact F and Q of the damped constant-velocity model against Van Loan's method (matrix
    exponential of the continuous model: an independent computation)."""
    from scipy.linalg import expm

    cases = ((1 / 30, 0.5, 0.25, 25.0), (0.2, 0.05, 0.0, 9.0), (1e-4, 2.0, 1.0, 1.0))
    for dt, tau, qx, qv in cases:
        A = np.array([[0.0, 1.0], [0.0, -1.0 / tau]])
        Qc = np.diag([qx, qv])
        M = np.zeros((4, 4))
        M[:2, :2] = -A
        M[:2, 2:] = Qc
        M[2:, 2:] = A.T
        C = expm(M * dt)
        F_ref = C[2:, 2:].T
        Q_ref = F_ref @ C[:2, 2:]
        f12, f22, q11, q12, q22 = ekf.ou_velocity_discretisation(
            dt, tau, np.array([qx]), np.array([qv]))
        np.testing.assert_allclose([[1.0, f12], [0.0, f22]], F_ref, rtol=1e-10, atol=1e-15)
        Q = np.array([[q11[0], q12[0]], [q12[0], q22[0]]])
        np.testing.assert_allclose(Q, Q_ref, rtol=1e-7, atol=1e-18)


def test_solve_spd_raises_on_an_indefinite_matrix():
    S = np.array([[1.0, 2.0], [2.0, 1.0]])  # eigenvalues 3, -1
    with pytest.raises(FusionError, match="not positive definite"):
        ekf.solve_spd(S, np.eye(2))
    np.testing.assert_allclose(ekf.solve_spd(np.diag([2.0, 4.0]), np.ones(2)), [0.5, 0.25])


def _model_generated(q_scale, n_frames=300, n_sensors=2, sigma=0.05, seed=3):
    """Data from the filter's own model: a random walk with the filter's Q, measurements
    h(x) + N(0, R) with the filter's R; no bounds."""
    model = load_model()
    act = model.observable
    kin = type(model.kinematics())(model, act)
    rng = np.random.default_rng(seed)
    dt = 1 / 30
    root = np.arange(int(act.sum())) < model.n_root
    lng = np.arange(int(act.sum())) >= int(act.sum()) - model.n_lengths
    q = np.where(root, 0.15 ** 2, np.where(lng, 0.002 ** 2, q_scale ** 2)) * dt
    p0 = np.where(root, 0.05 ** 2, np.where(lng, 0.02 ** 2, 0.2 ** 2))
    x0 = model.default_x[act].copy()
    for name in ("knee_flexion_r", "knee_flexion_l", "elbow_flexion_r", "elbow_flexion_l"):
        x0[int(np.flatnonzero(act).tolist().index(model.index(name)))] = 0.6
    xt = x0 + rng.normal(0, np.sqrt(p0))
    z = np.zeros((n_sensors, n_frames, 54))
    for k in range(n_frames):
        if k:
            xt = xt + rng.normal(0, np.sqrt(q))
        h, _ = kin.evaluate(xt)
        z[:, k] = h + rng.normal(0, sigma, (n_sensors, 54))
    info = np.full(z.shape, 1 / sigma ** 2)
    return x0, np.diag(p0), z, info, kin, np.tile(q, (n_frames, 1))


def test_filter_is_consistent_on_its_own_model():
    """Mean NIS per row in its 95 % chi-square interval (fused update and each sensor's own
    innovation), and the 0.999 gate's false alarms within binomial bounds of 0.001."""
    from scipy.stats import binom, chi2

    x0, P0, z, info, kin, Q = _model_generated(q_scale=0.05)
    thr = float(chi2.ppf(0.999, 3))
    out = ekf.batch_filter(x0, P0, z, info, kin, Q, gate_threshold=thr)
    rows = int(out.n_rows.sum())
    assert rows == z.shape[1] * 54
    mean = np.nansum(out.nis) / rows
    lo, hi = chi2.ppf([0.025, 0.975], rows) / rows
    assert lo < mean < hi, (mean, lo, hi)
    for s in range(z.shape[0]):
        rs = int(out.sensor_rows[:, s].sum())
        ms = np.nansum(out.sensor_nis[:, s]) / rs
        lo_s, hi_s = chi2.ppf([0.025, 0.975], rs) / rs
        assert lo_s < ms < hi_s, (s, ms, lo_s, hi_s)
    tests = out.gated.size
    blo, bhi = binom.ppf([0.005, 0.995], tests, 0.001)
    assert blo <= out.gated.sum() <= bhi, (out.gated.sum(), blo, bhi)
    # the test can fail: R twice too large puts the NIS far below its interval, and no gate
    # fires
    out2 = ekf.batch_filter(x0, P0, z, info / 2.0, kin, Q, gate_threshold=thr)
    assert np.nansum(out2.nis) / rows < 0.6 and out2.gated.sum() < blo


def test_rts_from_float32_covariances_and_a_schedule():
    """The smoother on the human model's filtered run: covariances kept in float32 move the
    smoothed joint centres < 1e-5 m (0.01 mm) against float64; Q given as a table + schedule
    equals Q per frame."""
    x0, P0, z, info, kin, Q = _model_generated(q_scale=0.3, n_frames=150, seed=4)
    out = ekf.batch_filter(x0, P0, z, info, kin, Q, keep_covariances=True)
    out32 = ekf.batch_filter(x0, P0, z, info, kin, Q, keep_covariances=True,
                             covariance_dtype=np.float32)
    assert out32.P.dtype == np.float32 and out32.P.nbytes * 2 == out.P.nbytes
    np.testing.assert_array_equal(out32.x, out.x)
    xs, _ = ekf.rts_smooth(out.x, out.P, Q)
    xs32, _ = ekf.rts_smooth(out32.x, out32.P, Q)
    pos = np.array([kin.evaluate(x)[0].copy() for x in xs])
    pos32 = np.array([kin.evaluate(x)[0].copy() for x in xs32])
    assert 0 < np.abs(pos - pos32).max() < 1e-5
    # one Q row for every frame (all dt equal) through a schedule
    xs_s, _ = ekf.rts_smooth(out.x, out.P, Q[1:2], schedule=np.zeros(len(Q), dtype=int))
    np.testing.assert_allclose(xs_s, xs, atol=1e-12)


def test_packed_covariances_keep_the_smoother_s_answer():
    """Upper triangles only (half the memory): in float64 the smoothed states equal the full
    matrices' (a covariance is symmetric); in float32 the joint centres stay < 1e-5 m of the
    float64 smoother, and the storage is n(n+1)/2 values per frame."""
    x0, P0, z, info, kin, Q = _model_generated(q_scale=0.3, n_frames=120, seed=6)
    out = ekf.batch_filter(x0, P0, z, info, kin, Q, keep_covariances=True)
    pk = ekf.batch_filter(x0, P0, z, info, kin, Q, keep_covariances=True,
                          packed_covariances=True)
    pk32 = ekf.batch_filter(x0, P0, z, info, kin, Q, keep_covariances=True,
                            covariance_dtype=np.float32, packed_covariances=True)
    n = x0.size
    assert isinstance(pk.P, ekf.PackedCovariances) and pk.P.shape == out.P.shape
    assert pk32.P.nbytes == 120 * n * (n + 1) // 2 * 4
    np.testing.assert_array_equal(pk.x, out.x)
    for k in (0, 57, -1):  # the full matrix back, symmetric, negative index too
        np.testing.assert_allclose(pk.P[k], out.P[k], rtol=0, atol=1e-14)
        np.testing.assert_array_equal(pk.P[k], pk.P[k].T)
    np.testing.assert_allclose(np.asarray(pk.P), out.P, atol=1e-14)
    xs, _ = ekf.rts_smooth(out.x, out.P, Q)
    xs_pk, _ = ekf.rts_smooth(pk.x, pk.P, Q)
    np.testing.assert_allclose(xs_pk, xs, atol=1e-10)
    xs32, _ = ekf.rts_smooth(pk32.x, pk32.P, Q)
    pos = np.array([kin.evaluate(x)[0].copy() for x in xs])
    pos32 = np.array([kin.evaluate(x)[0].copy() for x in xs32])
    assert np.abs(pos - pos32).max() < 1e-5


def _textbook_joseph(x, P, y, H, r):
    """The Joseph-form update as in a textbook, on the rows given."""
    S = H @ P @ H.T + np.diag(r)
    K = P @ H.T @ np.linalg.inv(S)
    A = np.eye(len(x)) - K @ H
    return x + K @ y, A @ P @ A.T + K @ np.diag(r) @ K.T, float(y @ np.linalg.solve(S, y))


def test_information_update_equals_textbook_joseph(rng):
    """The whitened information form (batch_filter's fast path, compiled in
    kernels.update_frame) against a Joseph update written here, on random SPD data: all rows,
    missing rows (w = 0), H of the leading states only (n_h < n, the CV model); and each
    sensor's NIS (kernels.update_frame) against its own innovation covariance, computed
    here."""
    m = 12
    for n, nh in ((9, 9), (8, 8), (14, 9)):
        for _ in range(5):
            x = rng.normal(size=n)
            P = _spd(rng, n, rng.uniform(0.01, 10.0))
            H = rng.normal(size=(m, nh))
            w = rng.uniform(0.1, 100.0, m)
            w[rng.random(m) < 0.3] = 0.0
            w[0] = 1.0
            y = rng.normal(size=m)
            y_any = np.where(w > 0, y, 1e3)  # any finite value where w = 0
            Hn = np.zeros((m, n))
            Hn[:, :nh] = H
            rows = w > 0
            xt, Pt, nist = _textbook_joseph(x, P, y[rows], Hn[rows], 1.0 / w[rows])
            xi, Pi, nisi = ekf.information_update(x, P, y_any, H, w)
            np.testing.assert_allclose(xi, xt, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(Pi, Pt, rtol=1e-9, atol=1e-11)
            np.testing.assert_array_equal(Pi, Pi.T)
            assert np.linalg.eigvalsh(Pi).min() > 0
            np.testing.assert_allclose(nisi, nist, rtol=1e-9)
            # Joseph form of the module gives the same
            xj, Pj, nisj = ekf.update(x, P, y[rows], Hn[rows], 1.0 / w[rows])
            np.testing.assert_allclose(xi, xj, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(Pi, Pj, rtol=1e-9, atol=1e-11)
            # three sensors (one without rows on some draws): the fused update of their sum,
            # and each one's NIS against the same prior; NaN marks where a sensor has no
            # value, h is the prediction
            h = rng.normal(size=m)
            ws = rng.uniform(0.1, 10.0, (3, m)) * (rng.random((3, m)) < 0.8)
            if rng.random() < 0.3:
                ws[1] = 0.0
            zs = np.where(ws > 0, h + rng.normal(size=(3, m)), np.nan)
            wf = ws.sum(axis=0)
            zf = np.where(wf > 0, np.nansum(np.nan_to_num(zs) * ws, axis=0)
                          / np.where(wf > 0, wf, 1.0), 0.0)
            status, xk, Pk, nisk, s_nis, s_rows = kernels.update_frame(
                x, P, np.ascontiguousarray(H), h, zf, wf, zs, ws, np.empty((0, 0)),
                np.empty((m, nh)))
            assert status == 0
            rf = wf > 0
            xt, Pt, nist = _textbook_joseph(x, P, (zf - h)[rf], Hn[rf], 1.0 / wf[rf])
            np.testing.assert_allclose(xk, xt, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(Pk, Pt, rtol=1e-9, atol=1e-11)
            np.testing.assert_allclose(nisk, nist, rtol=1e-9)
            for kk in range(3):
                rk = ws[kk] > 0
                assert s_rows[kk] == rk.sum()
                if not rk.any():
                    assert np.isnan(s_nis[kk])
                    continue
                Sk = Hn[rk] @ P @ Hn[rk].T + np.diag(1.0 / ws[kk, rk])
                yk = zs[kk, rk] - h[rk]
                np.testing.assert_allclose(s_nis[kk], yk @ np.linalg.solve(Sk, yk),
                                           rtol=1e-9, atol=1e-12)
    with pytest.raises(FusionError, match="not positive definite"):
        ekf.information_update(np.zeros(2), np.diag([1.0, 0.0]), np.ones(1),
                               np.ones((1, 2)), np.ones(1))


def test_batch_filter_information_form_equals_joseph_form():
    """The whole filter on the human model (two sensors, rows missing, bounds, the gate):
    the default information form and form='joseph' give the same states (< 1e-9 m on the
    joint centres), the same NIS (fused and per sensor), rows and gate decisions."""
    from scipy.stats import chi2

    x0, P0, z, info, kin, Q = _model_generated(q_scale=0.3, n_frames=200, seed=7)
    rng = np.random.default_rng(8)
    info = info * (rng.random(info.shape[:2] + (18,)) > 0.1).repeat(3, axis=2)
    info[:, 50:53] = 0.0  # frames without any measurement
    model = load_model()
    act = model.observable
    kw = dict(lower=model.lower[act], upper=model.upper[act],
              gate_threshold=float(chi2.ppf(0.99, 3)))
    a = ekf.batch_filter(x0, P0, z, info, kin, Q, **kw)
    b = ekf.batch_filter(x0, P0, z, info, kin, Q, form="joseph", **kw)
    pa = np.array([kin.evaluate(x)[0].copy() for x in a.x])
    pb = np.array([kin.evaluate(x)[0].copy() for x in b.x])
    assert np.abs(pa - pb).max() < 1e-9
    np.testing.assert_allclose(a.P_final, b.P_final, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(a.nis, b.nis, rtol=1e-8)
    np.testing.assert_allclose(a.sensor_nis, b.sensor_nis, rtol=1e-8)
    np.testing.assert_array_equal(a.sensor_rows, b.sensor_rows)
    np.testing.assert_array_equal(a.n_rows, b.n_rows)
    np.testing.assert_array_equal(a.gated, b.gated)
    assert a.gated.any() and (a.n_rows < 54).any() and np.isnan(a.nis[50:53]).all()
    # one sensor: its NIS is the update's own
    a1 = ekf.batch_filter(x0, P0, z[:1], info[:1], kin, Q, **kw)
    b1 = ekf.batch_filter(x0, P0, z[:1], info[:1], kin, Q, form="joseph", **kw)
    np.testing.assert_allclose(a1.x, b1.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a1.sensor_nis, b1.sensor_nis, rtol=1e-8)
    np.testing.assert_array_equal(a1.sensor_rows, b1.sensor_rows)
    with pytest.raises(ValueError, match="form"):
        ekf.batch_filter(x0, P0, z, info, kin, Q, form="kalman")


def test_semidefinite_prior_with_unmeasured_trailing_states_falls_back_to_joseph():
    """States beyond the measurement function's n_h (as _cv's velocities) and a prior only
    semi-definite (a state with zero variance and no process noise): the information form
    falls back to the Joseph form on those frames with H padded to all n states, and gives
    what form='joseph' gives (it raised a numpy shape error before)."""
    x0, P0, z, info, kin, Q = _model_generated(q_scale=0.3, n_frames=20, seed=5)
    n_h = x0.size
    x0e = np.concatenate([x0, np.zeros(2)])
    P0e = np.zeros((n_h + 2, n_h + 2))
    P0e[:n_h, :n_h] = P0
    P0e[n_h:, n_h:] = np.eye(2)
    P0e[0, :] = P0e[:, 0] = 0.0  # no variance on the first state ...
    Qe = np.hstack([Q, np.full((Q.shape[0], 2), 1e-3)])
    Qe[:, 0] = 0.0  # ... and none added: the prior stays semi-definite
    a = ekf.batch_filter(x0e, P0e, z, info, kin, Qe, n_h=n_h)
    b = ekf.batch_filter(x0e, P0e, z, info, kin, Qe, n_h=n_h, form="joseph")
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    assert (a.x[:, 0] == x0e[0]).all()
