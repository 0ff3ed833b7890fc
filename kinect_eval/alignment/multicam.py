"""Several cameras in one frame: how well a calibration brings camera B onto camera A.

Pure functions on recordings (arrays in, numbers out); the calibration itself is
:mod:`kinect_eval.alignment.calibration`, the files :mod:`kinect_eval.io.calfile`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinect_eval.alignment.calibration import apply_transform
from kinect_eval.alignment.timealign import match_frames
from kinect_eval.joints import CANONICAL_JOINTS
from kinect_eval.recordings import SkeletonRecording

__all__ = ["CalibratedResidual", "RESIDUAL_WARN_MM", "calibrated_residual"]

#: Above this median joint distance (mm) after calibration ``fuse`` warns.
RESIDUAL_WARN_MM = 80.0


@dataclass(frozen=True)
class CalibratedResidual:
    """Median distance (mm) between A's joints and B's joints brought into A's frame."""

    residual_mm: float
    frames_matched: int
    joints: tuple[str, ...]


def calibrated_residual(
    rec_a: SkeletonRecording,
    rec_b: SkeletonRecording,
    rotation: np.ndarray,
    translation_m: np.ndarray,
    time_offset_b_s: float = 0.0,
    *,
    max_dt_s: float = 0.02,
) -> CalibratedResidual:
    """The residual of ``p_A = R p_B + t`` on these two recordings.

    Frames are matched in time (B's stamps minus ``time_offset_b_s``, nearest within
    ``max_dt_s``, one to one); the residual is the median over every canonical joint both
    layouts map and both see of ``|a - (R b + t)|``, in millimetres (NaN when no frame or joint
    matches).
    """
    names = tuple(j for j in CANONICAL_JOINTS
                  if rec_a.layout.canonical_index(j) is not None
                  and rec_b.layout.canonical_index(j) is not None)
    ta = np.asarray(rec_a.time_s, dtype=float)
    tb = np.asarray(rec_b.time_s, dtype=float) - float(time_offset_b_s)
    idx, _ = match_frames(ta, tb, max_dt_s, one_to_one=True)
    ia = np.flatnonzero(idx >= 0)
    if ia.size == 0 or not names:
        return CalibratedResidual(float("nan"), int(ia.size), names)
    pa = rec_a.canonical(list(names))[ia]
    pb = apply_transform(rec_b.canonical(list(names))[idx[ia]], rotation, translation_m)
    d = np.linalg.norm(pa - pb, axis=2)
    d = d[np.isfinite(d)]
    resid = float(np.median(d)) * 1e3 if d.size else float("nan")
    return CalibratedResidual(resid, int(ia.size), names)
