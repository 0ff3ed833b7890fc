"""One trial of a run, stage by stage (called by :mod:`kinect_eval.pipeline.run`).

:func:`register_trial` (the first pass: clock offsets, each camera registered to the mocap
for the out-of-sample world frame, the skeleton pairs of the pooled camera calibration),
:func:`prepare_trial` (reference joint centres, raw cameras scored, the cameras to fuse
calibrated onto the first), :func:`fuse_group` (the fusion variants of one sensor model that
share a forward filter, scored; their skeletons written when the run has an output folder)
and :func:`assemble_trial`. Everything a trial needs travels in a picklable
:class:`RunContext`, so the stages run unchanged in worker processes.
"""

from __future__ import annotations

import copy
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval.alignment.calibration import (
    CalibrationResult,
    SkeletonPairs,
    apply_transform,
    calibrate_pooled,
    calibrate_skeletons,
    register_centres,
    register_to_reference,
    skeleton_pairs,
)
from kinect_eval.alignment.clocks import (
    clocks_to_estimate,
    estimate_clock,
    resolve_trial_offsets,
)
from kinect_eval.alignment.timealign import alignment_pair, resample
from kinect_eval.errors import (
    KinectEvalError,
    RunStageError,
)
from kinect_eval.evaluation.angles import angle_errors_deg, joint_angles
from kinect_eval.evaluation.evaluate import (
    joint_errors_m,
    segment_errors_m,
    trunk_direction_difference_deg,
)
from kinect_eval.fusion.engine import (
    DEFAULT_VARIANTS,
    forward_key,
    fuse_variants,
    load_model,
    make_stream,
    session_noise,
)
from kinect_eval.fusion.kinematics import HumanModel
from kinect_eval.fusion.noise import NoiseEstimate
from kinect_eval.io.detect import load_markers, load_skeleton
from kinect_eval.io.machine import trim_freed_memory
from kinect_eval.joints import SEGMENTS, SENSOR_MODELS
from kinect_eval.recordings import JointCentres, SkeletonRecording
from kinect_eval.reference.centres import reference_joint_centres
from kinect_eval.reference.markersets import load_marker_set
from kinect_eval.report.provenance import (
    timed,
)
from kinect_eval.report.run_outputs import write_fused
from kinect_eval.results import ERROR_DTYPE, CameraEval, FusedEval, RunOptions, TrialResult
from kinect_eval.segments import segment_lengths
from kinect_eval.session.manifest import Session, TrialSpec
from kinect_eval.session.manifest_file import load_session
from kinect_eval.session.protocol import Protocol

__all__ = ["FirstPass", "FusionInput", "RunContext", "TrialPrep", "assemble_trial",
    "chosen_sensors", "fuse_group", "fused_placements", "fusion_jobs",
    "in_run_order",
    "mean_transform", "out_of_sample_registrations", "pooled_calibrations", "prepare_trial",
    "session_noises",
    "register_trial", "run_offset_estimates", "run_variants", "score_fused_world"]


@dataclass(frozen=True)
class RunContext:
    """What every trial needs, picklable for worker processes."""

    session_dir: str
    options: RunOptions
    protocol: Protocol
    #: the clock-offset search window (s): the option, else the protocol's
    max_offset_s: float
    fused_dir: str | None = None  # where each fused variant's joint centres are written
    on_untrusted: str = "use"
    run_estimates: dict[str, dict[str, Any]] = field(default_factory=dict)  # run -> clock -> est
    #: per trial id and sensor, the camera-to-mocap transform used to score that trial in the
    #: world frame (and to write its fused skeleton): pooled from the OTHER trials'
    #: registrations (out of sample; see :func:`out_of_sample_registrations`). None: each
    #: trial's own registration (a session of one trial).
    world_registration: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] | None = None
    #: ``calibration="cameras"`` with two trials or more: per fused camera id, its transform
    #: onto its anchor camera ``(R, t, info)`` from the skeletons of every trial of the
    #: session pooled (:func:`pooled_calibrations`; the cameras are static). None: each
    #: trial calibrated on itself.
    camera_calibration: dict[str, tuple[np.ndarray, np.ndarray, dict[str, Any]]] | None = None
    #: trial id -> what its first pass computed that the second would compute again, the
    #: same way from the same files: its clock offsets and its cameras' own registrations
    #: (:class:`FirstPass`); the second pass takes them instead of redoing them
    first_pass: dict[str, FirstPass] | None = None
    #: ``[fusion] noise = "session"``: per fused group ``(sensor model, sensor ids)``, the
    #: cameras' noise estimated from every trial of the session (:func:`session_noises`);
    #: None: not yet estimated (each fusion then estimates it from its own trial)
    session_noise: dict[tuple[str, tuple[str, ...]], NoiseEstimate] | None = None


def fused_placements(ctx: RunContext) -> tuple[float, ...]:
    if ctx.options.placements_deg is not None:
        return tuple(float(p) for p in ctx.options.placements_deg)
    return tuple(float(p) for p in ctx.protocol.fusion.placements_deg)


def run_variants(ctx: RunContext) -> tuple[str, ...]:

    return tuple(ctx.options.variants) if ctx.options.variants else tuple(DEFAULT_VARIANTS)


@dataclass
class FusionInput:
    """One sensor model's fused cameras in one trial, in the anchor camera's frame."""

    sensor_model: str
    sensors: tuple[str, ...]
    streams: list[Any]

    @property
    def n_frames(self) -> int:
        return int(self.streams[0].n_frames)


@dataclass
class TrialPrep:
    """A trial up to the filter: reference, offsets, raw errors and the streams to fuse."""

    trial_id: str
    task: str
    n_mocap_frames: int
    reference: JointCentres
    cameras: list[CameraEval]
    calibration: dict[str, dict[str, Any]]
    fusion: list[FusionInput]
    timings_s: dict[str, float]
    #: ``(N_mocap, 14)`` reference segment lengths (metres, SEGMENTS order), for Fig. 4.
    reference_seg_len_m: np.ndarray | None = None
    #: ``(N_mocap, A)`` the reference's joint angles (degrees, ERROR_DTYPE), for the curves
    reference_angles_deg: np.ndarray | None = None


class _Where:
    """What a trial's evaluation is working on, named in any error it raises."""

    text = ""


def _load_recordings(session: Session, trial: TrialSpec, at: _Where | None = None
                     ) -> dict[str, SkeletonRecording]:

    recs = {}
    for s in session.sensors:
        if at is not None:
            at.text = f"trial {trial.id}, sensor {s.id}, {trial.recordings[s.id]}"
        recs[s.id] = load_skeleton(trial.recordings[s.id], sensor_model=s.model,
                                   sdk_version=s.sdk_version, units=s.units)
    return recs


def _reference(session: Session, trial: TrialSpec, opts: RunOptions) -> JointCentres:

    markers = load_markers(trial.c3d, subject=session.subject)
    return reference_joint_centres(markers, load_marker_set(session.marker_set),
                                   hip_method=opts.hip_method,
                                   measurements=session.measurements)


def run_offset_estimates(session: Session, opts: RunOptions, max_offset_s: float
                         ) -> dict[str, dict[str, Any]]:
    """Joint offset estimates over the trials of each ``recording_run`` of two trials or more
    (one clock, one drift-free offset over the run): run -> clock -> OffsetEstimate."""

    runs: dict[str, list[Any]] = {}
    for t in session.trials:
        if t.recording_run:
            runs.setdefault(t.recording_run, []).append(t)
    out: dict[str, dict[str, Any]] = {}
    for run, trials in runs.items():
        if len(trials) < 2:
            continue
        pairs: dict[str, list[Any]] = {}
        for t in trials:
            todo = clocks_to_estimate(session, t)
            if not todo:
                continue
            ref = _reference(session, t, opts)
            recs = _load_recordings(session, t)
            for clock, sids in todo.items():
                pairs.setdefault(clock, []).extend(alignment_pair(ref, recs[s]) for s in sids)
        out[run] = {c: estimate_clock(p, max_offset_s=max_offset_s) for c, p in pairs.items()}
    return out


def _named(fn: Callable[..., Any], ctx: RunContext, trial_index: int) -> Any:
    """Run ``fn(ctx, trial_index, at)``; a :class:`KinectEvalError` is re-raised as
    :class:`RunStageError` naming the trial, the sensor and the file it concerns."""
    at = _Where()
    at.text = f"trials[{trial_index}]"
    try:
        return fn(ctx, trial_index, at)
    except RunStageError:
        raise
    except KinectEvalError as exc:
        raise RunStageError(f"{at.text}: {exc}") from exc


def mean_transform(transforms: Sequence[tuple[np.ndarray, np.ndarray, float]]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean of rigid transforms ``(R, t, weight)``: the rotation is the chordal L2
    mean (the rotation nearest, in Frobenius norm, to ``sum w R``: its polar factor, Hartley
    et al. 2013), the translation the weighted mean."""
    w = np.array([max(float(x[2]), 0.0) for x in transforms])
    if not w.sum() > 0:
        w = np.ones(len(transforms))
    m = sum(wi * np.asarray(r) for wi, (r, _, _) in zip(w, transforms, strict=True))
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    t = sum(wi * np.asarray(tr) for wi, (_, tr, _) in zip(w, transforms, strict=True)) / w.sum()
    return rot, np.asarray(t)


def out_of_sample_registrations(
    own: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray, float]]],
) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] | None:
    """For each trial, each camera's transform pooled (:func:`mean_transform`, weighted by
    the points each registration used) from the other trials' registrations. ``own[trial]
    [sensor] = (R, t, points_used)``. None for a single trial (nothing out of sample)."""
    if len(own) < 2:
        return None
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for tid, regs in own.items():
        out[tid] = {}
        for sid in regs:
            others = [own[o][sid] for o in own if o != tid and sid in own[o]]
            out[tid][sid] = mean_transform(others) if others else regs[sid][:2]
    return out


@dataclass
class _Loaded:
    session: Session
    trial: TrialSpec
    n_mocap_frames: int
    ref: JointCentres
    recs: dict[str, SkeletonRecording]
    offsets: dict[str, tuple[float, str, float, bool]]
    own_registration: dict[str, tuple[np.ndarray, np.ndarray, float]]
    calibration: dict[str, dict[str, Any]]
    #: kinect_eval.alignment.clocks.ClockOffset as dicts
    clock_offsets: dict[str, Any] = field(default_factory=dict)


#: the stages only the first pass of a run does (the second takes their results)
_ONCE = frozenset({"alignment", "registration", "calibration_pairs"})


def _load_trial(ctx: RunContext, trial_index: int, at: _Where,
                timings: dict[str, float] | None = None) -> _Loaded:
    """Loading, reference, clock offsets and each camera's own registration to the mocap on
    this trial (in sample), each stage timed into ``timings``. The offsets and registrations
    are taken from ``ctx.first_pass`` when it has this trial (the second pass of a run)."""

    if timings is None:
        timings = {}
    t = time.perf_counter()
    session = load_session(ctx.session_dir)
    trial = session.trials[trial_index]
    opts = ctx.options
    at.text = f"trial {trial.id}, mocap {trial.c3d}"
    markers = load_markers(trial.c3d, subject=session.subject)
    marker_set = load_marker_set(session.marker_set)
    recs = _load_recordings(session, trial, at)
    n_mocap_frames = int(markers.n_frames)
    t = timed(timings, "loading", t)

    at.text = f"trial {trial.id}, mocap {trial.c3d}"
    ref = reference_joint_centres(
        markers, marker_set, hip_method=opts.hip_method, measurements=session.measurements
    )
    del markers
    t = timed(timings, "reference", t)

    known = None if ctx.first_pass is None else ctx.first_pass.get(trial.id)
    if known is not None:
        for k, v in known.timings_s.items():  # alignment and registration: done there, once
            timings[k if k in _ONCE else f"first_pass_{k}"] = v
        offsets = {sid: (c.offset_s, c.source, c.quality, c.trusted)
                   for sid, c in known.clock_offsets.items()}
        return _Loaded(session=session, trial=trial, n_mocap_frames=n_mocap_frames, ref=ref,
                       recs=recs, offsets=offsets, own_registration=known.own_registration,
                       calibration=copy.deepcopy(known.calibration),
                       clock_offsets=known.clock_offsets)

    at.text = f"trial {trial.id}, clock offsets"
    clock_offsets = resolve_trial_offsets(
        session, trial, ref, recs, max_offset_s=ctx.max_offset_s,
        run_estimates=ctx.run_estimates.get(trial.recording_run or ""),
        on_untrusted=ctx.on_untrusted)
    offsets = {sid: (c.offset_s, c.source, c.quality, c.trusted)
               for sid, c in clock_offsets.items()}
    t = timed(timings, "alignment", t)

    # Registration of every camera to the mocap frame on this trial (in sample): scoring in
    # the world frame uses the other trials' (ctx.world_registration).
    own: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}
    calibration: dict[str, dict[str, Any]] = {}
    for sid, rec in recs.items():
        at.text = f"trial {trial.id}, sensor {sid}, {rec.source} (registration to the mocap)"
        reg = register_to_reference(rec, ref, time_offset_s=offsets[sid][0])
        own[sid] = (np.asarray(reg.rotation), np.asarray(reg.translation_m),
                    float(reg.points_used))
        calibration[sid] = {"to_mocap_residual_mm": float(reg.residual_mm),
                            "to_mocap_frames_used": int(reg.frames_used)}
    timed(timings, "registration", t)
    return _Loaded(session=session, trial=trial, n_mocap_frames=n_mocap_frames, ref=ref,
                   recs=recs, offsets=offsets, own_registration=own, calibration=calibration,
                   clock_offsets=clock_offsets)


@dataclass(frozen=True)
class FirstPass:
    """What the first pass of a run keeps of one trial: each camera's own registration to
    the mocap ``(R, t, points_used)`` and, with ``calibration="cameras"``, the matched
    skeleton pairs of each fused camera with its anchor (float32), keyed by the fused
    camera's id."""

    trial_id: str
    own_registration: dict[str, tuple[np.ndarray, np.ndarray, float]]
    pairs: dict[str, tuple[str, SkeletonPairs]] = field(default_factory=dict)
    #: the trial's clock offsets (``kinect_eval.alignment.clocks.ClockOffset`` per sensor) and the
    #: registrations' run.json record (residual, frames used), for the second pass
    clock_offsets: dict[str, Any] = field(default_factory=dict)
    calibration: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: the first pass's stage timings (s), reported with the trial's (``alignment``,
    #: ``registration`` and ``calibration_pairs`` as they are, loading and reference as
    #: ``first_pass_loading`` and ``first_pass_reference``)
    timings_s: dict[str, float] = field(default_factory=dict)


def register_trial(ctx: RunContext, trial_index: int) -> FirstPass:
    """The first pass of a run: one trial's own camera-to-mocap registrations and the
    skeleton pairs its cameras' calibration will pool."""
    first: FirstPass = _named(_first_pass, ctx, trial_index)
    return first


def _first_pass(ctx: RunContext, trial_index: int, at: _Where) -> FirstPass:

    timings: dict[str, float] = {}
    loaded = _load_trial(ctx, trial_index, at, timings)
    t = time.perf_counter()
    pairs: dict[str, tuple[str, SkeletonPairs]] = {}
    if ctx.options.calibration == "cameras":
        for anchor, other in _fused_pairs(ctx, loaded.session):
            at.text = (f"trial {loaded.trial.id}, calibration of sensor {other.id} onto "
                       f"{anchor.id}")
            pairs[other.id] = (anchor.id, skeleton_pairs(
                loaded.recs[anchor.id], loaded.recs[other.id],
                time_offset_b_s=loaded.offsets[other.id][0] - loaded.offsets[anchor.id][0],
            ).compact())
    timed(timings, "calibration_pairs", t)
    return FirstPass(loaded.trial.id, loaded.own_registration, pairs,
                     clock_offsets=loaded.clock_offsets, calibration=loaded.calibration,
                     timings_s=timings)


def _fused_pairs(ctx: RunContext, session: Session) -> list[tuple[Any, Any]]:
    """(anchor, other) sensor specs of every fused camera pair, per sensor model."""
    out = []
    for sensor_model in SENSOR_MODELS:
        chosen = chosen_sensors(session.sensors, sensor_model, fused_placements(ctx))
        out += [(chosen[0], other) for other in chosen[1:]]
    return out


def pooled_calibrations(first: Sequence[FirstPass]
                        ) -> dict[str, tuple[np.ndarray, np.ndarray, dict[str, Any]]] | None:
    """Each fused camera's calibration onto its anchor from the skeleton pairs of every trial
    pooled (:func:`kinect_eval.alignment.calibration.calibrate_pooled`). The cameras of a session do
    not move, so one calibration from all its recordings is better conditioned than one per
    trial (a trial of little motion, or one whose poses bias the skeletons, calibrates
    poorly on its own); no mocap enters. None with fewer than two trials."""
    if len(first) < 2:
        return None
    by_camera: dict[str, list[tuple[str, SkeletonPairs]]] = {}
    for fp in first:
        for other, (anchor, pairs) in fp.pairs.items():
            by_camera.setdefault(other, []).append((anchor, pairs))
    out: dict[str, tuple[np.ndarray, np.ndarray, dict[str, Any]]] = {}
    for other, items in by_camera.items():
        try:
            cal = calibrate_pooled([p for _, p in items])
        except KinectEvalError as exc:
            raise RunStageError(f"calibration of sensor {other} onto {items[0][0]} pooled "
                                f"over the session's trials: {exc}") from exc
        out[other] = (np.asarray(cal.rotation), np.asarray(cal.translation_m),
                      {**_calibration_info(cal, items[0][0]), "pooled_trials": len(items)})
    return out


def _calibration_info(cal: CalibrationResult, anchor_id: str) -> dict[str, Any]:
    """What run.json records of a skeleton-to-skeleton calibration onto ``anchor_id``."""
    return {"to_anchor": anchor_id, "via": "skeletons", "residual_mm": float(cal.residual_mm),
            "frames_used": int(cal.frames_used), "converged": bool(cal.converged)}


def prepare_trial(ctx: RunContext, trial_index: int) -> TrialPrep:
    """Everything of one trial before the filter (stages timed into ``timings_s``), scored
    in the world frame with ``ctx.world_registration`` (out of sample) when set.

    Any :class:`KinectEvalError` is re-raised as :class:`RunStageError` naming the trial, the
    sensor and the file it concerns.
    """
    prep: TrialPrep = _named(_prepare_trial, ctx, trial_index)
    trim_freed_memory()  # the loaders' parsed text and the cameras' intermediates
    return prep


def _prepare_trial(ctx: RunContext, trial_index: int, at: _Where) -> TrialPrep:

    timings: dict[str, float] = {}
    loaded = _load_trial(ctx, trial_index, at, timings)
    session, trial, ref, recs, offsets = (loaded.session, loaded.trial, loaded.ref,
                                          loaded.recs, loaded.offsets)
    calibration = loaded.calibration
    opts = ctx.options
    if ctx.world_registration is not None:
        to_mocap = ctx.world_registration[trial.id]
    else:
        to_mocap = {sid: (r, tr) for sid, (r, tr, _) in loaded.own_registration.items()}
    t = time.perf_counter()

    # Raw cameras, scored in both frames.
    cams: list[CameraEval] = []
    sensors_by_id = {s.id: s for s in session.sensors}
    for sid, rec in recs.items():
        at.text = f"trial {trial.id}, sensor {sid}, {rec.source}"
        spec = sensors_by_id[sid]
        off = offsets[sid]
        ref_at = resample(ref, rec.time_s - off[0])
        names = list(ref.names)
        est = rec.canonical(names)
        rot, tr = to_mocap[sid]
        est_world = apply_transform(est, rot, tr)
        # stored as float32 (ERROR_DTYPE): the statistics are accumulated in float64
        by_frame = {
            "body": joint_errors_m(est, names, ref_at.positions_m, ref_at.names,
                                   frame="body").astype(ERROR_DTYPE),
            "world": joint_errors_m(est_world, names, ref_at.positions_m,
                                    ref_at.names, frame="world").astype(ERROR_DTYPE)}
        trunk = _mean_max(trunk_direction_difference_deg(est_world, names, ref_at.positions_m,
                                                         ref_at.names))
        err = by_frame[opts.frame]
        lengths, seg_err = (a.astype(ERROR_DTYPE) for a in
                            segment_errors_m(est, names, ref_at.positions_m, ref_at.names))
        # joint angles of the skeleton registered to the mocap (the trunk's inclination is
        # against the mocap's vertical), scored against the reference at the same instants
        angles, angle_err = (a.astype(ERROR_DTYPE) for a in angle_errors_deg(
            est_world, names, ref_at.positions_m, ref_at.names))
        del est, est_world, ref_at
        cams.append(CameraEval(
            sensor_id=sid, sensor_model=spec.model, placement_deg=float(spec.placement_deg),
            joint_err_m=err, seg_len_m=lengths, seg_err_m=seg_err, offset_s=off[0],
            offset_source=off[1], offset_quality=off[2], offset_trusted=off[3],
            n_frames=rec.n_frames, offset_info=loaded.clock_offsets[sid].as_dict(),
            joint_err_by_frame=by_frame, time_s=np.asarray(rec.time_s, dtype=float) - off[0],
            angles_deg=angles, angle_err_deg=angle_err,
            trunk_direction_deg=trunk,
        ))
    t = timed(timings, "raw", t)

    # The fused cameras of each sensor model, calibrated onto the first of them.
    placements = fused_placements(ctx)
    fusion_inputs: list[FusionInput] = []
    for sensor_model in SENSOR_MODELS:
        chosen = chosen_sensors(session.sensors, sensor_model, placements)
        if not chosen:
            continue
        anchor = chosen[0]
        at.text = (f"trial {trial.id}, {sensor_model} fusion of sensors "
                   + ", ".join(f"{c.id} ({trial.recordings[c.id]})" for c in chosen))
        streams = [make_stream(recs[anchor.id], sensor_id=anchor.id,
                               time_offset_s=offsets[anchor.id][0])]
        calibration[anchor.id]["fusion_anchor"] = True
        rot_a, tr_a = to_mocap[anchor.id]
        for other in chosen[1:]:
            if opts.calibration == "mocap":
                rot_b, tr_b = to_mocap[other.id]
                rot = rot_a.T @ rot_b
                trans = rot_a.T @ (tr_b - tr_a)
                calibration[other.id].update({"to_anchor": anchor.id, "via": "mocap"})
            elif ctx.camera_calibration is not None and other.id in ctx.camera_calibration:
                rot, trans, info = ctx.camera_calibration[other.id]
                calibration[other.id].update(info)
            else:
                cal = calibrate_skeletons(
                    recs[anchor.id], recs[other.id],
                    time_offset_b_s=offsets[other.id][0] - offsets[anchor.id][0],
                )
                rot, trans = np.asarray(cal.rotation), np.asarray(cal.translation_m)
                calibration[other.id].update(_calibration_info(cal, anchor.id))
            streams.append(make_stream(
                recs[other.id], sensor_id=other.id, rotation=rot, translation_m=trans,
                time_offset_s=offsets[other.id][0],
            ))
        fusion_inputs.append(FusionInput(
            sensor_model=sensor_model, sensors=tuple(s.id for s in chosen), streams=streams,
        ))
    timed(timings, "calibration", t)
    ref_len = segment_lengths(ref.positions_m, list(ref.names))
    return TrialPrep(
        trial_id=trial.id, task=trial.task, n_mocap_frames=loaded.n_mocap_frames,
        reference=ref, cameras=cams, calibration=calibration, fusion=fusion_inputs,
        timings_s=timings,
        reference_seg_len_m=np.stack([ref_len[sg] for sg in SEGMENTS],
                                     axis=1).astype(ERROR_DTYPE),
        reference_angles_deg=joint_angles(ref.positions_m, ref.names).astype(ERROR_DTYPE),
    )


def _mean_max(values: np.ndarray) -> dict[str, float]:
    """``{"mean", "max"}`` of the finite ``values`` (NaN when there is none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"mean": float("nan"), "max": float("nan")}
    return {"mean": float(v.mean()), "max": float(v.max())}


def chosen_sensors(sensors: Sequence[Any], sensor_model: str,
                    placements: Sequence[float]) -> list[Any]:
    """The sensors of ``sensor_model`` at ``placements``, in the order of ``placements``."""
    chosen = [s for s in sensors if s.model == sensor_model
              and any(math.isclose(float(s.placement_deg), p) for p in placements)]
    chosen.sort(key=lambda s: list(placements).index(
        next(p for p in placements if math.isclose(float(s.placement_deg), p))))
    return chosen


@functools.lru_cache(maxsize=4)
def _model(side_lengths: tuple[str, ...] = ()) -> HumanModel:
    """The shipped human model, with the protocol's ``[fusion] side_lengths`` split."""
    return load_model(side_lengths=side_lengths)


def fuse_group(ctx: RunContext, trial_id: str, reference: JointCentres, fi: FusionInput,
               variants: Sequence[str]) -> list[tuple[FusedEval, dict[str, float]]]:
    """The fusion variants of one job (:func:`fusion_jobs`: they share one forward filter,
    :func:`kinect_eval.fusion.engine.fuse_variants`) over one sensor model's cameras of one trial,
    each evaluated.

    The body frame is scored here. The world frame needs the fused skeleton's registration
    to the mocap from the *other* trials (out of sample, as for the cameras), so in a
    session of several trials the fused joint centres and the reference at their instants
    are kept (float32) until :func:`score_fused_world` has every trial's own registration;
    a session of one trial is registered on itself at once. Returns each variant's
    evaluation and timings, in the order of ``variants``.
    """
    t = time.perf_counter()
    try:
        noise = (ctx.session_noise or {}).get((fi.sensor_model, fi.sensors))
        results = fuse_variants(fi.streams, _model(ctx.protocol.fusion.side_lengths),
                                tuple(variants),
                                config=ctx.protocol.fusion, noise=noise)
    except KinectEvalError as exc:
        raise RunStageError(f"trial {trial_id}, {fi.sensor_model} fusion "
                            f"{'/'.join(variants)} of sensors {', '.join(fi.sensors)}: "
                            f"{exc}") from exc
    shared = (time.perf_counter() - t) / len(results)  # the filter's time, split evenly
    assert len(results) == len(variants)
    out = []
    for variant in variants:
        # popped: each result (all frames' states, positions, gates) is freed once scored,
        # not held until the last variant of the job is (the memory bound of a long run,
        # docs/run.md)
        fe, timings = _evaluate_fused(ctx, trial_id, reference, fi, str(variant),
                                      results.pop(0))
        timings[f"fusion_{variant}"] = timings.get(f"fusion_{variant}", 0.0) + shared
        out.append((fe, timings))
    return out


def _evaluate_fused(ctx: RunContext, trial_id: str, reference: JointCentres, fi: FusionInput,
                    variant: str, res: Any) -> tuple[FusedEval, dict[str, float]]:

    timings: dict[str, float] = {}
    t = time.perf_counter()
    names = list(res.names)
    ref_at = resample(reference, res.time_s)
    pos = np.asarray(res.positions_m)
    model = _model(ctx.protocol.fusion.side_lengths)
    assert tuple(res.state_names) == model.state_names
    # the filter state's joint angles (the model's own coordinates), for fused/*_angles.csv
    model_angles = np.degrees(np.asarray(res.x)[:, model.angle_slice]).astype(np.float32)
    time_s = np.asarray(res.time_s)
    n_gated = int(res.n_gated)
    nis = res.nis_summary()
    swaps = dict(res.swaps)
    del res
    try:
        reg = register_centres(pos, names, ref_at.positions_m, ref_at.names)
    except KinectEvalError as exc:
        raise RunStageError(f"trial {trial_id}, {fi.sensor_model} fusion {variant}: "
                            f"registration of the fused skeleton to the mocap: {exc}") from exc
    body = joint_errors_m(pos, names, ref_at.positions_m, ref_at.names,
                          frame="body").astype(ERROR_DTYPE)
    lengths, seg_err = (a.astype(ERROR_DTYPE) for a in segment_errors_m(
        pos, names, ref_at.positions_m, ref_at.names))
    t = timed(timings, f"fusion_{variant}", t)
    fe = FusedEval(
        sensor_model=fi.sensor_model, variant=str(variant), sensors=fi.sensors,
        joint_err_m=body, seg_len_m=lengths, seg_err_m=seg_err, time_s=time_s,
        names=tuple(names), positions_mocap_m=None, n_gated=n_gated,
        joint_err_by_frame={"body": body}, nis=nis, swaps=swaps,
        own_registration=(np.asarray(reg.rotation), np.asarray(reg.translation_m),
                          float(reg.points_used)),
        positions_m=pos.astype(np.float32),
        reference_m=np.asarray(ref_at.positions_m, dtype=np.float32),
        reference_names=tuple(ref_at.names),
        model_angles_deg=model_angles, model_angle_names=tuple(model.angle_names),
    )
    del pos, ref_at
    if ctx.world_registration is None:  # one trial: nothing out of sample
        _score_world(ctx, trial_id, fe, np.asarray(reg.rotation),
                     np.asarray(reg.translation_m))
        timed(timings, "fused_files", t)
    return fe, timings


def _score_world(ctx: RunContext, trial_id: str, fe: FusedEval, rotation: np.ndarray,
                 translation_m: np.ndarray) -> None:
    """Score ``fe`` in the world frame with ``p_mocap = R p + t``, write its joint centres
    (``ctx.fused_dir``) or keep them (``positions_mocap_m``), drop the kept arrays."""
    assert fe.positions_m is not None and fe.reference_m is not None
    pos_mocap = apply_transform(fe.positions_m, rotation, translation_m)
    ref = fe.reference_m.astype(float)
    world = joint_errors_m(pos_mocap, list(fe.names), ref,
                           list(fe.reference_names), frame="world").astype(ERROR_DTYPE)
    fe.joint_err_by_frame["world"] = world
    fe.angles_deg, fe.angle_err_deg = (a.astype(ERROR_DTYPE) for a in angle_errors_deg(
        pos_mocap, fe.names, ref, fe.reference_names))
    del ref
    fe.joint_err_m = fe.joint_err_by_frame[ctx.options.frame]
    fe.positions_m = fe.reference_m = None
    fe.positions_mocap_m = pos_mocap
    if ctx.fused_dir is not None:
        write_fused(Path(ctx.fused_dir), trial_id, fe)
        fe.positions_mocap_m = fe.model_angles_deg = None


def score_fused_world(ctx: RunContext, trials: Sequence[TrialResult]) -> None:
    """Score every fused skeleton of a session of several trials in the world frame with the
    mean (:func:`mean_transform`) of the *other* trials' registrations of the same sensor
    model and variant (out of sample), in place; writes the fused joint centres.

    The fused skeleton has its own bias, a blend of its cameras': registering it with its
    anchor camera's registration would carry that camera's bias correction onto a skeleton
    that does not have it. Each fused variant is registered as a camera is.
    """
    own: dict[str, dict[str, tuple[np.ndarray, np.ndarray, float]]] = {}
    for tr in trials:
        own[tr.trial_id] = {}
        for fe in tr.fused:
            if fe.positions_m is not None and fe.own_registration is not None:
                own[tr.trial_id][f"{fe.sensor_model}/{fe.variant}"] = fe.own_registration
    regs = out_of_sample_registrations(own)
    for tr in trials:
        t = time.perf_counter()
        for fe in tr.fused:
            if fe.positions_m is None:
                continue
            key = f"{fe.sensor_model}/{fe.variant}"
            rot, trans = (regs[tr.trial_id][key] if regs is not None
                          else own[tr.trial_id][key][:2])
            _score_world(ctx, tr.trial_id, fe, rot, trans)
        tr.timings_s["fused_files"] = (tr.timings_s.get("fused_files", 0.0)
                                       + time.perf_counter() - t)


def session_noises(ctx: RunContext, preps: Sequence[TrialPrep]
                   ) -> dict[tuple[str, tuple[str, ...]], NoiseEstimate]:
    """Per fused group (sensor model and its cameras), the cameras' noise estimated from the
    streams of every trial of the session that holds that group (the cameras do not change
    between trials); empty with ``[fusion] noise = "protocol"``."""
    groups: dict[tuple[str, tuple[str, ...]], list[list[Any]]] = {}
    for prep in preps:
        for fi in prep.fusion:
            groups.setdefault((fi.sensor_model, fi.sensors), []).append(list(fi.streams))
    out = {}
    for key, streams in groups.items():
        try:
            est = session_noise(streams, ctx.protocol.fusion)
        except KinectEvalError as exc:
            raise RunStageError(f"{key[0]} fusion of sensors {', '.join(key[1])}: noise "
                                f"estimate: {exc}") from exc
        if est is not None:
            out[key] = est
    return out


def fusion_jobs(ctx: RunContext, prep: TrialPrep) -> list[tuple[FusionInput, tuple[str, ...]]]:
    """One job per sensor model and forward filter: the run's variants that differ only by
    ``_rts`` share one (:func:`fuse_group`), in the order of their first variant."""
    groups: dict[Any, list[str]] = {}
    for v in run_variants(ctx):
        groups.setdefault(forward_key(v), []).append(v)
    return [(fi, tuple(g)) for fi in prep.fusion for g in groups.values()]


def in_run_order(ctx: RunContext, prep: TrialPrep,
                 fused: Sequence[tuple[FusedEval, dict[str, float]]]
                 ) -> list[tuple[FusedEval, dict[str, float]]]:
    """The fused evaluations of a trial in the order of its sensor models, then of the run's
    variants (as one job per variant would give them)."""
    rank = {(fi.sensor_model, v): n for n, (fi, v) in enumerate(
        (fi, v) for fi in prep.fusion for v in run_variants(ctx))}
    return sorted(fused, key=lambda fe_t: rank[(fe_t[0].sensor_model, fe_t[0].variant)])


def assemble_trial(prep: TrialPrep, fused: Sequence[tuple[FusedEval, dict[str, float]]]
              ) -> TrialResult:
    timings = dict(prep.timings_s)
    for fe, tm in fused:
        for k, v in tm.items():
            key = f"{k}_{fe.sensor_model}" if k.startswith("fusion_") else k
            timings[key] = timings.get(key, 0.0) + v
    return TrialResult(
        trial_id=prep.trial_id, task=prep.task, n_mocap_frames=prep.n_mocap_frames,
        reference_notes=tuple(prep.reference.notes), cameras=prep.cameras,
        fused=[fe for fe, _ in fused], calibration=prep.calibration, timings_s=timings,
        reference_seg_len_m=prep.reference_seg_len_m,
        reference_time_s=np.asarray(prep.reference.time_s, dtype=float),
        reference_angles_deg=prep.reference_angles_deg,
    )
