"""Adaptive R (kinect_eval.fusion.adaptive_r): the estimate recovers the noise that generated the
data,
whatever the configured R, and the fused result gets better when the configured R is wrong."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.errors import FusionError
from kinect_eval.fusion.adaptive_r import AdaptiveR


def _trial(sd_m: tuple[float, ...], seed: int = 5, n: int = 450):
    from kinect_eval.fusion.engine import FUSED_JOINTS, SensorStream, load_model

    model = load_model()
    kin = model.kinematics()
    t = np.arange(n) / 30.0
    x = np.tile(model.default_x, (n, 1))
    x[:, model.index("knee_flexion_r")] = 0.6 + 0.5 * np.sin(2 * np.pi * 0.5 * t)
    x[:, model.index("elbow_flexion_l")] = 0.8 + 0.4 * np.sin(2 * np.pi * 0.3 * t)
    x[:, model.index("shoulder_abduction_l")] = 1.2 * (1 - np.cos(2 * np.pi * 0.3 * t)) / 2
    truth = np.stack([kin.positions(xx) for xx in x])
    rng = np.random.default_rng(seed)
    cams = [SensorStream(f"c{i}", "kinect2", FUSED_JOINTS, t,
                         truth + rng.normal(0, sd, truth.shape), np.full((n, 18), 2, np.int8),
                         np.full(n, 2.5), np.full(n, 1.4), np.ones(n))
            for i, sd in enumerate(sd_m)]
    return model, truth, cams


@pytest.mark.parametrize("true_sd", [0.03, 0.08])
def test_one_camera_scale_converges_to_the_generating_noise(true_sd, uniform):
    from kinect_eval.fusion.engine import fuse

    model, truth, cams = _trial((true_sd,))
    cfg = uniform(sigma_tracked_m=0.03)
    res = fuse(cams, model, "noH_ar", cfg)
    expected = (true_sd / 0.03) ** 2  # from the simulation, not from the code
    assert np.median(res.r_scale[0]) == pytest.approx(expected, rel=0.1)
    if true_sd > 0.03:
        # R too small by 7x: the fixed filter's NIS is far above 1, the adaptive one's near 1
        fixed = fuse(cams, model, "noH", cfg)
        assert np.nanmean(fixed.nis[-150:]) > 4.0
        assert 0.7 < np.nanmean(res.nis[-150:]) < 1.3

        def err(p: np.ndarray) -> float:
            return float(np.linalg.norm(p - truth, axis=2)[60:].mean())

        assert err(res.positions_m) < 0.9 * err(fixed.positions_m)


def test_one_camera_bias_shrinks_with_the_process_noise(uniform):
    """The post-fit rule is low by (B+ of the filter - B+ of the truth) / R0: with a process
    noise far above the motion's (q_angle 0.5 rad/sqrt(s) on slow sines) the estimate of a
    true 1.0 is about 0.91; with q_angle 0.1 it is within 3 %."""
    from kinect_eval.fusion.engine import fuse

    model, truth, cams = _trial((0.03,))
    loose = fuse(cams, model, "noH_ar", uniform(sigma_tracked_m=0.03))
    tight = fuse(cams, model, "noH_ar", uniform(sigma_tracked_m=0.03,
                                                 q_angle_rad_per_sqrt_s=0.1))
    assert 0.85 < np.median(loose.r_scale[0]) < 0.95
    assert np.median(tight.r_scale[0]) == pytest.approx(1.0, rel=0.03)


def test_adaptive_r_helps_when_the_configured_r_is_wrong(uniform):
    """Two cameras, one four times noisier, the configured R the same for both: the
    per-sensor scale moves weight to the better camera and the fused error drops."""
    from kinect_eval.fusion.engine import fuse

    model, truth, cams = _trial((0.01, 0.04))
    cfg = uniform(sigma_tracked_m=0.03)

    def err(p: np.ndarray) -> float:
        return float(np.linalg.norm(p - truth, axis=2)[60:].mean())

    fixed = fuse(cams, model, "noH", cfg)
    ar = fuse(cams, model, "noH_ar", cfg)
    # the truth: (0.04 / 0.03)^2 = 1.78 and (0.01 / 0.03)^2 = 0.111, a ratio of 16. The worse
    # camera's scale comes back within 10 %; the better one's is biased high (its post-fit
    # residual shares the fused estimate's error, which the filter's P, with a process noise
    # above the motion's, overstates): measured 0.163 (ratio 10.3), 0.137 with q_angle 0.1
    assert np.median(ar.r_scale[1]) == pytest.approx(16 / 9, rel=0.1)
    assert 1.0 < np.median(ar.r_scale[0]) / (1 / 9) < 1.6
    assert err(ar.positions_m) < err(fixed.positions_m)
    assert err(ar.positions_m) < err(cams[0].positions_m)


def test_bad_arguments():
    with pytest.raises(FusionError, match="time_constant_s"):
        AdaptiveR(2, 54, 1 / 30, time_constant_s=0.0)
    with pytest.raises(FusionError, match="alpha_min < 1 < alpha_max"):
        AdaptiveR(2, 54, 1 / 30, alpha_min=2.0)


class _Frame:
    """What the hook reads of a frame, with H = 0: the post-fit residual is z - h itself."""

    def __init__(self, z: np.ndarray, info: np.ndarray) -> None:
        S, m = z.shape
        self.z, self.info = z, info.copy()
        self.info_used = info.copy()
        self.h = np.zeros(m)
        self.H = np.zeros((m, 2))
        self.x = self.x_post = np.zeros(2)
        self.P_post = np.eye(2)


@pytest.mark.parametrize("pooled", [False, True])
def test_scale_is_each_sensors_or_the_mean_of_the_sensors(pooled):
    """Residuals of SD 0.02 and 0.06 against a configured 0.03 (the same for both): per
    sensor the scales go to (0.02/0.03)^2 and (0.06/0.03)^2; pooled, both to their mean
    (not their sum), computed here from the draws."""
    rng = np.random.default_rng(0)
    sd0, sds = 0.03, np.array([0.02, 0.06])
    S, m, n = 2, 6, 3000
    hook = AdaptiveR(S, m, 1 / 30, time_constant_s=1e4, prior_s=1e-3, pool_sensors=pooled)
    info = np.full((S, m), 1 / sd0 ** 2)
    u_sum = np.zeros((S, m))
    for _ in range(n):
        z = rng.normal(0.0, sds[:, None], (S, m))
        u_sum += z * z / sd0 ** 2
        f = _Frame(z, info)
        hook.before_update(f)
        hook.after_update(f)
    want = u_sum / n  # per sensor, row
    if pooled:
        want = np.broadcast_to(want.mean(axis=0), (S, m))
    np.testing.assert_allclose(hook.alpha, want, rtol=0.02)
    if not pooled:
        assert hook.alpha[1].mean() / hook.alpha[0].mean() == pytest.approx(9.0, rel=0.1)


def test_default_pooling_matches_the_protocol_default():
    from kinect_eval.fusion.engine import FusionConfig

    hook = AdaptiveR(2, 6, 1 / 30)
    assert hook.pool is (not FusionConfig().ar_per_sensor)
