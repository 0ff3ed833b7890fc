"""What ``kinect-eval run`` is asked (:class:`RunOptions`) and what it returns.

Per trial, :class:`CameraEval` (one raw camera) and :class:`FusedEval` (one fusion variant)
hold per-frame errors in metres; :class:`TrialResult` gathers them with the trial's
calibration and timings; :class:`RunResult` holds the tables (pandas) and the run summary.
Plain data: no computation, no files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["CALIBRATIONS", "ERROR_DTYPE", "CameraEval", "FusedEval", "Progress", "RunOptions",
           "RunResult", "TrialResult"]

#: dtype of the per-frame errors and lengths a run keeps for its raw cameras and reference
#: (metres): float32 halves what a long recording holds (its rounding, < 0.1 µm on a 1 m
#: value, is far below the tables' 0.001 mm); every statistic is accumulated in float64.
ERROR_DTYPE = np.float32

#: progress callback ``(stage, done, total, note)``: stage ``"fusion"`` counts fused frames
#: (over all trials, sensor models and variants), ``"trial"`` finished trials (note: the
#: trial id and its compute time), ``"report"`` the output files written (note: which).
Progress = Callable[[str, int, int, str], None]

#: ``RunOptions.calibration`` values: how the fused cameras are brought into one frame.
CALIBRATIONS = ("cameras", "cameras-per-trial", "mocap")


@dataclass(frozen=True)
class RunOptions:
    """What ``kinect-eval run`` can be asked.

    frame : ``"body"`` (paper §2.4) or ``"world"`` (cameras registered to the mocap frame).
    jobs : worker processes (None: the cores this process may use, :func:`default_jobs`);
        the work is spread at the grain of one fusion variant of one trial.
    variants : fusion variants to run; None = :data:`kinect_eval.fusion.engine.DEFAULT_VARIANTS`.
    placements_deg : placements of the cameras fused per sensor model; None = the protocol's
        ``[fusion].placements_deg`` (the paper's −80° and +80°).
    hip_method : ``"bell"`` (the paper's) or ``"harrington"``.
    max_offset_s : search window of the clock-offset estimate; None = the protocol's
        ``[alignment].max_offset_s`` (default 1 s).
    calibration : how the fused cameras are brought into one frame (:data:`CALIBRATIONS`):
        ``"cameras"`` (each camera onto the first by weighted Procrustes on their skeletons,
        the paper's eq. 14-17, on the frames of every trial of the session pooled: the
        cameras are static), ``"cameras-per-trial"`` (the same on each trial alone, as the
        paper) or ``"mocap"`` (each camera registered to the mocap reference, the
        transforms composed).
    on_untrusted : what to do with an untrustworthy estimated clock offset, ``"use"`` or
        ``"stop"`` (:mod:`kinect_eval.alignment.clocks`); None = the protocol's
        ``[alignment].on_untrusted`` (default ``"use"``).
    """

    frame: str = "body"
    jobs: int | None = None
    variants: tuple[str, ...] | None = None
    placements_deg: tuple[float, ...] | None = None
    hip_method: str = "bell"
    max_offset_s: float | None = None
    calibration: str = "cameras"
    on_untrusted: str | None = None


@dataclass
class CameraEval:
    """One raw camera in one trial: per-frame errors (metres, :data:`ERROR_DTYPE`)."""

    sensor_id: str
    sensor_model: str
    placement_deg: float
    joint_err_m: np.ndarray  # (N, 15), the run's frame (one of joint_err_by_frame)
    seg_len_m: np.ndarray  # (N, 14)
    seg_err_m: np.ndarray  # (N, 14)
    offset_s: float
    offset_source: str
    offset_quality: float
    offset_trusted: bool
    n_frames: int
    #: kinect_eval.alignment.clocks.ClockOffset as a dict
    offset_info: dict[str, Any] = field(default_factory=dict)
    #: joint errors in both evaluation frames, {"body": (N, 15), "world": (N, 15)}
    joint_err_by_frame: dict[str, np.ndarray] = field(default_factory=dict)
    #: ``(N,)`` the camera's frame times on the mocap clock (s)
    time_s: np.ndarray | None = None
    #: ``(N, A)`` joint angles (degrees, :data:`kinect_eval.evaluation.angles.ANGLES` order,
    #: ERROR_DTYPE) of the camera's skeleton registered to the mocap (the world frame), and
    #: their errors against the reference's at the same instants (every frame; Table 4 keeps
    #: those Table 2 scores, :func:`kinect_eval.evaluation.angles.table2_frames`)
    angles_deg: np.ndarray | None = None
    angle_err_deg: np.ndarray | None = None
    #: the angle between this camera's trunk direction (spine base -> neck) after its world
    #: registration and the mocap's, over the trial's frames: {"mean": deg, "max": deg}
    trunk_direction_deg: dict[str, float] = field(default_factory=dict)


@dataclass
class FusedEval:
    """One fusion variant over one sensor model's cameras in one trial."""

    sensor_model: str
    variant: str
    sensors: tuple[str, ...]
    joint_err_m: np.ndarray
    seg_len_m: np.ndarray
    seg_err_m: np.ndarray
    time_s: np.ndarray
    names: tuple[str, ...]
    positions_mocap_m: np.ndarray | None  # (N, J, 3) fused joint centres, mocap frame;
    # None when written to the output folder during the run (not kept in memory)
    n_gated: int
    joint_err_by_frame: dict[str, np.ndarray] = field(default_factory=dict)
    nis: dict[str, Any] = field(default_factory=dict)  # FusionResult.nis_summary()
    #: ``_swap`` variants: per sensor id, left/right swap episodes and frames corrected
    swaps: dict[str, dict[str, int]] = field(default_factory=dict)
    #: the fused skeleton's own registration to the mocap on this trial (in sample):
    #: ``(R, t, points_used)``, ``p_mocap = R p_common + t``; the world frame scores it with
    #: the other trials' (:func:`kinect_eval.pipeline.trial.score_fused_world`)
    own_registration: tuple[np.ndarray, np.ndarray, float] | None = None
    #: until scored in the world frame: ``(N, J, 3)`` fused joint centres in the common
    #: frame and ``(N, K, 3)`` the reference at the same instants (``reference_names``),
    #: float32; None afterwards
    positions_m: np.ndarray | None = None
    reference_m: np.ndarray | None = None
    reference_names: tuple[str, ...] = ()
    #: ``(N, A)`` joint angles of the fused skeleton in the mocap frame and their errors
    #: against the reference (degrees, ERROR_DTYPE; set when it is scored in the world frame)
    angles_deg: np.ndarray | None = None
    angle_err_deg: np.ndarray | None = None
    #: ``(N, n_angles)`` the filter state's joint angles (degrees, float32) with the model's
    #: joint names, until written to the output folder (``fused/<stem>_angles.csv``)
    model_angles_deg: np.ndarray | None = None
    model_angle_names: tuple[str, ...] = ()


@dataclass
class TrialResult:
    trial_id: str
    task: str
    n_mocap_frames: int
    reference_notes: tuple[str, ...]
    cameras: list[CameraEval]
    fused: list[FusedEval]
    calibration: dict[str, dict[str, Any]]
    timings_s: dict[str, float] = field(default_factory=dict)
    #: ``(N_mocap, 14)`` reference segment lengths (metres, SEGMENTS order, ERROR_DTYPE), for
    #: Fig. 4.
    reference_seg_len_m: np.ndarray | None = None
    #: ``(N_mocap,)`` mocap times (s) and ``(N_mocap, A)`` the reference's joint angles
    #: (degrees, ERROR_DTYPE), for the angle curves
    reference_time_s: np.ndarray | None = None
    reference_angles_deg: np.ndarray | None = None


@dataclass
class RunResult:
    """Tables (pandas) and the per-trial results of a run."""

    table2: pd.DataFrame
    table3: pd.DataFrame
    improvements: pd.DataFrame
    table2_by_trial: pd.DataFrame
    table3_by_trial: pd.DataFrame
    lengths: pd.DataFrame
    trials: list[TrialResult]
    summary: dict[str, Any]
    parameters: dict[str, Any]
    out_dir: Path | None = None
    #: Table 4, joint-angle errors (:func:`kinect_eval.evaluation.evaluate.build_tables`), and
    #: per trial
    table4: pd.DataFrame = field(default_factory=pd.DataFrame)
    table4_by_trial: pd.DataFrame = field(default_factory=pd.DataFrame)
    #: Table 2 in each evaluation frame, ``{"body": ..., "world": ...}``, whatever the run's
    #: frame (``table2`` is the run's frame's); empty when not built
    table2_by_frame: dict[str, pd.DataFrame] = field(default_factory=dict)
    #: the improvements computed from the world frame's Table 2 (``improvements_world.csv``)
    improvements_world: pd.DataFrame | None = None
