"""The cameras' noise estimated from the session (kinect_eval.fusion.noise) against variances
the test draws: jitter, levels, the split of two cameras' disagreement, three cameras."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from kinect_eval.errors import FusionError
from kinect_eval.fusion.noise import (
    estimate_noise,
    jitter_residuals,
    split_variances,
)

J = 6
FPS = 30.0


@dataclass(frozen=True)
class _S:
    sensor_id: str
    names: tuple[str, ...]
    time_s: np.ndarray
    positions_m: np.ndarray
    level: np.ndarray


def _truth(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(n, J, 3)`` smooth joint paths (sums of slow sines, about 0.3 m and 0.5 Hz)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    amp = rng.uniform(0.05, 0.3, (J, 3))
    f = rng.uniform(0.1, 0.6, (J, 3))
    ph = rng.uniform(0, 2 * np.pi, (J, 3))
    x = amp * np.sin(2 * np.pi * f * t[:, None, None] + ph) + rng.normal(0, 1, (J, 3))
    return t, x


def _ar1(rng: np.random.Generator, n: int, sd: float, tau_s: float) -> np.ndarray:
    """``(n, J, 3)`` stationary AR(1) noise of standard deviation ``sd``, time constant tau."""
    a = np.exp(-1.0 / (FPS * tau_s))
    e = rng.normal(0, sd * np.sqrt(1 - a * a), (n, J, 3))
    out = np.empty_like(e)
    out[0] = rng.normal(0, sd, (J, 3))
    for k in range(1, n):
        out[k] = a * out[k - 1] + e[k]
    return out


def _cams(sds, n=6000, seed=1, slow=None, levels=None):
    t, x = _truth(n)
    rng = np.random.default_rng(seed)
    names = tuple(f"j{i}" for i in range(J))
    out = []
    for i, sd in enumerate(sds):
        sd = np.broadcast_to(np.asarray(sd, dtype=float), (n, J))[..., None]
        p = x + rng.normal(0, 1, x.shape) * sd
        if slow is not None and slow[i]:
            p = p + _ar1(rng, n, slow[i], 0.5)
        lev = np.full((n, J), 2, np.int8) if levels is None else levels[i]
        out.append(_S(f"c{i}", names, t, p, lev))
    return out


def test_jitter_of_a_quadratic_path_is_zero_and_white_noise_is_recovered():
    t = np.arange(400) / FPS
    quad = (0.3 + 0.8 * t - 1.7 * t ** 2)[:, None, None] * np.ones((1, 2, 3))
    assert np.nanmax(jitter_residuals(quad, t)) < 1e-20
    rng = np.random.default_rng(3)
    _, x = _truth(20000)
    r = jitter_residuals(x + rng.normal(0, 0.02, x.shape), np.arange(20000) / FPS)
    # median of chi2_3 computed here, not taken from the module
    med = float(np.median(np.sum(rng.normal(size=(200000, 3)) ** 2, axis=1)))
    assert np.nanmedian(r) / med == pytest.approx(0.02 ** 2, rel=0.05)
    # a gap in the timing and a missing sample leave their windows out
    tg = t.copy()
    tg[200:] += 0.5
    qg = quad.copy()
    qg[100, 0] = np.nan
    rg = jitter_residuals(qg, tg)
    assert np.isnan(rg[198:202]).all() and np.isnan(rg[98:103, 0]).all()
    assert np.isfinite(rg[98:103, 1]).all()


def test_two_cameras_of_white_noise_each_recovered_within_10_percent():
    cams = _cams([0.01, 0.04])
    est = estimate_noise([cams], sigma_tracked_m=0.03, sigma_inferred_m=0.06,
                         delta_max_s=0.02)
    np.testing.assert_allclose(est.variance_m2[0, :, 2], 0.01 ** 2, rtol=0.1)
    np.testing.assert_allclose(est.variance_m2[1, :, 2], 0.04 ** 2, rtol=0.1)
    assert np.isnan(est.variance_m2[:, :, 1]).all()  # no inferred sample: no estimate
    assert not est.fallback[:, :, 2].any()


def test_levels_per_camera_and_joint():
    """Camera 0's first three joints are three times noisier on the frames flagged Inferred
    (runs of one second, 40 % of the time); camera 1 is uniform: each level's variance
    comes back."""
    n = 9000
    rng = np.random.default_rng(7)
    lev0 = np.full((n, J), 2, np.int8)
    runs = np.where(rng.random((n // 30, 3)) < 0.4, 1, 2)
    lev0[:, :3] = np.repeat(runs, 30, axis=0)
    sd0 = np.where(lev0 == 1, 0.06, 0.02)
    cams = _cams([sd0, 0.02], n=n, levels=[lev0, np.full((n, J), 2, np.int8)])
    est = estimate_noise([cams], sigma_tracked_m=0.03, sigma_inferred_m=0.06,
                         delta_max_s=0.02)
    np.testing.assert_allclose(est.variance_m2[0, :3, 1], 0.06 ** 2, rtol=0.1)
    np.testing.assert_allclose(est.variance_m2[0, :, 2], 0.02 ** 2, rtol=0.1)
    np.testing.assert_allclose(est.variance_m2[1, :, 2], 0.02 ** 2, rtol=0.1)


def test_slow_errors_the_sum_is_observed_the_split_follows_the_jitter():
    """A slow error (AR(1), tau 0.5 s) that jitter cannot see: when it scales with each
    camera's jitter (the prior's assumption) both totals come back; when it sits on one
    camera only, the sum of the two still does but the split is the prior's (the data
    cannot tell which camera is worse: documented)."""
    w = [0.01, 0.02]
    prop = _cams(w, n=12000, slow=[0.03, 0.06])
    est = estimate_noise([prop], sigma_tracked_m=0.03, sigma_inferred_m=0.06,
                         delta_max_s=0.02)
    for i in range(2):
        np.testing.assert_allclose(est.variance_m2[i, :, 2], w[i] ** 2 + (3 * w[i]) ** 2,
                                   rtol=0.15)
    one = _cams(w, n=12000, slow=[0.0, 0.06])
    est1 = estimate_noise([one], sigma_tracked_m=0.03, sigma_inferred_m=0.06,
                          delta_max_s=0.02)
    total = w[0] ** 2 + w[1] ** 2 + 0.06 ** 2
    np.testing.assert_allclose(est1.variance_m2[:, :, 2].sum(axis=0), total, rtol=0.15)
    assert (est1.variance_m2[0, :, 2] > 1.5 * w[0] ** 2).all()  # the prior's share


def test_three_cameras_identify_a_slow_error_on_one_camera():
    w = [0.01, 0.01, 0.01]
    cams = _cams(w, n=12000, slow=[0.0, 0.05, 0.0])
    est = estimate_noise([cams], sigma_tracked_m=0.03, sigma_inferred_m=0.06,
                         delta_max_s=0.02)
    np.testing.assert_allclose(est.variance_m2[1, :, 2], 0.01 ** 2 + 0.05 ** 2, rtol=0.15)
    np.testing.assert_allclose(est.variance_m2[[0, 2], :, 2], 0.01 ** 2, rtol=0.3)


def test_trials_are_pooled_and_must_hold_the_same_cameras():
    a = _cams([0.01, 0.04], n=3000, seed=1)
    b = _cams([0.01, 0.04], n=3000, seed=2)
    est = estimate_noise([a, b], sigma_tracked_m=0.03, sigma_inferred_m=0.06,
                         delta_max_s=0.02)
    assert est.trials == 2
    assert est.n_jitter[0, 0, 2] == 2 * (3000 - 4)
    with pytest.raises(FusionError, match="same cameras"):
        estimate_noise([a, b[:1]], sigma_tracked_m=0.03, sigma_inferred_m=0.06,
                       delta_max_s=0.02)


def test_split_solves_the_observed_directions_exactly():
    """Exact sums for all four level combinations of two cameras: the inferred-minus-tracked
    difference of each camera is observed and comes back exactly, whatever the prior."""
    v = np.array([[np.nan, 0.019, 0.011], [np.nan, 0.004, 0.002]])
    rows = [(0, x, 1, y, v[0, x] + v[1, y], 1000) for x in (1, 2) for y in (1, 2)]
    jit = np.array([[np.nan, 1e-5, 1e-5], [np.nan, 1e-5, 1e-5]])  # floors below the truth
    got = split_variances(jit, rows)
    assert got[0, 1] - got[0, 2] == pytest.approx(v[0, 1] - v[0, 2], abs=1e-9)
    assert got[1, 1] - got[1, 2] == pytest.approx(v[1, 1] - v[1, 2], abs=1e-9)
    for x in (1, 2):
        for y in (1, 2):
            assert got[0, x] + got[1, y] == pytest.approx(v[0, x] + v[1, y], abs=1e-6)


def test_fusion_with_the_session_estimate_weights_the_better_camera(uniform):
    """Two cameras, one four times noisier, the same configured R: the session estimate
    moves the weight to the better one (fused error below the fixed R's)."""
    from kinect_eval.fusion.engine import fuse

    from .test_adaptive_r import _trial

    model, truth, cams = _trial((0.01, 0.04))

    def err(p: np.ndarray) -> float:
        return float(np.linalg.norm(p - truth, axis=2)[60:].mean())

    fixed = fuse(cams, model, "noH", uniform(sigma_tracked_m=0.03))
    own = fuse(cams, model, "noH", uniform(sigma_tracked_m=0.03, noise="session"))
    assert err(own.positions_m) < 0.8 * err(fixed.positions_m)
    assert err(own.positions_m) < err(cams[0].positions_m)
