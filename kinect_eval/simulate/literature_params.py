"""Parameters of the second camera error model (``error_model = "literature"``), parsed.

A sensor model selects the model with ``error_model = "literature"`` and gives its parameters
in a ``literature`` sub-table (``[sensor_models.<model>.literature]``; millimetres in the file,
metres here). Every key is required and every key is checked: a missing, misspelt or malformed
one raises :class:`~kinect_eval.errors.ManifestError` naming the file and the key. The model
itself is :mod:`kinect_eval.simulate.literature`; ``docs/simulation.md`` ("A second error
model") gives each term, its source and its parameters.

Pure: no file is read here (the caller passes the parsed table and the file's path for the
messages).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval.errors import ManifestError

__all__ = ["ERROR_MODELS", "JOINT_CLASS", "JOINT_CLASSES", "LITERATURE_KEYS",
           "LiteratureModel", "SEGMENT_OF", "check_camera_quality", "parse_literature"]

#: the values ``error_model`` may take: the simulator's first model (fitted to the paper's raw
#: columns, :mod:`kinect_eval.simulate.sensors`) and this one
ERROR_MODELS = ("fitted", "literature")

#: the joint classes the per-joint parameters are given for (left and right share a class)
JOINT_CLASSES: tuple[str, ...] = ("spine", "neck", "head", "clavicle", "shoulder", "elbow",
                                  "wrist", "hand", "hip", "knee", "ankle", "foot")

#: canonical joint -> its class
JOINT_CLASS: dict[str, str] = {
    "spine_base": "spine", "spine_mid": "spine", "spine_chest": "spine",
    "spine_shoulder": "spine", "neck": "neck", "head": "head",
    **{f"{c}_{s}": c for c in ("clavicle", "shoulder", "elbow", "wrist", "hand", "hip", "knee",
                               "ankle", "foot") for s in "lr"},
}

#: canonical joint -> the truth's segment frame its systematic offset is fixed in (the segment
#: the joint ends, or the trunk segment it sits on; :mod:`kinect_eval.simulate.truth` frames)
SEGMENT_OF: dict[str, str] = {
    "spine_base": "pelvis", "spine_mid": "pelvis", "spine_chest": "thorax",
    "spine_shoulder": "thorax", "neck": "thorax", "head": "head",
    **{f"{c}_{s}": "thorax" for c in ("clavicle", "shoulder") for s in "lr"},
    **{f"hip_{s}": "pelvis" for s in "lr"},
    **{f"elbow_{s}": f"humerus_{s}" for s in "lr"},
    **{f"{c}_{s}": f"forearm_{s}" for c in ("wrist", "hand") for s in "lr"},
    **{f"knee_{s}": f"thigh_{s}" for s in "lr"},
    **{f"ankle_{s}": f"shank_{s}" for s in "lr"},
    **{f"foot_{s}": f"foot_{s}" for s in "lr"},
}

_SCALARS = ("reference_depth_m", "depth_exponent", "angle_gain", "depth_axis_ratio",
            "correlated_tau_s", "tail_dof", "outlier_probability", "outlier_sd_mm",
            "far_side_gain", "far_side_onset_deg", "far_side_full_deg",
            "far_side_inferred_share", "visible_inferred_share", "flag_tau_s",
            "lost_frame_probability", "loss_burst_rate_per_min", "quality_log_sd")
#: every key of a ``literature`` table
LITERATURE_KEYS = frozenset({*_SCALARS, "far_side_joints", "loss_burst_s", "camera_quality",
                             "offset_mm", "sd_mm"})


@dataclass(frozen=True)
class LiteratureModel:
    """The literature error model of one sensor model (metres, seconds, degrees).

    Noise SD of joint ``j`` per camera axis across the line of sight (along it x
    ``depth_axis_ratio``), for a camera of quality ``q``::

        sd = q * sd_class(j) * (depth / reference_depth_m) ** depth_exponent
               * (1 + angle_gain * (1 - cos(view angle)))
               * (1 + (far_side_gain - 1) * far_side_weight)

    for both the temporally correlated part (AR(1), time constant ``correlated_tau_s``) and the
    white part (Student-t of ``tail_dof`` degrees of freedom, unit variance; ``inf``: Gaussian),
    plus outliers (``outlier_probability`` per joint and frame, ``outlier_sd_m`` per axis times
    ``q``). ``offset_m[class]`` (3,) is the SDK's systematic offset in the joint's segment frame
    (x forward, y left, z up; given for the left side, mirrored on the right), and
    ``sd_m[class] = (offset_random, correlated, white)`` the SDs of each camera's own random
    offset (fixed in the segment too) and of the two noise parts.
    """

    reference_depth_m: float
    depth_exponent: float
    angle_gain: float
    depth_axis_ratio: float
    correlated_tau_s: float
    tail_dof: float
    outlier_probability: float
    outlier_sd_m: float
    far_side_joints: tuple[str, ...]
    far_side_gain: float
    far_side_onset_deg: float
    far_side_full_deg: float
    far_side_inferred_share: float
    visible_inferred_share: float
    flag_tau_s: float
    lost_frame_probability: float
    loss_burst_rate_per_min: float
    loss_burst_s: tuple[float, float]
    quality_log_sd: float
    camera_quality: Mapping[str, float]
    offset_m: Mapping[str, np.ndarray]
    sd_m: Mapping[str, tuple[float, float, float]]

    def quality(self, sensor_id: str) -> float:
        """The configured quality factor of camera ``sensor_id`` (1 when not listed)."""
        return float(self.camera_quality.get(sensor_id, 1.0))


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _numbers(v: Any, n: int) -> bool:
    return isinstance(v, list) and len(v) == n and all(_number(x) for x in v) \
        and all(math.isfinite(float(x)) for x in v)


def _scalars(d: Mapping[str, Any], where: str, path: str | Path) -> dict[str, float]:
    out: dict[str, float] = {}
    for k in _SCALARS:
        if k not in d:
            raise ManifestError(f"{path}: missing key {where}.{k}")
        v = d[k]
        if not _number(v) or math.isnan(float(v)):
            raise ManifestError(f"{path}: {where}.{k} must be a number, got {v!r}")
        out[k] = float(v)
    finite = {k: v for k, v in out.items() if k != "tail_dof"}
    for k, v in finite.items():
        if not math.isfinite(v) or (v < 0 and k != "depth_exponent"):
            raise ManifestError(f"{path}: {where}.{k} must be a finite number >= 0, got {v!r}")
    for k in ("far_side_inferred_share", "visible_inferred_share", "outlier_probability",
              "lost_frame_probability"):
        if out[k] > 1:
            raise ManifestError(f"{path}: {where}.{k} is a share: between 0 and 1, got "
                                f"{out[k]!r}")
    if not out["tail_dof"] > 2:
        raise ManifestError(f"{path}: {where}.tail_dof must be above 2 (a finite variance; inf "
                            f"for Gaussian), got {out['tail_dof']!r}")
    if not out["reference_depth_m"] > 0:
        raise ManifestError(f"{path}: {where}.reference_depth_m must be positive")
    if out["far_side_full_deg"] < out["far_side_onset_deg"] or out["far_side_full_deg"] > 90:
        raise ManifestError(f"{path}: {where}.far_side_full_deg must lie between "
                            f"far_side_onset_deg and 90, got {out['far_side_full_deg']!r}")
    if out["far_side_gain"] <= 0:
        raise ManifestError(f"{path}: {where}.far_side_gain must be positive")
    return out


def _class_table(d: Mapping[str, Any], key: str, n: int, where: str, path: str | Path
                 ) -> dict[str, list[float]]:
    t = d.get(key)
    if not isinstance(t, dict):
        raise ManifestError(f"{path}: missing table {where}.{key} (one entry per joint class: "
                            f"{', '.join(JOINT_CLASSES)})")
    unknown = sorted(set(t) - set(JOINT_CLASSES))
    if unknown:
        raise ManifestError(f"{path}: {where}.{key}.{unknown[0]}: not a joint class (one of "
                            f"{', '.join(JOINT_CLASSES)})")
    out: dict[str, list[float]] = {}
    for c in JOINT_CLASSES:
        if c not in t:
            raise ManifestError(f"{path}: missing key {where}.{key}.{c}")
        if not _numbers(t[c], n):
            raise ManifestError(f"{path}: {where}.{key}.{c} must be {n} finite numbers, got "
                                f"{t[c]!r}")
        out[c] = [float(x) for x in t[c]]
    return out


def parse_literature(d: Any, where: str, path: str | Path) -> LiteratureModel:
    """The model from its table ``d`` (``where`` names the table in the messages,
    ``[sensor_models.kinect2.literature]``; ``path`` the protocol file, or any label of it)."""
    if not isinstance(d, dict):
        raise ManifestError(f"{path}: missing table {where} (error_model = \"literature\" "
                            f"takes its parameters from it)")
    unknown = sorted(set(d) - LITERATURE_KEYS)
    if unknown:
        raise ManifestError(f"{path}: unknown key {where}.{unknown[0]} (the literature model's "
                            f"keys: {', '.join(sorted(LITERATURE_KEYS))})")
    s = _scalars(d, where, path)
    far = d.get("far_side_joints")
    if not isinstance(far, list) or not all(isinstance(x, str) for x in far):
        raise ManifestError(f"{path}: {where}.far_side_joints must be a list of joint classes, "
                            f"got {far!r}")
    bad = [x for x in far if x not in JOINT_CLASSES]
    if bad:
        raise ManifestError(f"{path}: {where}.far_side_joints: {bad[0]!r} is not a joint class "
                            f"(one of {', '.join(JOINT_CLASSES)})")
    bs: Any = d.get("loss_burst_s")
    if not _numbers(bs, 2) or not 0 < float(bs[0]) <= float(bs[1]):
        raise ManifestError(f"{path}: {where}.loss_burst_s must be [shortest, longest] seconds, "
                            f"0 < shortest <= longest, got {bs!r}")
    cq = d.get("camera_quality")
    if not isinstance(cq, dict):
        raise ManifestError(f"{path}: missing table {where}.camera_quality (sensor id = "
                            f"quality factor; may be empty)")
    for k, v in cq.items():
        if not _number(v) or not math.isfinite(float(v)) or float(v) <= 0:
            raise ManifestError(f"{path}: {where}.camera_quality.{k} must be a positive number, "
                                f"got {v!r}")
    offsets = _class_table(d, "offset_mm", 3, where, path)
    sds = _class_table(d, "sd_mm", 3, where, path)
    for c, v in sds.items():
        if min(v) < 0:
            raise ManifestError(f"{path}: {where}.sd_mm.{c}: SDs must be >= 0, got {v!r}")
    return LiteratureModel(
        reference_depth_m=s["reference_depth_m"], depth_exponent=s["depth_exponent"],
        angle_gain=s["angle_gain"], depth_axis_ratio=s["depth_axis_ratio"],
        correlated_tau_s=s["correlated_tau_s"], tail_dof=s["tail_dof"],
        outlier_probability=s["outlier_probability"], outlier_sd_m=s["outlier_sd_mm"] / 1000.0,
        far_side_joints=tuple(far), far_side_gain=s["far_side_gain"],
        far_side_onset_deg=s["far_side_onset_deg"], far_side_full_deg=s["far_side_full_deg"],
        far_side_inferred_share=s["far_side_inferred_share"],
        visible_inferred_share=s["visible_inferred_share"], flag_tau_s=s["flag_tau_s"],
        lost_frame_probability=s["lost_frame_probability"],
        loss_burst_rate_per_min=s["loss_burst_rate_per_min"],
        loss_burst_s=(float(bs[0]), float(bs[1])), quality_log_sd=s["quality_log_sd"],
        camera_quality={str(k): float(v) for k, v in cq.items()},
        offset_m={c: np.asarray(v) / 1000.0 for c, v in offsets.items()},
        sd_m={c: (v[0] / 1000.0, v[1] / 1000.0, v[2] / 1000.0) for c, v in sds.items()},
    )


def check_camera_quality(model: LiteratureModel, model_name: str, sensor_ids: set[str],
                         path: str | Path) -> None:
    """Refuse a ``camera_quality`` entry naming no sensor of that model (a misspelt id)."""
    for k in model.camera_quality:
        if k not in sensor_ids:
            raise ManifestError(
                f"{path}: [sensor_models.{model_name}.literature].camera_quality.{k}: no sensor "
                f"{k!r} of model {model_name!r} (its sensors: "
                f"{', '.join(sorted(sensor_ids)) or 'none'})")
