"""A simulation protocol (``protocols/<name>.toml``) parsed into small frozen dataclasses.

Millimetres in the file become metres here. A missing or malformed key raises
:class:`~kinect_eval.errors.ManifestError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval.errors import KinectEvalError, ManifestError
from kinect_eval.io.resources import load_layout
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS, JointLayout
from kinect_eval.reference.centres import MarkerSet
from kinect_eval.reference.markersets import load_marker_set
from kinect_eval.session.protocol_file import read_protocol_table
from kinect_eval.simulate.literature_params import (
    ERROR_MODELS,
    LiteratureModel,
    check_camera_quality,
    parse_literature,
)
from kinect_eval.simulate.markers import MarkerModel

__all__ = ["BIAS_FRAMES", "DEFAULT_JOINT_ERROR", "DEFAULT_LENGTH_ERROR", "PLACEMENT_COLUMNS",
    "SensorModel", "SensorSpec", "SimulationProtocol", "TaskSpec", "parse_protocol",
    "load_simulation_protocol", "placement_key"]

#: placement column of the published tables for a placement in degrees
PLACEMENT_COLUMNS = {0: "raw_0", -80: "raw_m80", 80: "raw_p80"}


def placement_key(placement_deg: float) -> str:
    p = int(round(placement_deg))
    if p in PLACEMENT_COLUMNS:
        return PLACEMENT_COLUMNS[p]
    return f"raw_{'m' if p < 0 else 'p'}{abs(p)}"


@dataclass(frozen=True)
class TaskSpec:
    name: str
    repetitions: int
    repetition_s: float
    repetition_sd: float
    amplitude_sd: float
    rest_start_s: float
    rest_end_s: float
    ramp_s: float


@dataclass(frozen=True)
class SensorSpec:
    id: str
    model: str
    placement_deg: float


@dataclass(frozen=True)
class SensorModel:
    """Every parameter of one sensor model (metres, seconds, radians).

    ``joint_error[column][joint] = (bias_m, slow_sd_m, tail)`` for the placement columns
    (``raw_0``, ``raw_m80``, ``raw_p80``); ``length_error[segment] = (bias_m, sd_m, tail)``.
    """

    name: str
    layout: str
    sdk_version: str
    file_format: str
    slow_tau_s: float
    envelope_tau_s: float
    white_sd_m: np.ndarray
    depth_gain_per_m: float
    angle_gain: float
    occlusion_gain: float
    occlusion_torso_radius_m: float
    occlusion_limb_radius_m: float
    occlusion_smoothing_s: float
    inferred_threshold: float
    swap_view_angle_deg: float
    direction_randomness: float
    toward_camera_weight: float
    other_bias_m: float
    other_slow_m: float
    pelvis_slow_m: float
    spine_base_offset_m: np.ndarray
    length_tau_s: float
    clock_offset_mean_s: float
    clock_offset_sd_s: float
    clock_shared: bool
    clock_jitter_sd_s: float
    subordinate_delay_s: float
    frame_loss_probability: float
    glitch_probability: float
    glitch_size_m: tuple[float, float]
    bias_direction: Mapping[str, np.ndarray]
    joint_error: Mapping[str, Mapping[str, tuple[float, float, float]]]
    length_error: Mapping[str, tuple[float, float, float]]
    # optional keys (stress profiles, docs/simulation.md "Stress profiles"); defaults = off
    bias_frame: str = "segment"
    pelvis_error_m: tuple[float, float] = (0.0, 0.0)
    swap_rate_per_min: float = 0.0
    swap_duration_s: tuple[float, float] = (0.3, 1.0)
    swap_min_view_deg: float = 45.0
    swap_leg_fraction: float = 0.6
    loss_burst_rate_per_min: float = 0.0
    loss_burst_s: tuple[float, float] = (0.2, 1.0)
    fov_deg: tuple[float, float] | None = None
    #: which camera error model simulates this sensor model: "fitted" (sensors.py, the tables
    #: above) or "literature" (literature.py, the parameters in ``literature``)
    error_model: str = "fitted"
    literature: LiteratureModel | None = None
    #: half-width (s) of a uniform clock-offset draw around ``clock_offset_mean_s``, each
    #: trial (a recording whose devices' streams were cut separately); 0: the normal draw
    clock_offset_range_s: float = 0.0

    @property
    def has_state(self) -> bool:
        return self.file_format == "kinect2_csv"

    def joint_error_at(self, placement_deg: float) -> Mapping[str, tuple[float, float, float]]:
        """The error table of a placement: the fitted column when there is one, else linear
        interpolation between the two fitted placements around it (same side), and the
        nearest fitted one beyond them (so a camera at ±45° or ±100° keeps errors of the
        fitted size; the view-angle and depth modulations add the rest)."""
        col = placement_key(placement_deg)
        if col in self.joint_error or not self.joint_error:
            return self.joint_error.get(col, {})
        fitted = sorted((float(p), c) for p, c in PLACEMENT_COLUMNS.items()
                        if c in self.joint_error and (p == 0 or np.sign(p) == np.sign(
                            placement_deg) or placement_deg == 0))
        if not fitted:
            return {}
        xs = [p for p, _ in fitted]
        x = float(placement_deg)
        if x <= xs[0]:
            return self.joint_error[fitted[0][1]]
        if x >= xs[-1]:
            return self.joint_error[fitted[-1][1]]
        k = int(np.searchsorted(xs, x)) - 1
        (x0, c0), (x1, c1) = fitted[k], fitted[k + 1]
        w = (x - x0) / (x1 - x0)
        a, b = self.joint_error[c0], self.joint_error[c1]
        return {j: tuple((1 - w) * a[j][i] + w * b[j][i] for i in range(3))  # type: ignore[misc]
                for j in a if j in b}


@dataclass(frozen=True)
class SimulationProtocol:
    name: str
    path: Path
    marker_set: str
    published: str
    mocap_rate_hz: float
    marker_diameter_mm: float
    markers: MarkerModel
    subject: Mapping[str, float]
    tasks: tuple[TaskSpec, ...]
    cameras: Mapping[str, Any]
    sensors: tuple[SensorSpec, ...]
    models: Mapping[str, SensorModel]
    fusion: Mapping[str, Any] = field(default_factory=dict)
    #: the stress profile merged in (None: the protocol as shipped)
    profile: str | None = None
    #: the parsed (merged) TOML table this protocol was read from
    table: Mapping[str, Any] = field(default_factory=dict)
    #: the marker set named by ``marker_set`` and each sensor model's joint layout, resolved
    #: by :func:`load_simulation_protocol` (the simulator reads no file)
    marker_set_def: MarkerSet | None = None
    layouts: Mapping[str, JointLayout] = field(default_factory=dict)

    def layout(self, model: str) -> JointLayout:
        """The joint layout of sensor model ``model``."""
        if model not in self.layouts:
            raise KinectEvalError(f"protocol {self.name!r}: no layout resolved for sensor "
                                  f"model {model!r} (load it with load_simulation_protocol)")
        return self.layouts[model]

    def marker_set_definition(self) -> MarkerSet:
        """The marker set the simulated markers are labelled with."""
        if self.marker_set_def is None:
            raise KinectEvalError(f"protocol {self.name!r}: marker set {self.marker_set!r} not "
                                  f"resolved (load it with load_simulation_protocol)")
        return self.marker_set_def

    def task(self, name: str) -> TaskSpec:
        for t in self.tasks:
            if t.name == name:
                return t
        raise KinectEvalError(
            f"protocol {self.name!r} has no task {name!r} (tasks: "
            f"{', '.join(t.name for t in self.tasks)})")


DEFAULT_JOINT_ERROR = (0.05, 0.03, 0.3)
#: frames a systematic bias direction can be fixed in (sensors.py)
BIAS_FRAMES = ("segment", "body", "camera", "world")
DEFAULT_LENGTH_ERROR = (0.02, 0.01, 0.3)


def _get(d: Mapping[str, Any], key: str, where: str, path: Path) -> Any:
    if key not in d:
        raise ManifestError(f"{path}: missing key {where}{key}")
    return d[key]


def _model(name: str, d: Mapping[str, Any], path: Path, source: str) -> SensorModel:
    """One sensor model's table; ``source`` names the protocol (and the stress profile merged
    into it) in the messages of the error-model keys."""
    w = f"[sensor_models.{name}]."

    def g(k: str) -> Any:
        return _get(d, k, w, path)

    def f(k: str) -> float:
        v = g(k)
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise ManifestError(f"{path}: {w}{k} must be a number, got {v!r}")
        return float(v)

    dirs = {k: np.asarray(v, dtype=float) for k, v in dict(d.get("bias_direction", {})).items()}
    je: dict[str, dict[str, tuple[float, float, float]]] = {}
    for col, table in dict(d.get("joint_error", {})).items():
        je[col] = {}
        for j, cell in table.items():
            if j not in RETAINED_JOINTS or len(cell) != 3:
                raise ManifestError(f"{path}: {w}joint_error.{col}.{j}: expected one of the "
                                    f"retained joints = [bias_mm, slow_sd_mm, tail]")
            je[col][j] = (cell[0] / 1000.0, cell[1] / 1000.0, float(cell[2]))
    le: dict[str, tuple[float, float, float]] = {}
    for s, cell in dict(d.get("length_error", {})).items():
        if s not in SEGMENTS or len(cell) != 3:
            raise ManifestError(f"{path}: {w}length_error.{s}: expected a Table 3 segment = "
                                f"[bias_mm, sd_mm, tail]")
        le[s] = (cell[0] / 1000.0, cell[1] / 1000.0, float(cell[2]))
    gs = g("glitch_size_mm")

    def pair(k: str, default: tuple[float, float], scale: float = 1.0) -> tuple[float, float]:
        v = d.get(k, None)
        if v is None:
            return default
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
            raise ManifestError(f"{path}: {w}{k} must be a pair of numbers, got {v!r}")
        return (float(v[0]) * scale, float(v[1]) * scale)

    def opt(k: str, default: float) -> float:
        return f(k) if k in d else default

    bias_frame = str(d.get("bias_frame", "segment"))
    if bias_frame not in BIAS_FRAMES:
        raise ManifestError(f"{path}: {w}bias_frame must be one of {', '.join(BIAS_FRAMES)}, "
                            f"got {bias_frame!r}")
    fov = pair("fov_deg", (0.0, 0.0))
    error_model = d.get("error_model", "fitted")
    if error_model not in ERROR_MODELS:
        raise ManifestError(f"{source}: {w}error_model must be one of "
                            f"{', '.join(ERROR_MODELS)}, got {error_model!r}")
    # the literature table is checked whenever it is given, used when error_model selects it
    lit = (parse_literature(d.get("literature"), f"[sensor_models.{name}.literature]", source)
           if "literature" in d or error_model == "literature" else None)
    extra = dict(
        error_model=str(error_model), literature=lit,
        bias_frame=bias_frame,
        pelvis_error_m=pair("pelvis_error_mm", (0.0, 0.0), 1e-3),
        swap_rate_per_min=opt("swap_rate_per_min", 0.0),
        swap_duration_s=pair("swap_duration_s", (0.3, 1.0)),
        swap_min_view_deg=opt("swap_min_view_deg", 45.0),
        swap_leg_fraction=opt("swap_leg_fraction", 0.6),
        loss_burst_rate_per_min=opt("loss_burst_rate_per_min", 0.0),
        loss_burst_s=pair("loss_burst_s", (0.2, 1.0)),
        fov_deg=fov if fov[0] > 0 and fov[1] > 0 else None,
        clock_offset_range_s=opt("clock_offset_range_s", 0.0),
    )
    return SensorModel(
        name=name, layout=str(g("layout")), sdk_version=str(g("sdk_version")),
        file_format=str(g("file_format")), slow_tau_s=f("slow_tau_s"),
        envelope_tau_s=f("envelope_tau_s"),
        white_sd_m=np.asarray(g("white_sd_mm"), dtype=float) / 1000.0,
        depth_gain_per_m=f("depth_gain_per_m"), angle_gain=f("angle_gain"),
        occlusion_gain=f("occlusion_gain"),
        occlusion_torso_radius_m=f("occlusion_torso_radius_m"),
        occlusion_limb_radius_m=f("occlusion_limb_radius_m"),
        occlusion_smoothing_s=f("occlusion_smoothing_s"),
        inferred_threshold=f("inferred_threshold"),
        swap_view_angle_deg=f("swap_view_angle_deg"),
        direction_randomness=f("direction_randomness"),
        toward_camera_weight=f("toward_camera_weight"),
        other_bias_m=f("other_bias_mm") / 1000.0, other_slow_m=f("other_slow_mm") / 1000.0,
        pelvis_slow_m=f("pelvis_slow_mm") / 1000.0,
        spine_base_offset_m=np.asarray(g("spine_base_offset_mm"), dtype=float) / 1000.0,
        length_tau_s=f("length_tau_s"), clock_offset_mean_s=f("clock_offset_mean_s"),
        clock_offset_sd_s=f("clock_offset_sd_s"), clock_shared=bool(g("clock_shared")),
        clock_jitter_sd_s=f("clock_jitter_sd_s"), subordinate_delay_s=f("subordinate_delay_s"),
        frame_loss_probability=f("frame_loss_probability"),
        glitch_probability=f("glitch_probability"),
        glitch_size_m=(float(gs[0]) / 1000.0, float(gs[1]) / 1000.0),
        bias_direction=dirs, joint_error=je, length_error=le, **extra,  # type: ignore[arg-type]
    )


def parse_protocol(path: Path, d: Mapping[str, Any]) -> SimulationProtocol:
    """A protocol from its parsed TOML table ``d`` (``path`` names it in errors)."""
    try:
        mo = d["mocap"]
        markers = MarkerModel(
            sta_sd_m=mo["soft_tissue_sd_mm"] / 1000.0, sta_tau_s=float(mo["soft_tissue_tau_s"]),
            sta_slide_m_per_rad=mo["soft_tissue_slide_mm_per_rad"] / 1000.0,
            white_sd_m=mo["white_sd_mm"] / 1000.0,
            gap_rate_per_min=float(mo["gap_rate_per_marker_per_min"]),
            gap_frames=(int(mo["gap_frames"][0]), int(mo["gap_frames"][1])),
        )
        tasks = tuple(TaskSpec(
            name=t["name"], repetitions=int(t["repetitions"]),
            repetition_s=float(t["repetition_s"]), repetition_sd=float(t["repetition_sd"]),
            amplitude_sd=float(t["amplitude_sd"]), rest_start_s=float(t["rest_start_s"]),
            rest_end_s=float(t["rest_end_s"]), ramp_s=float(t.get("ramp_s", 0.0)),
        ) for t in d["tasks"])
        sensors = tuple(SensorSpec(id=s["id"], model=s["model"],
                                   placement_deg=float(s["placement_deg"]))
                        for s in d["sensors"])
        prof = d.get("profile")
        source = (f"{path} with stress profile {prof.get('name')!r}" if isinstance(prof, dict)
                  else str(path))
        models = {k: _model(k, v, path, source) for k, v in d["sensor_models"].items()}
        proto = SimulationProtocol(
            name=str(d.get("name", path.stem)), path=path, marker_set=str(d["marker_set"]),
            published=str(d.get("published", d.get("name", path.stem))),
            mocap_rate_hz=float(mo["rate_hz"]),
            marker_diameter_mm=float(mo.get("marker_diameter_mm", 14.0)), markers=markers,
            subject={k: float(v) for k, v in d["subject"].items()}, tasks=tasks,
            cameras=dict(d["cameras"]), sensors=sensors, models=models,
            fusion=dict(d.get("fusion", {})),
            profile=(str(d["profile"]["name"]) if isinstance(d.get("profile"), dict)
                     else None),
            table=d,
        )
    except KeyError as exc:
        raise ManifestError(f"{path}: missing key {exc.args[0]!r}") from None
    except (TypeError, ValueError, IndexError) as exc:
        raise ManifestError(f"{path}: malformed protocol: {exc}") from None
    for s in proto.sensors:
        if s.model not in proto.models:
            raise ManifestError(f"{path}: sensor {s.id!r} uses model {s.model!r}, which has no "
                                f"[sensor_models.{s.model}] table")
    for name, m in proto.models.items():
        if m.literature is not None:
            check_camera_quality(m.literature, name,
                                 {s.id for s in proto.sensors if s.model == name}, source)
    return proto


def load_simulation_protocol(name_or_path: str | Path, profile: str | Path | None = None
                             ) -> SimulationProtocol:
    """The simulator's view of a protocol (by shipped name or path; ``profile`` merges a stress
    profile's overrides in, and the name becomes ``<name>+<profile>``), with its marker set and
    every sensor model's joint layout read, so the simulation itself reads no file."""
    path, d = read_protocol_table(name_or_path, profile)
    proto = parse_protocol(path, d)
    layouts = {name: load_layout(m.layout) for name, m in proto.models.items()}
    return dataclasses.replace(proto, marker_set_def=load_marker_set(proto.marker_set),
                               layouts=layouts)


