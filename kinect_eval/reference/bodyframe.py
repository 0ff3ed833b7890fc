"""The body frame of the evaluation (paper §2.4).

Origin at the spine base; x from the right hip to the left hip; y along the spine (spine base
towards the neck), made orthogonal to x by Gram-Schmidt; z = x × y. One function, applied
identically to reference, raw and fused skeletons, so every skeleton is compared in its own
body frame and no camera-to-mocap calibration error enters the comparison.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["BODY_FRAME_JOINTS", "body_frames", "to_body_frame"]

BODY_FRAME_JOINTS = ("spine_base", "hip_r", "hip_l", "neck")


def body_frames(positions_m: np.ndarray, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Body frame of every frame of a skeleton.

    Parameters
    ----------
    positions_m : ``(N, J, 3)`` joint positions, metres, any frame.
    names : the ``J`` canonical joint names; must include spine_base, hip_r, hip_l, neck.

    Returns
    -------
    rotation : ``(N, 3, 3)``; columns are the body axes x, y, z in the input frame.
    origin_m : ``(N, 3)`` the spine base.
    Frames where a needed joint is NaN, or where the axes are degenerate, are NaN.
    """
    names = list(names)
    missing = [j for j in BODY_FRAME_JOINTS if j not in names]
    if missing:
        raise KeyError(f"body frame needs joints {missing}")
    p = np.asarray(positions_m, dtype=float)
    origin = p[:, names.index("spine_base")]
    x = p[:, names.index("hip_l")] - p[:, names.index("hip_r")]
    up = p[:, names.index("neck")] - origin
    with np.errstate(invalid="ignore", divide="ignore"):
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        y = up - np.sum(up * x, axis=1, keepdims=True) * x
        y = y / np.linalg.norm(y, axis=1, keepdims=True)
    z = np.cross(x, y)
    rot = np.stack([x, y, z], axis=2)
    bad = ~np.isfinite(rot).all(axis=(1, 2))
    rot[bad] = np.nan
    return rot, origin


def to_body_frame(positions_m: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """``(N, J, 3)`` positions expressed in each frame's own body frame (metres)."""
    rot, origin = body_frames(positions_m, names)
    rel = np.asarray(positions_m, dtype=float) - origin[:, None, :]
    # p_body = R^T (p - o); rot columns are the axes.
    return np.einsum("nji,nkj->nki", rot, rel)
