"""Confidence heuristics of the fusion (paper §2.3.1, eq. 10-13), vectorised over a trial.

Each weight ``w`` in ]0, 1] divides the measurement covariance ``R`` of one sensor at one frame
(a weight 0 removes the sensor from that frame). All inputs are computed in the camera's own
frame: the spine-base depth along the camera's viewing direction and the body's yaw relative to
the direction towards the camera.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from kinect_eval.errors import KinectEvalError

__all__ = ["HEURISTICS", "body_yaw", "check_heuristic_names", "sensor_weights",
           "spine_base_depth", "w_depth", "w_rotation", "w_skeleton", "w_time"]

#: heuristic names usable in the protocol's ``[fusion.heuristics]`` lists
HEURISTICS: tuple[str, ...] = ("depth", "rotation", "skeleton", "time")


def w_depth(depth_m: np.ndarray) -> np.ndarray:
    """Eq. 10 on the spine-base depth ``d_z`` (m): 0.1 below 1.5, 1 in [1.5, 3.5),
    0.5 in [3.5, 4.5), 0.1 from 4.5 on (and for an unknown depth, NaN)."""
    d = np.asarray(depth_m, dtype=float)
    w = np.full(d.shape, 0.1)
    with np.errstate(invalid="ignore"):
        w[(d >= 1.5) & (d < 3.5)] = 1.0
        w[(d >= 3.5) & (d < 4.5)] = 0.5
    return w


def w_rotation(theta_y_rad: np.ndarray, w_min: float = 0.1) -> np.ndarray:
    """Eq. 11, ``-2/pi * theta_y + 1``, clamped into ``[w_min, 1]``.

    ``theta_y`` in [0, pi] is the angle between the body's facing direction and the direction
    from the body to the camera: 1 facing the camera, 0 side on, -1 from behind before the
    clamp (a negative weight has no meaning as a covariance divisor). NaN gives ``w_min``.
    """
    th = np.asarray(theta_y_rad, dtype=float)
    w = -2.0 / np.pi * th + 1.0
    w = np.where(np.isfinite(w), w, w_min)
    return np.clip(w, w_min, 1.0)


def w_skeleton(n_tracked: np.ndarray, n_total: int) -> np.ndarray:
    """Eq. 12, ``N_jt / N_T``: joints tracked over all the joints the sensor reports."""
    if n_total <= 0:
        raise ValueError("n_total must be positive")
    return np.asarray(n_tracked, dtype=float) / float(n_total)


def w_time(dt_s: np.ndarray, delta_max_s: float) -> np.ndarray:
    """Eq. 13, ``-0.75/delta_max * |dT| + 1`` (from 1 at dT = 0 down to 0.25 at delta_max);
    0 (frame rejected) beyond ``delta_max`` or for an unknown dT."""
    if not delta_max_s > 0:
        raise ValueError("delta_max_s must be positive")
    dt = np.abs(np.asarray(dt_s, dtype=float))
    w = -0.75 / delta_max_s * dt + 1.0
    with np.errstate(invalid="ignore"):
        ok = dt <= delta_max_s
    return np.where(ok, w, 0.0)


def _col(names: Sequence[str], name: str) -> int | None:
    return list(names).index(name) if name in names else None


def spine_base_depth(positions_m: np.ndarray, names: Sequence[str],
                     forward: np.ndarray) -> np.ndarray:
    """``(N,)`` depth of the spine base along the camera's viewing direction ``forward``
    (camera-frame positions ``(N, J, 3)``); NaN where the spine base is missing."""
    j = _col(names, "spine_base")
    if j is None:
        return np.full(positions_m.shape[0], np.nan)
    return np.asarray(positions_m[:, j, :] @ np.asarray(forward, dtype=float))


def body_yaw(positions_m: np.ndarray, names: Sequence[str], up: np.ndarray) -> np.ndarray:
    """``(N,)`` rotation ``theta_y`` (rad, in [0, pi]) of the body from the camera.

    The facing direction is the horizontal normal of the person's left-right line
    (hip_r -> hip_l plus shoulder_r -> shoulder_l, whichever are present, projected on the
    plane normal to ``up``): ``facing = left x up``. The direction to the camera (at the
    camera-frame origin) is ``-spine_base`` projected likewise. NaN when not computable.
    """
    p = np.asarray(positions_m, dtype=float)
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    n = p.shape[0]
    left = np.zeros((n, 3))
    count = np.zeros(n)
    for a, b in (("hip_l", "hip_r"), ("shoulder_l", "shoulder_r")):
        ia, ib = _col(names, a), _col(names, b)
        if ia is None or ib is None:
            continue
        d = p[:, ia] - p[:, ib]
        ok = np.isfinite(d).all(axis=1)
        left[ok] += d[ok]
        count += ok
    left[count == 0] = np.nan
    left = left - (left @ u)[:, None] * u
    facing = np.cross(left, u)
    js = _col(names, "spine_base")
    if js is None:
        return np.full(n, np.nan)
    to_cam = -p[:, js]
    to_cam = to_cam - (to_cam @ u)[:, None] * u
    cross = np.cross(facing, to_cam) @ u
    dot = np.sum(facing * to_cam, axis=1)
    with np.errstate(invalid="ignore"):
        theta = np.abs(np.arctan2(cross, dot))
        bad = (np.linalg.norm(facing, axis=1) < 1e-9) | (np.linalg.norm(to_cam, axis=1) < 1e-9)
    theta[bad] = np.nan
    return np.asarray(theta)


def check_heuristic_names(names: Iterable[str], where: str) -> tuple[str, ...]:
    """Validate a heuristic list from a protocol file; returns it as a tuple."""
    out = tuple(str(n) for n in names)
    for n in out:
        if n not in HEURISTICS:
            raise KinectEvalError(
                f"{where}: unknown heuristic {n!r} (known: {', '.join(HEURISTICS)})"
            )
    return out


def sensor_weights(
    which: Iterable[str],
    *,
    depth_m: np.ndarray,
    theta_y_rad: np.ndarray,
    tracked_share: np.ndarray,
    dt_s: np.ndarray,
    delta_max_s: float,
    w_theta_min: float = 0.1,
) -> np.ndarray:
    """``(N,)`` product of the chosen heuristic weights of one sensor over a trial.

    Frames beyond ``delta_max_s`` are always rejected (weight 0) whether or not ``"time"``
    is among the heuristics: that is the matching rule, the heuristic only grades the rest.
    """
    which = set(which)
    dt = np.abs(np.asarray(dt_s, dtype=float))
    with np.errstate(invalid="ignore"):
        w = np.where(dt <= delta_max_s, 1.0, 0.0)
    if "depth" in which:
        w = w * w_depth(depth_m)
    if "rotation" in which:
        w = w * w_rotation(theta_y_rad, w_theta_min)
    if "skeleton" in which:
        w = w * np.nan_to_num(np.asarray(tracked_share, dtype=float), nan=0.0)
    if "time" in which:
        w = w * w_time(dt, delta_max_s)
    return np.asarray(w)
