"""Reference joint centres from markers (the paper's §2.1): the regressions and midpoints
(:mod:`.centres`, re-exported here), marker-set files (:mod:`.markersets`), the paper's body
frame (:mod:`.bodyframe`), marker gap filling (:mod:`.gaps`) and marker-set suggestion from
a file's labels (:mod:`.suggest`).
"""

from __future__ import annotations

from kinect_eval.reference.centres import (
    BELL_INFERIOR,
    BELL_LATERAL,
    BELL_POSTERIOR,
    DEFAULT_MEASUREMENTS_MM,
    ELBOW_MIN_SINE,
    HIP_METHODS,
    LANDMARKS,
    RAB_FRACTION,
    REFERENCE_JOINTS,
    MarkerSet,
    ankle_no_medial,
    chord_joint_centre,
    elbow_no_medial,
    foot,
    head,
    hip_bell,
    hip_harrington,
    knee_no_medial,
    midpoint,
    neck,
    pelvic_frame,
    plugin_gait_offset_m,
    reference_joint_centres,
    shoulder_rab,
    spine_base,
)

__all__ = [
    "BELL_INFERIOR",
    "BELL_LATERAL",
    "BELL_POSTERIOR",
    "DEFAULT_MEASUREMENTS_MM",
    "ELBOW_MIN_SINE",
    "HIP_METHODS",
    "LANDMARKS",
    "MarkerSet",
    "RAB_FRACTION",
    "REFERENCE_JOINTS",
    "ankle_no_medial",
    "chord_joint_centre",
    "elbow_no_medial",
    "foot",
    "head",
    "hip_bell",
    "hip_harrington",
    "knee_no_medial",
    "midpoint",
    "neck",
    "pelvic_frame",
    "plugin_gait_offset_m",
    "reference_joint_centres",
    "shoulder_rab",
    "spine_base",
]
