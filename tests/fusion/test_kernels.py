"""The compiled kernels' failure paths, and the filter's fallback around them.

Their arithmetic is checked elsewhere against computations written in the tests:
``kernels.update_frame`` against a textbook Joseph update and each sensor's own innovation
covariance (``test_ekf.py``), ``kernels.project_bounds`` against the conditional Gaussian
(``test_ekf.py``), ``kernels.point_jacobian`` against finite differences and pinocchio's own
joint Jacobians (``test_kinematics.py``), ``kernels.length_rows`` against finite differences
(``test_fusion_lengths.py``).
"""

import numpy as np
import pytest

from kinect_eval.errors import FusionError
from kinect_eval.fusion import ekf, kernels


def _args(n=5, m=6, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    P = A @ A.T + 0.1 * np.eye(n)
    H = rng.normal(size=(m, n))
    w = rng.uniform(0.5, 2.0, m)
    return np.zeros(n), P, H, np.zeros(m), rng.normal(size=m), w


def test_update_frame_reports_an_indefinite_prior_and_changes_nothing():
    x, P, H, h, z, w = _args()
    P_bad = P.copy()
    P_bad[0, 0] = -1.0
    status, x1, P1, nis, _, _ = kernels.update_frame(
        x, P_bad, H, h, z, w, np.empty((0, 6)), np.empty((0, 6)), np.empty((0, 0)),
        np.empty((6, 5)))
    assert status == 1 and np.isnan(nis)
    assert x1 is x and P1 is P_bad
    with pytest.raises(FusionError, match="prior covariance is not positive definite"):
        ekf.information_update(x, P_bad, z - h, H, w)


def test_update_frame_reports_non_finite_values():
    """A NaN in the Jacobian, in a measurement that has information, or in the prior is an
    error (LAPACK's Cholesky passes NaN through without a failure code), not a NaN state;
    a NaN where the information is 0 is ignored."""
    e6, none = np.empty((0, 6)), np.empty((0, 0))
    for where in ("H", "z", "P"):
        x, P, H, h, z, w = _args()
        {"H": H, "P": P}.get(where, z.reshape(1, -1))[0, 1] = np.nan
        P[1, 0] = P[0, 1]  # P stays symmetric
        status, x1, *_ = kernels.update_frame(x, P, H, h, z, w, e6, e6, none, np.empty((6, 5)))
        assert status == 2, where
        with pytest.raises(FusionError, match="non-finite"):
            ekf.information_update(x, P, z - h, H, w)
    x, P, H, h, z, w = _args()
    z[1], w[1] = np.nan, 0.0
    status, x1, P1, nis, _, _ = kernels.update_frame(x, P, H, h, z, w, e6, e6, none,
                                                     np.empty((6, 5)))
    assert status == 0 and np.isfinite(x1).all() and np.isfinite(nis)


class _Linear:
    def __init__(self, H):
        self.H = H

    def evaluate(self, x):
        return self.H @ x, self.H


def test_batch_filter_falls_back_to_joseph_on_a_semidefinite_prior():
    """With Q = 0 a projected state keeps zero variance: the information form cannot factor
    the prior, and the Joseph form takes that frame (the same result as form='joseph')."""
    rng = np.random.default_rng(1)
    n, m, N = 4, 6, 20
    H = rng.normal(size=(m, n))
    truth = np.array([0.9, 0.0, 0.2, -0.3])
    z = (H @ truth)[None, None, :] + rng.normal(0, 0.05, (1, N, m))
    info = np.full((1, N, m), 400.0)
    lower, upper = np.full(n, -0.5), np.full(n, 0.5)  # the first state sits on its bound
    Q = np.zeros((N, n))
    out = ekf.batch_filter(np.zeros(n), np.eye(n), z, info, _Linear(H), Q, lower=lower,
                           upper=upper)
    ref = ekf.batch_filter(np.zeros(n), np.eye(n), z, info, _Linear(H), Q, lower=lower,
                           upper=upper, form="joseph")
    assert out.P_final[0, 0] == 0.0  # the bound left no variance: the prior is semi-definite
    np.testing.assert_allclose(out.x, ref.x, atol=1e-10)
    np.testing.assert_allclose(out.nis, ref.nis, rtol=1e-8)
    np.testing.assert_allclose(out.x[:, 0], 0.5, atol=1e-12)


def test_cholesky_matches_numpy_and_reports_failures():
    """The kernels' own Cholesky factor (dot-product order, reassociated sums) against
    numpy's LAPACK one on SPD matrices of the filter's sizes, and its codes: the failing
    column + 1 for a matrix that is not positive definite (where numpy raises), -1 for NaN or
    an infinity anywhere in the lower triangle."""
    rng = np.random.default_rng(7)
    for n in (1, 3, 45, 60):
        M = rng.normal(size=(n, 2 * n))
        A = M @ M.T / n + 1e-3 * np.eye(n)
        L = A.copy()
        assert kernels._cholesky(L) == 0
        ref = np.linalg.cholesky(A)
        assert np.abs(L - ref).max() <= 1e-12 * np.abs(ref).max()
        assert np.all(np.triu(L, 1) == 0.0)
    M = rng.normal(size=(8, 16))
    A = M @ M.T
    B = A.copy()
    B[5, 5] = -1.0  # leading 5 x 5 block still positive definite
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(B)
    assert kernels._cholesky(B.copy()) == 6
    for i, j, v in ((2, 2, np.nan), (6, 1, np.nan), (3, 3, np.inf), (7, 2, np.inf),
                    (7, 2, -np.inf)):
        B = A.copy()
        B[i, j] = B[j, i] = v
        assert kernels._cholesky(B) == -1, (i, j, v)
