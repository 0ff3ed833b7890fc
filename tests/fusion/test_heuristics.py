"""The heuristic weights against the paper's eq. 10-13, band edges and clamping."""

from __future__ import annotations

import numpy as np
import pytest

from kinect_eval.errors import KinectEvalError
from kinect_eval.fusion import heuristics as hz
from kinect_eval.io.resources import load_layout


def test_w_depth_band_edges():
    d = np.array([0.5, 1.4999, 1.5, 2.5, 3.4999, 3.5, 4.4999, 4.5, 7.0, np.nan])
    expected = [0.1, 0.1, 1.0, 1.0, 1.0, 0.5, 0.5, 0.1, 0.1, 0.1]
    np.testing.assert_array_equal(hz.w_depth(d), expected)


def test_w_rotation_formula_and_clamp():
    th = np.array([0.0, np.pi / 8, np.pi / 4, np.pi * 0.45])
    np.testing.assert_allclose(hz.w_rotation(th), -2 / np.pi * th + 1)
    np.testing.assert_allclose(hz.w_rotation(np.array([np.pi / 4])), [0.5])
    # side on (0) and seen from behind (negative before the clamp) -> w_min
    np.testing.assert_allclose(hz.w_rotation(np.array([np.pi / 2, 0.75 * np.pi, np.pi])),
                               [0.1, 0.1, 0.1])
    np.testing.assert_allclose(hz.w_rotation(np.array([np.pi, 0.0]), w_min=0.25), [0.25, 1.0])
    assert hz.w_rotation(np.array([np.nan]))[0] == 0.1


def test_w_skeleton():
    np.testing.assert_allclose(hz.w_skeleton(np.array([25, 20, 0]), 25), [1.0, 0.8, 0.0])
    with pytest.raises(ValueError):
        hz.w_skeleton(np.array([1]), 0)


def test_w_time_edges():
    dmax = 0.04
    dt = np.array([0.0, 0.01, 0.02, -0.02, 0.04, 0.0401, np.nan])
    np.testing.assert_allclose(hz.w_time(dt, dmax), [1.0, 1 - 0.75 / 4, 0.625, 0.625, 0.25,
                                                     0.0, 0.0])


def _body(anterior, up, right, at):
    """Hips and shoulders of a body at ``at`` facing ``anterior`` (camera coordinates)."""
    names = ["spine_base", "hip_l", "hip_r", "shoulder_l", "shoulder_r"]
    right = np.asarray(right, float)
    up = np.asarray(up, float)
    pts = [at, at - 0.1 * right, at + 0.1 * right,
           at + 0.5 * up - 0.2 * right, at + 0.5 * up + 0.2 * right]
    return np.array(pts)[None], names


@pytest.mark.parametrize("layout", ["kinect2_25", "azure_32"])
def test_body_yaw_and_depth_in_camera_frames(layout):
    lay = load_layout(layout)
    up, fwd = lay.up_vector(), lay.forward_vector()
    lateral = np.cross(fwd, up)  # a horizontal direction
    at = 2.7 * fwd
    cases = {
        0.0: -fwd,  # facing the camera
        np.pi / 2: lateral,  # side on
        np.pi: fwd,  # back to the camera
        np.pi / 4: (-fwd + lateral) / np.sqrt(2),
    }
    for theta, anterior in cases.items():
        right = np.cross(anterior, up)  # X anterior, Y up, Z right: Z = X x Y
        p, names = _body(anterior, up, right, at)
        np.testing.assert_allclose(hz.body_yaw(p, names, up), [theta], atol=1e-12)
        np.testing.assert_allclose(hz.spine_base_depth(p, names, fwd), [2.7])
    # the hip line alone suffices; a body without hips or shoulders gives NaN
    p, names = _body(-fwd, up, np.cross(-fwd, up), at)
    assert np.isfinite(hz.body_yaw(p[:, :3], names[:3], up)).all()
    assert np.isnan(hz.body_yaw(p[:, :1], names[:1], up)).all()


def test_sensor_weights_product_and_rejection():
    kw = dict(depth_m=np.array([2.0, 4.0, 2.0]), theta_y_rad=np.array([np.pi / 4, 0.0, 0.0]),
              tracked_share=np.array([0.8, 1.0, 1.0]), dt_s=np.array([0.0, 0.02, 0.05]),
              delta_max_s=0.04)
    w = hz.sensor_weights(("depth", "rotation", "skeleton", "time"), **kw)
    np.testing.assert_allclose(w, [1.0 * 0.5 * 0.8 * 1.0, 0.5 * 1.0 * 1.0 * 0.625, 0.0])
    # without heuristics a frame beyond delta_max is still rejected
    np.testing.assert_allclose(hz.sensor_weights((), **kw), [1.0, 1.0, 0.0])
    np.testing.assert_allclose(hz.sensor_weights(("depth",), **kw), [1.0, 0.5, 0.0])


def test_heuristic_names_are_checked():
    assert hz.check_heuristic_names(["depth", "time"], "x") == ("depth", "time")
    with pytest.raises(KinectEvalError, match="'speed'"):
        hz.check_heuristic_names(["depth", "speed"], "[fusion.heuristics] kinect2")
