import numpy as np
from scipy.spatial.transform import Rotation

from kinect_eval.reference.bodyframe import body_frames, to_body_frame

NAMES = ["spine_base", "hip_r", "hip_l", "neck", "knee_l"]


def _skeleton(rng, n=20):
    base = np.array([[0, 0, 0], [-0.1, -0.05, 0.01], [0.1, -0.05, -0.01], [0.02, 0.5, 0.03],
                     [0.1, -0.5, 0.05]], dtype=float)
    return base[None] + 0.02 * rng.standard_normal((n, 5, 3))


def test_orthonormal_right_handed(rng):
    rot, _ = body_frames(_skeleton(rng), NAMES)
    eye = np.einsum("nji,njk->nik", rot, rot)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)


def test_invariant_under_rigid_motion(rng):
    p = _skeleton(rng)
    r = Rotation.random(random_state=3).as_matrix()
    q = p @ r.T + np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(to_body_frame(p, NAMES), to_body_frame(q, NAMES), atol=1e-12)


def test_axes_meaning():
    p = np.array([[[0, 0, 0], [-1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]], dtype=float)
    b = to_body_frame(p + 5.0, NAMES)
    np.testing.assert_allclose(b[0, 2], [1, 0, 0], atol=1e-12)  # left hip on +x
    np.testing.assert_allclose(b[0, 3], [0, 1, 0], atol=1e-12)  # neck on +y
    np.testing.assert_allclose(b[0, 4], [0, 0, 1], atol=1e-12)  # z = x × y


def test_nan_frame_stays_nan(rng):
    p = _skeleton(rng, 3)
    p[1, 1] = np.nan
    b = to_body_frame(p, NAMES)
    assert np.isnan(b[1]).all() and np.isfinite(b[0]).all()
