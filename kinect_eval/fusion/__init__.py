"""The fusion engine (the paper's §2.2-2.3): the human model and its forward kinematics
(:mod:`.kinematics`, the only module importing pinocchio; :mod:`.model` reads the model
files), the filter steps (:mod:`.ekf`) and their compiled per-frame arithmetic
(:mod:`.kernels`), the heuristics of eq. 10-13 (:mod:`.heuristics`), the left/right swap
test (:mod:`.swaps`), adaptive R (:mod:`.adaptive_r`) and the driver (:mod:`.engine`,
re-exported here: ``kinect_eval.fusion.fuse``).
"""

from __future__ import annotations

from kinect_eval.fusion.engine import (
    DEFAULT_VARIANTS,
    FUSED_JOINTS,
    FusionConfig,
    FusionResult,
    SegmentLengthRows,
    SensorStream,
    Variant,
    check_length_settings,
    forward_key,
    fuse,
    fuse_variants,
    length_measurements,
    length_noise_scales,
    load_model,
    make_stream,
    parse_variant,
    swap_companions,
)

__all__ = [
    "DEFAULT_VARIANTS",
    "FUSED_JOINTS",
    "FusionConfig",
    "FusionResult",
    "SegmentLengthRows",
    "SensorStream",
    "Variant",
    "check_length_settings",
    "forward_key",
    "fuse",
    "fuse_variants",
    "length_measurements",
    "length_noise_scales",
    "load_model",
    "make_stream",
    "parse_variant",
    "swap_companions",
]
