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
    assert np.median(res.r_scale[0]) == pytest.approx(expected, rel=0.2)
    if true_sd > 0.03:
        # R too small by 7x: the fixed filter's NIS is far above 1, the adaptive one's near 1
        fixed = fuse(cams, model, "noH", cfg)
        assert np.nanmean(fixed.nis[-150:]) > 4.0
        assert 0.7 < np.nanmean(res.nis[-150:]) < 1.3

        def err(p: np.ndarray) -> float:
            return float(np.linalg.norm(p - truth, axis=2)[60:].mean())

        assert err(res.positions_m) < 0.9 * err(fixed.positions_m)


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
    assert np.median(ar.r_scale[1]) > 2 * np.median(ar.r_scale[0])
    assert err(ar.positions_m) < err(fixed.positions_m)
    assert err(ar.positions_m) < err(cams[0].positions_m)


def test_bad_arguments():
    with pytest.raises(FusionError, match="time_constant_s"):
        AdaptiveR(2, 54, 1 / 30, time_constant_s=0.0)
    with pytest.raises(FusionError, match="alpha_min < 1 < alpha_max"):
        AdaptiveR(2, 54, 1 / 30, alpha_min=2.0)
