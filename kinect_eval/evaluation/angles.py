"""Joint angles from joint centres: the outcome clinicians read, for every skeleton alike.

Pure functions on ``(N, J, 3)`` joint centres (metres) and their joint names; angles in
degrees, ``(N, A)`` in the order of ``angles``; NaN in every frame where a joint an angle needs
is missing (or absent from ``names``), or where its vectors or body frame are degenerate. The
same function, :func:`joint_angles`, measures the reference joint centres from the mocap, each
camera's skeleton and each fused skeleton, so their differences (:func:`angle_errors_deg`) are
the errors of the skeletons and not of the definitions.

Definitions (``docs/reference.md``, "Joint angles"), with ``angle(a, b)`` the unsigned angle
between two vectors, computed as ``atan2(|a × b|, a · b)`` (exact to rounding at 0° and 180°,
where ``arccos`` of the dot product loses half the digits):

* ``knee_flexion_r/l`` = 180° − angle(knee→hip, knee→ankle): 0 for a straight leg;
* ``elbow_flexion_r/l`` = 180° − angle(elbow→shoulder, elbow→wrist): 0 for a straight arm;
* in the skeleton's own body frame (paper §2.4, :func:`kinect_eval.reference.bodyframe.body_frames`:
  origin the spine base, x̂ right hip → left hip, ŷ spine base → neck made orthogonal to x̂,
  ẑ = x̂ × ŷ, which points forward):
  ``shoulder_elevation_r/l`` = angle(shoulder→elbow, −ŷ): 0 with the arm hanging along the
  trunk, 90 horizontal, unsigned (any plane of elevation);
  ``hip_flexion_r/l`` = atan2(d · ẑ, −d · ŷ) with d = knee − hip: the thigh's angle from the
  trunk's downward axis in the body's sagittal plane, positive with the knee in front of the
  trunk (the thigh's abduction, along x̂, is left out);
* ``trunk_inclination`` = angle(spine base→neck, the mocap's vertical): the skeleton must be in
  the mocap frame (a camera after its registration to the mocap, the run's world frame). The
  mocap's vertical is its +Z axis (:data:`MOCAP_VERTICAL`): the lab frame of a C3D is Z up, as
  every part of this project assumes (the simulator writes Z up; the C3D header has no
  up-axis field the loader reads).

These are joint-centre angles, as the camera validation studies report them, not the ISB joint
coordinate systems (which need segment frames from markers a camera does not give).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from kinect_eval.joints import RETAINED_JOINTS
from kinect_eval.reference.bodyframe import BODY_FRAME_JOINTS, body_frames

__all__ = ["ANGLES", "ANGLE_JOINTS", "MOCAP_VERTICAL", "angle_error_stats", "angle_errors_deg",
           "joint_angles", "table2_frames", "vector_angle_deg"]

#: The angle families, in the order of Table 2's joints (trunk, right arm, left arm, right leg,
#: left leg).
ANGLES: tuple[str, ...] = (
    "trunk_inclination",
    "shoulder_elevation_r", "elbow_flexion_r",
    "shoulder_elevation_l", "elbow_flexion_l",
    "hip_flexion_r", "knee_flexion_r",
    "hip_flexion_l", "knee_flexion_l",
)

#: The joints each angle is computed from (the body-frame ones need the frame's four joints).
ANGLE_JOINTS: dict[str, tuple[str, ...]] = {
    "trunk_inclination": ("spine_base", "neck"),
    **{f"shoulder_elevation_{s}": (f"shoulder_{s}", f"elbow_{s}", *BODY_FRAME_JOINTS)
       for s in "rl"},
    **{f"elbow_flexion_{s}": (f"shoulder_{s}", f"elbow_{s}", f"wrist_{s}") for s in "rl"},
    **{f"hip_flexion_{s}": (f"hip_{s}", f"knee_{s}", *BODY_FRAME_JOINTS) for s in "rl"},
    **{f"knee_flexion_{s}": (f"hip_{s}", f"knee_{s}", f"ankle_{s}") for s in "rl"},
}

#: The mocap's vertical (unit, mocap frame): +Z, the up axis of a C3D lab frame.
MOCAP_VERTICAL: tuple[float, float, float] = (0.0, 0.0, 1.0)


def vector_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N,)`` unsigned angle (degrees, 0-180) between the ``(N, 3)`` vectors ``a`` and ``b``
    (``b`` may be ``(3,)``): ``atan2(|a × b|, a · b)``. NaN where either is NaN or zero."""
    a = np.asarray(a, dtype=float)
    b = np.broadcast_to(np.asarray(b, dtype=float), a.shape)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.einsum("...i,...i->...", a, b)
    out = np.degrees(np.arctan2(cross, dot))
    degenerate = (np.einsum("...i,...i->...", a, a) == 0) | (np.einsum("...i,...i->...", b, b)
                                                             == 0)
    return np.where(degenerate, np.nan, out)


def joint_angles(
    positions_m: np.ndarray,
    names: Sequence[str],
    *,
    angles: Sequence[str] = ANGLES,
    vertical: Sequence[float] = MOCAP_VERTICAL,
) -> np.ndarray:
    """``(N, A)`` joint angles (degrees) of a ``(N, J, 3)`` skeleton, one column per name in
    ``angles`` (see the module doc for each definition).

    ``names`` are the ``J`` canonical joint names of ``positions_m``; an angle whose joints are
    not all among them is NaN throughout. ``vertical`` (the mocap's up axis, normalised here)
    only enters ``trunk_inclination``. Any frame where a joint an angle needs is NaN is NaN.
    """
    p = np.asarray(positions_m, dtype=float)
    if p.ndim != 3 or p.shape[2] != 3:
        raise ValueError(f"positions must be (N, J, 3), got shape {p.shape}")
    names = list(names)
    if len(names) != p.shape[1]:
        raise ValueError(f"{len(names)} joint names for {p.shape[1]} joints")
    unknown = [a for a in angles if a not in ANGLE_JOINTS]
    if unknown:
        raise ValueError(f"unknown angle(s) {', '.join(unknown)} (known: {', '.join(ANGLES)})")
    n = p.shape[0]
    out = np.full((n, len(angles)), np.nan)
    have = set(names)

    def j(name: str) -> np.ndarray:
        return p[:, names.index(name)]

    rot: np.ndarray | None = None
    if have.issuperset(BODY_FRAME_JOINTS) and any(
            a.startswith(("shoulder_elevation", "hip_flexion")) for a in angles):
        rot, _ = body_frames(p, names)  # (N, 3, 3), columns x, y, z; NaN where degenerate
    up = np.asarray(vertical, dtype=float)
    up = up / np.linalg.norm(up)
    for k, a in enumerate(angles):
        if not have.issuperset(ANGLE_JOINTS[a]):
            continue
        side = a[-1]
        if a.startswith("knee_flexion"):
            knee = j(f"knee_{side}")
            out[:, k] = 180.0 - vector_angle_deg(j(f"hip_{side}") - knee,
                                                 j(f"ankle_{side}") - knee)
        elif a.startswith("elbow_flexion"):
            elbow = j(f"elbow_{side}")
            out[:, k] = 180.0 - vector_angle_deg(j(f"shoulder_{side}") - elbow,
                                                 j(f"wrist_{side}") - elbow)
        elif a == "trunk_inclination":
            out[:, k] = vector_angle_deg(j("neck") - j("spine_base"), up)
        elif rot is not None and a.startswith("shoulder_elevation"):
            out[:, k] = vector_angle_deg(j(f"elbow_{side}") - j(f"shoulder_{side}"),
                                         -rot[:, :, 1])
        elif rot is not None:  # hip flexion
            d = j(f"knee_{side}") - j(f"hip_{side}")
            forward = np.einsum("ni,ni->n", d, rot[:, :, 2])
            down = -np.einsum("ni,ni->n", d, rot[:, :, 1])
            out[:, k] = np.degrees(np.arctan2(forward, down))
    return out


def angle_errors_deg(
    estimate_m: np.ndarray,
    estimate_names: Sequence[str],
    reference_m: np.ndarray,
    reference_names: Sequence[str],
    *,
    angles: Sequence[str] = ANGLES,
    vertical: Sequence[float] = MOCAP_VERTICAL,
) -> tuple[np.ndarray, np.ndarray]:
    """The estimate's joint angles and their errors against the reference's, frame by frame.

    ``estimate_m`` and ``reference_m`` are ``(N, ., 3)`` on the same time samples, both in the
    mocap frame (for ``trunk_inclination``). Returns ``(angles_deg, errors_deg)``, each
    ``(N, A)``: the estimate's angles and ``estimate − reference`` (positive: the skeleton's
    angle is larger), NaN where either is undefined.
    """
    est = joint_angles(estimate_m, estimate_names, angles=angles, vertical=vertical)
    ref = joint_angles(reference_m, reference_names, angles=angles, vertical=vertical)
    if est.shape[0] != ref.shape[0]:
        raise ValueError(f"estimate has {est.shape[0]} frames, reference {ref.shape[0]}")
    return est, est - ref


def table2_frames(joint_err_m: np.ndarray, angles: Sequence[str] = ANGLES) -> np.ndarray:
    """``(N, A)`` bool: the frames Table 2 scores for every joint an angle rests on.

    ``joint_err_m`` is a skeleton's ``(N, 15)`` Table 2 errors (the run's frame, columns in
    :data:`kinect_eval.joints.RETAINED_JOINTS` order); a frame counts for an angle when Table 2
    has a finite error there for each of the angle's joints that Table 2 retains (the spine
    base is not one of them; in the body frame every retained joint needs it anyway).
    """
    finite = np.isfinite(np.asarray(joint_err_m))
    out = np.ones((finite.shape[0], len(angles)), dtype=bool)
    for k, a in enumerate(angles):
        cols = [RETAINED_JOINTS.index(x) for x in ANGLE_JOINTS[a] if x in RETAINED_JOINTS]
        out[:, k] = finite[:, cols].all(axis=1)
    return out


def angle_error_stats(errors_deg: np.ndarray) -> dict[str, np.ndarray]:
    """Per column of a ``(N, A)`` error array (degrees; NaN skipped): ``mean_deg`` (the bias),
    ``sd_deg`` (population SD, as Table 2's), ``rmse_deg``, ``mean_abs_deg`` and ``n_frames``;
    NaN statistics for a column with no finite value. Accumulated in float64."""
    e = np.asarray(errors_deg, dtype=float)
    finite = np.isfinite(e)
    n = finite.sum(axis=0)
    v = np.where(finite, e, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = np.where(n > 0, n, np.nan)
        mean = v.sum(axis=0) / denom
        dev = np.where(finite, e - mean, 0.0)
        sd = np.sqrt((dev * dev).sum(axis=0) / denom)
        rmse = np.sqrt((v * v).sum(axis=0) / denom)
        mean_abs = np.abs(v).sum(axis=0) / denom
    return {"mean_deg": mean, "sd_deg": sd, "rmse_deg": rmse, "mean_abs_deg": mean_abs,
            "n_frames": n}
