"""Simulate a whole protocol in memory: subject, trials, markers, every camera (pure arrays).

:func:`simulate_arrays` is what both the session writer and the fit use; nothing here touches
files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinect_eval.errors import KinectEvalError
from kinect_eval.simulate.anthropometry import Subject, make_subject
from kinect_eval.simulate.literature import simulate_literature_camera
from kinect_eval.simulate.markers import simulate_markers
from kinect_eval.simulate.noise import stream
from kinect_eval.simulate.protocol import SensorModel, SimulationProtocol
from kinect_eval.simulate.sensors import CameraPose, CameraTrial, camera_pose, simulate_camera
from kinect_eval.simulate.truth import Pose, TaskTiming, make_timing, pose_at

__all__ = ["SessionArrays", "TrialArrays", "camera_poses", "draw_offsets", "simulate_arrays"]


@dataclass(frozen=True)
class TrialArrays:
    """One simulated trial: mocap-rate truth and markers, and each camera's recording."""

    id: str
    timing: TaskTiming
    mocap_time_s: np.ndarray            # (N,)
    truth: Pose                         # at mocap_time_s
    marker_labels: tuple[str, ...]
    markers_m: np.ndarray               # (N, M, 3), NaN in gaps
    cameras: dict[str, CameraTrial]


@dataclass(frozen=True)
class SessionArrays:
    protocol: SimulationProtocol
    seed: int
    subject: Subject
    mocap_rate_hz: float
    cameras: dict[str, CameraPose]
    trials: tuple[TrialArrays, ...]


def _draw_offset(m: SensorModel, r: np.random.Generator) -> float:
    """One clock offset of sensor model ``m``: normal (mean, SD), or uniform within
    ``clock_offset_range_s`` of the mean when that is set."""
    if m.clock_offset_range_s > 0:
        return float(m.clock_offset_mean_s + r.uniform(-m.clock_offset_range_s,
                                                       m.clock_offset_range_s))
    return float(r.normal(m.clock_offset_mean_s, m.clock_offset_sd_s))


def draw_offsets(protocol: SimulationProtocol, seed: int, trial_id: str) -> dict[str, float]:
    """Clock offset (camera minus mocap, s) of every sensor for one trial."""
    out: dict[str, float] = {}
    shared: dict[str, float] = {}
    chain_pos: dict[str, int] = {}
    for s in protocol.sensors:
        m = protocol.models[s.model]
        if m.clock_shared:
            if s.model not in shared:
                r = stream(seed, "clock", s.model, trial_id)
                shared[s.model] = _draw_offset(m, r)
                chain_pos[s.model] = 0
            out[s.id] = shared[s.model] + chain_pos[s.model] * m.subordinate_delay_s
            chain_pos[s.model] += 1
        else:
            r = stream(seed, "clock", s.id, trial_id)
            out[s.id] = _draw_offset(m, r)
    return out


def camera_poses(protocol: SimulationProtocol, seed: int) -> dict[str, CameraPose]:
    c = protocol.cameras
    out = {}
    per_place: dict[float, int] = {}
    for s in protocol.sensors:
        k = per_place.get(s.placement_deg, 0)
        per_place[s.placement_deg] = k + 1
        lateral = (k - 0.5) * float(c.get("lateral_spacing_m", 0.0))
        layout = protocol.layout(s.model)
        out[s.id] = camera_pose(
            s.id, s.model, s.placement_deg, layout.axes, distance_m=float(c["distance_m"]),
            height_m=float(c["height_m"]), look_at_height_m=float(c["look_at_height_m"]),
            lateral_m=lateral, jitter_deg=float(c.get("pose_jitter_deg", 0.0)),
            jitter_m=float(c.get("position_jitter_m", 0.0)), rng=stream(seed, "camera-pose", s.id))
    return out


def simulate_arrays(
    protocol: SimulationProtocol,
    seed: int = 0,
    *,
    tasks: list[str] | None = None,
    repetitions: int | None = None,
    duration_s: float | None = None,
    mocap_rate_hz: float | None = None,
    with_markers: bool = True,
    stature_m: float | None = None,
) -> SessionArrays:
    """Simulate ``protocol`` with ``seed``; options shrink it (tasks, repetitions per task,
    maximum trial duration) or change the mocap rate. ``stature_m`` fixes the subject's
    stature (a cohort draws it, :func:`kinect_eval.simulate.api.simulate_cohort`); the
    segment proportions are still drawn from ``seed``."""
    if repetitions is not None and repetitions < 1:
        raise KinectEvalError(f"--repetitions must be at least 1, got {repetitions}")
    if duration_s is not None and duration_s <= 0:
        raise KinectEvalError(f"--duration-s must be positive, got {duration_s}")
    rate = float(mocap_rate_hz or protocol.mocap_rate_hz)
    if not rate > 0:
        raise KinectEvalError(f"--mocap-rate-hz must be positive, got {mocap_rate_hz}")
    names = [t.name for t in protocol.tasks] if not tasks else list(tasks)
    specs = [protocol.task(n) for n in names]
    sp = protocol.subject
    if stature_m is not None and not stature_m > 0:
        raise KinectEvalError(f"stature must be positive, got {stature_m}")
    subject = make_subject(
        stream(seed, "subject"),
        stature_mean_m=sp.get("stature_mean_m", 1.75) if stature_m is None else stature_m,
        stature_sd_m=sp.get("stature_sd_m", 0.07) if stature_m is None else 0.0,
        proportion_sd=sp.get("proportion_sd", 0.02),
        asymmetry_sd=sp.get("asymmetry_sd", 0.01))
    cams = camera_poses(protocol, seed)
    c = protocol.cameras
    mset = protocol.marker_set_definition()
    keys = list(mset.labels)
    labels = tuple(mset.labels[k] for k in keys)
    trials = []
    for spec in specs:
        tid = spec.name
        timing = make_timing(
            spec.name, stream(seed, "timing", tid), repetitions=repetitions or spec.repetitions,
            repetition_s=spec.repetition_s, repetition_sd=spec.repetition_sd,
            amplitude_sd=spec.amplitude_sd, rest_start_s=spec.rest_start_s,
            rest_end_s=spec.rest_end_s, ramp_s=spec.ramp_s, duration_s=duration_s)
        t = np.arange(int(np.floor(timing.duration_s * rate)) + 1) / rate
        truth = pose_at(subject, timing, t)
        if with_markers:
            mk = simulate_markers(truth, subject, keys, protocol.markers, rate,
                                  stream(seed, "markers", tid))
        else:
            mk = np.zeros((t.size, 0, 3))
        offsets = draw_offsets(protocol, seed, tid)
        recs = {}
        for s in protocol.sensors:
            model = protocol.models[s.model]
            # the sensor model's error_model picks the camera model (same arguments, same
            # CameraTrial): the fitted one of sensors.py or the literature one
            camera_model = (simulate_literature_camera if model.error_model == "literature"
                            else simulate_camera)
            recs[s.id] = camera_model(
                seed, tid, subject, timing, cams[s.id], model, protocol.layout(s.model),
                rate_hz=float(c["rate_hz"]),
                distance_m=float(c.get("reference_distance_m", c["distance_m"])),
                offset_s=offsets[s.id], start_delay_s=tuple(c["start_delay_s"]),
                stop_early_s=tuple(c["stop_early_s"]))
        trials.append(TrialArrays(id=tid, timing=timing, mocap_time_s=t, truth=truth,
                                  marker_labels=labels, markers_m=mk, cameras=recs))
    return SessionArrays(protocol=protocol, seed=seed, subject=subject, mocap_rate_hz=rate,
                         cameras=cams, trials=tuple(trials))
