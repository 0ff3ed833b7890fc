"""EKF steps against a plain Kalman filter, the Joseph form, RTS against the batch solution."""

from __future__ import annotations

import numpy as np

from kinect_eval import ekf
from kinect_eval.kinematics import load_model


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
        y = z - H @ xk
        xk = xk + K @ y
        Pk = (np.eye(n) - K @ H) @ Pk
        np.testing.assert_allclose(x, xk, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(P, Pk, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(nis, y @ np.linalg.solve(S, y), rtol=1e-9)
        np.testing.assert_allclose(ekf.kalman_gain(Pk, H, r).shape, (n, m))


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
