"""Multi-camera skeleton fusion by an extended Kalman filter (paper §2.2-2.3, eq. 1-13).

Pipeline::

    streams = [make_stream(rec, sensor_id="k2_m80", rotation=R, translation_m=t,
                           time_offset_s=dt) for ...]      # common frame, mocap clock
    model = load_model()                                   # protocols/models/*.toml
    result = fuse(streams, model, variant="H", config=FusionConfig.from_mapping(d))

Per output frame the sensors' joint centres are combined by measurement fusion (eq. 7-9):
with diagonal ``R_s`` the fused measurement is the elementwise information-weighted mean and
``R = (sum R_s^-1)^-1``; eq. 8 reduces to ``H`` because every sensor shares the same measurement
model ``h``. A sensor without a frame within ``delta_max_s`` of the output time, or a joint that
is NaN or not tracked, contributes no information (its rows drop out, the state keeps its size);
a frame with no measurement at all is only predicted. Variants ("H", "noH", "_gate", "_rts",
"_cv") are described in ``docs/fusion.md``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from scipy.stats import chi2
from threadpoolctl import threadpool_limits

from kinect_eval.alignment.timealign import match_frames
from kinect_eval.errors import FusionError, KinectEvalError, ModelError
from kinect_eval.fusion import ekf, kernels
from kinect_eval.fusion.adaptive_r import AdaptiveR
from kinect_eval.fusion.heuristics import body_yaw as _body_yaw
from kinect_eval.fusion.heuristics import check_heuristic_names, sensor_weights, w_skeleton
from kinect_eval.fusion.heuristics import spine_base_depth as _spine_base_depth
from kinect_eval.fusion.kinematics import HumanModel, Kinematics, inverse_kinematics
from kinect_eval.fusion.model import load_model  # re-exported: the model a fusion needs
from kinect_eval.fusion.noise import NoiseEstimate, estimate_noise
from kinect_eval.fusion.swaps import LIMB_CHAINS, SwapDetector
from kinect_eval.joints import CANONICAL_JOINTS, SEGMENTS
from kinect_eval.recordings import JointCentres, SkeletonRecording
from kinect_eval.segments import segment_lengths

__all__ = [
    "DEFAULT_VARIANTS", "FUSED_JOINTS", "FusionConfig", "FusionResult", "SegmentLengthRows",
    "SensorStream", "Variant", "check_length_settings", "forward_key", "fuse", "fuse_variants",
    "length_measurements", "length_noise_scales", "load_model", "make_stream", "parse_variant",
    "session_noise", "swap_companions", "NOISE_SOURCES", "NoiseEstimate",
]

#: The 18 joint centres of the human model, in the order of ``h(x)``.
FUSED_JOINTS: tuple[str, ...] = (
    "spine_base", "spine_mid", "neck", "head", "shoulder_l", "shoulder_r",
    "elbow_l", "elbow_r", "wrist_l", "wrist_r", "hip_l", "hip_r",
    "knee_l", "knee_r", "ankle_l", "ankle_r", "foot_l", "foot_r",
)

#: Variants the run pipeline reports: the paper's two (fixed R, no swap handling) and three of
#: ours (all with left/right swap handling).
DEFAULT_VARIANTS: tuple[str, ...] = ("H", "noH", "noH_swap_gate", "noH_swap_gate_rts",
                                     "H_swap_gate_rts")

TRACKED, INFERRED, ABSENT = 2, 1, 0
#: the values of ``[fusion] noise``
NOISE_SOURCES: tuple[str, ...] = ("session", "protocol")


# --------------------------------------------------------------------------------------------
# configuration


def _default_heuristics() -> dict[str, tuple[str, ...]]:
    allh = ("depth", "rotation", "skeleton", "time")
    return {"kinect2": allh, "azure_kinect": allh}


#: the shipped protocol's R per joint and held lengths (docs/fusion.md): the pelvis taken whole
#: from every camera with a smaller R, wrists and feet with a larger one, the limb lengths held
_PELVIS: tuple[str, ...] = ("spine_base", "hip_l", "hip_r")
_JOINT_SIGMA_SCALE: dict[str, float] = {"spine_base": 0.1, "hip_l": 0.1, "hip_r": 0.1,
                                        "wrist_l": 2.0, "wrist_r": 2.0, "foot_l": 2.0,
                                        "foot_r": 2.0}
#: the shipped protocol's ``length_measurements`` (docs/fusion.md, "Segment lengths")
_LENGTH_MEASUREMENTS: tuple[str, ...] = ("clavicle_l", "clavicle_r")
_LENGTH_NOISE_SCALE: dict[str, float] = {"upper_arm": 0.03, "forearm": 0.03, "shank": 0.03,
                                         "foot": 0.03}


@dataclass(frozen=True)
class FusionConfig:
    """Fusion settings (the protocol file's ``[fusion]`` table). Units in the names.

    The defaults are the shipped protocol's (``protocols/colombel2020.toml``; a test keeps
    them equal), so ``fuse`` without a protocol runs the filter ``run`` runs.

    Process noise is given as a spectral density: the variance added per prediction is
    ``q**2 * dt``. ``sigma_*_m`` are the per-coordinate standard deviations of a tracked and an
    inferred (Kinect 2 Inferred / Azure LOW) joint before the heuristics divide ``R``.
    """

    placements_deg: tuple[float, ...] = (-80.0, 80.0)
    delta_max_s: float = 0.034
    w_theta_min: float = 0.1
    gate_probability: float = 0.999
    sigma_tracked_m: float = 0.03
    sigma_inferred_m: float = 0.06
    q_angle_rad_per_sqrt_s: float = 1.0
    q_length_m_per_sqrt_s: float = 0.002
    q_root_m_per_sqrt_s: float = 0.3
    heuristics: Mapping[str, tuple[str, ...]] = field(default_factory=_default_heuristics)
    #: per-joint multiplier of the measurement SD (``[fusion.joint_sigma_scale]``, default 1):
    #: R per sensor *and joint*. Depth cameras track the pelvis far better than the limbs
    #: (paper Table 2: hips 17-38 mm against 40-300 mm elsewhere), and the evaluation's body
    #: frame hangs on the hip line, so the pelvis joints deserve a smaller R.
    joint_sigma_scale: Mapping[str, float] = field(
        default_factory=lambda: dict(_JOINT_SIGMA_SCALE))
    #: joints whose R ignores the tracking state (an Inferred / LOW joint counts as tracked;
    #: ``[fusion] state_blind_joints``). A side camera marks the far hip Inferred, so with the
    #: state each hip would come from a different camera and the hip line, hence the body
    #: frame, would mix two cameras' frames and biases (1 cm between them tilts it by 4°).
    #: The pelvis is rigid: take it whole from every camera.
    state_blind_joints: tuple[str, ...] = _PELVIS
    # beyond the paper's keys (documented in docs/fusion.md)
    cv_q_angle_rad_per_s_per_sqrt_s: float = 5.0
    cv_q_root_m_per_s_per_sqrt_s: float = 3.0
    cv_velocity_time_constant_s: float = 0.5
    p0_root_m: float = 0.05
    p0_angle_rad: float = 0.2
    p0_length_m: float = 0.02
    p0_velocity_rad_per_s: float = 1.0
    #: prior SD of the root (translation) velocities of ``_cv``; angles use the rad/s key
    p0_root_velocity_m_per_s: float = 1.0
    init_window_s: float = 1.0
    #: initial segment lengths: ``"cameras"`` (median of each camera's own bone lengths) or
    #: ``"fused"`` (bone lengths of the information-weighted mean point, eq. 7: two cameras
    #: whose distal joint points disagree in direction average to a point inside the sphere,
    #: so that length comes out short by cos(angle / 2))
    length_init: str = "cameras"
    #: per segment length (model length names), a factor on its prior SD ``p0_length_m`` and
    #: its random-walk rate ``q_length_m_per_sqrt_s`` (``[fusion.length_noise_scale]``): a
    #: small factor holds that length near its initial value
    length_noise_scale: Mapping[str, float] = field(
        default_factory=lambda: dict(_LENGTH_NOISE_SCALE))
    #: window of the initial lengths (seconds from the first frame with data); None = the
    #: ``init_window_s``; ``inf`` (the shipped protocol's) = the whole trial: the held lengths
    #: of ``length_noise_scale`` then start from every frame's camera lengths, not from one
    #: pose's
    length_init_window_s: float | None = math.inf
    #: symmetric model lengths estimated per side (``[fusion] side_lengths``): each is two
    #: lengths, ``<name>_r`` and ``<name>_l``, in a model loaded with
    #: ``load_model(side_lengths=...)``; () = the paper's one length per left/right pair.
    #: ``length_noise_scale`` may name either side or the pair (both sides)
    side_lengths: tuple[str, ...] = ()
    #: segments (:data:`kinect_eval.joints.SEGMENTS`) whose per-frame length in each camera
    #: enters the update as a measurement of the model's distance between the two joint
    #: centres (:class:`SegmentLengthRows`; ``[fusion] length_measurements``); () = none
    length_measurements: tuple[str, ...] = _LENGTH_MEASUREMENTS
    #: variance of such a length row: this factor times the sum of the two joints' variances
    #: (the first-order variance of the distance of two independent points is that sum)
    length_measurement_variance_scale: float = 0.25
    #: ``_swap``: hysteresis of the left/right swap test (twice the log-likelihood ratio,
    #: :mod:`kinect_eval.fusion.swaps`)
    swap_on_threshold: float = 13.8
    swap_off_threshold: float = 0.0
    #: ``_ar``: adaptive R (:mod:`kinect_eval.fusion.adaptive_r`): forgetting time constant,
    #: weight of the configured R at the start, floor and ceiling of the scale, one scale per
    #: sensor
    ar_time_constant_s: float = 5.0
    ar_prior_s: float = 1.0
    ar_alpha_min: float = 0.01
    ar_alpha_max: float = 100.0
    ar_per_sensor: bool = True
    #: where R comes from: ``"session"`` the cameras' own noise estimated from the
    #: session's recordings (:mod:`kinect_eval.fusion.noise`: per camera, joint and tracking
    #: level; ``sigma_*_m`` are then only its fallbacks), or ``"protocol"`` (default) the
    #: paper's constants ``sigma_tracked_m`` / ``sigma_inferred_m``. Either is multiplied by
    #: ``[fusion.joint_sigma_scale]`` and divided by the heuristics of ``H``.
    noise: str = "protocol"

    def __post_init__(self) -> None:
        pos = ("delta_max_s", "sigma_tracked_m", "sigma_inferred_m", "init_window_s",
               "q_angle_rad_per_sqrt_s", "q_length_m_per_sqrt_s", "q_root_m_per_sqrt_s",
               "cv_q_angle_rad_per_s_per_sqrt_s", "cv_q_root_m_per_s_per_sqrt_s",
               "cv_velocity_time_constant_s",
               "p0_root_m", "p0_angle_rad", "p0_length_m", "p0_velocity_rad_per_s",
               "p0_root_velocity_m_per_s",
               "ar_time_constant_s", "ar_prior_s", "ar_alpha_min", "ar_alpha_max",
               "length_measurement_variance_scale")
        for k in pos:
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise KinectEvalError(f"[fusion] {k} must be a positive number, got {v!r}")
        for j, v in self.joint_sigma_scale.items():
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise KinectEvalError(
                    f"[fusion.joint_sigma_scale] {j} must be a positive number, got {v!r}")
        if not 0.0 < self.w_theta_min <= 1.0:
            raise KinectEvalError("[fusion] w_theta_min must be in ]0, 1]")
        if not self.ar_alpha_min < 1.0 < self.ar_alpha_max:
            raise KinectEvalError("[fusion] need ar_alpha_min < 1 < ar_alpha_max")
        if not (math.isfinite(self.swap_on_threshold) and math.isfinite(self.swap_off_threshold)
                and self.swap_off_threshold < self.swap_on_threshold):
            raise KinectEvalError(
                "[fusion] swap_off_threshold must be below swap_on_threshold (finite numbers)")
        for j, v in self.length_noise_scale.items():
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise KinectEvalError(
                    f"[fusion.length_noise_scale] {j} must be a positive number, got {v!r}")
        if self.length_init not in ("cameras", "fused"):
            raise KinectEvalError("[fusion] length_init must be 'cameras' or 'fused', not "
                                  f"{self.length_init!r}")
        lw = self.length_init_window_s
        if lw is not None and not (isinstance(lw, int | float) and not math.isnan(lw)
                                   and lw > 0):
            raise KinectEvalError(
                f"[fusion] length_init_window_s must be a positive number of seconds or inf "
                f"(the whole trial), got {lw!r}")
        if self.noise not in NOISE_SOURCES:
            raise KinectEvalError(f"[fusion] noise must be one of {', '.join(NOISE_SOURCES)}, "
                                  f"not {self.noise!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise KinectEvalError("[fusion] gate_probability must be in ]0, 1[")
        unknown = sorted(set(self.length_measurements) - set(SEGMENTS))
        if unknown:
            raise KinectEvalError(
                f"[fusion] length_measurements: unknown segment(s) {', '.join(unknown)} "
                f"(known: {', '.join(SEGMENTS)})")
        if len(set(self.length_measurements)) != len(self.length_measurements):
            raise KinectEvalError("[fusion] length_measurements: a segment is listed twice")
        if len(set(self.side_lengths)) != len(self.side_lengths):
            raise KinectEvalError("[fusion] side_lengths: a length is listed twice")

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any] | None) -> FusionConfig:
        """Read the ``[fusion]`` table; an unknown key raises :class:`KinectEvalError`."""
        if d is None:
            return cls()
        known = {f.name for f in fields(cls)}
        kw: dict[str, Any] = {}
        for key, value in d.items():
            if key == "tuning":   # [fusion.tuning]: the record of what was tuned, not a setting
                continue
            if key not in known:
                raise KinectEvalError(
                    f"[fusion]: unknown key {key!r} (known: {', '.join(sorted(known))})"
                )
            if key == "heuristics":
                if not isinstance(value, Mapping):
                    raise KinectEvalError("[fusion.heuristics] must be a table")
                h = _default_heuristics()
                for model, names in value.items():
                    if model not in h:
                        raise KinectEvalError(
                            f"[fusion.heuristics]: unknown key {model!r} "
                            f"(known: {', '.join(sorted(h))})"
                        )
                    if isinstance(names, str) or not isinstance(names, Sequence):
                        raise KinectEvalError(f"[fusion.heuristics] {model} must be a list")
                    h[model] = check_heuristic_names(names, f"[fusion.heuristics] {model}")
                kw[key] = h
            elif key == "state_blind_joints":
                if isinstance(value, str) or not isinstance(value, Sequence):
                    raise KinectEvalError("[fusion] state_blind_joints must be a list of joints")
                unknown = sorted(set(value) - set(CANONICAL_JOINTS))
                if unknown:
                    raise KinectEvalError(
                        f"[fusion] state_blind_joints: unknown joint(s) {', '.join(unknown)}")
                kw[key] = tuple(str(j) for j in value)
            elif key == "joint_sigma_scale":
                if not isinstance(value, Mapping):
                    raise KinectEvalError("[fusion.joint_sigma_scale] must be a table")
                unknown = sorted(set(value) - set(CANONICAL_JOINTS))
                if unknown:
                    raise KinectEvalError(
                        f"[fusion.joint_sigma_scale]: unknown joint(s) {', '.join(unknown)}")
                kw[key] = {str(j): v for j, v in value.items()}
            elif key == "ar_per_sensor":
                if not isinstance(value, bool):
                    raise KinectEvalError(f"[fusion] {key} must be true or false, got {value!r}")
                kw[key] = value
            elif key == "length_noise_scale":
                if not isinstance(value, Mapping):
                    raise KinectEvalError("[fusion.length_noise_scale] must be a table")
                kw[key] = {str(j): v for j, v in value.items()}
            elif key in ("length_measurements", "side_lengths"):
                what = "segment" if key == "length_measurements" else "model length"
                if isinstance(value, str) or not isinstance(value, Sequence) or not all(
                        isinstance(v, str) for v in value):
                    raise KinectEvalError(
                        f"[fusion] {key} must be a list of {what} names, got {value!r}")
                kw[key] = tuple(value)
            elif key in ("length_init", "noise"):
                if not isinstance(value, str):
                    raise KinectEvalError(f"[fusion] {key} must be a string, got {value!r}")
                kw[key] = value
            elif key == "placements_deg":
                try:
                    kw[key] = tuple(float(v) for v in value)
                except (TypeError, ValueError):
                    raise KinectEvalError("[fusion] placements_deg must be a list of numbers") \
                        from None
            else:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise KinectEvalError(f"[fusion] {key} must be a number, got {value!r}")
                kw[key] = float(value)
        return cls(**kw)


@dataclass(frozen=True)
class Variant:
    """A fusion variant: heuristics on/off (paper's H / !H) plus our options."""

    heuristics: bool
    gate: bool = False
    rts: bool = False
    cv: bool = False
    #: left/right swap detection and correction (:mod:`kinect_eval.fusion.swaps`)
    swap: bool = False
    #: R scaled by a residual-based estimate (:mod:`kinect_eval.fusion.adaptive_r`)
    ar: bool = False

    @property
    def name(self) -> str:
        parts = ["H" if self.heuristics else "noH"]
        parts += [t for t, on in zip(VARIANT_OPTIONS, (self.swap, self.ar, self.gate, self.rts,
                                                       self.cv), strict=True) if on]
        return "_".join(parts)


#: the options of a variant name, in their canonical order
VARIANT_OPTIONS: tuple[str, ...] = ("swap", "ar", "gate", "rts", "cv")


def parse_variant(name: str | Variant) -> Variant:
    """``"H"``, ``"noH"`` (also ``"!H"``) followed by any of ``_swap``, ``_ar``, ``_gate``,
    ``_rts``, ``_cv``."""
    if isinstance(name, Variant):
        return name
    tokens = str(name).strip().split("_")
    base = tokens[0]
    if base in ("H",):
        heur = True
    elif base in ("noH", "!H"):
        heur = False
    else:
        raise KinectEvalError(
            f"unknown fusion variant {name!r}: expected H or noH, optionally followed by "
            "_swap, _ar, _gate, _rts, _cv (for example noH_swap_gate_rts)"
        )
    opts = tokens[1:]
    if len(set(opts)) != len(opts) or not set(opts) <= set(VARIANT_OPTIONS):
        raise KinectEvalError(
            f"unknown fusion variant {name!r}: options are {', '.join(VARIANT_OPTIONS)}, "
            "each at most once"
        )
    return Variant(heur, gate="gate" in opts, rts="rts" in opts, cv="cv" in opts,
                   swap="swap" in opts, ar="ar" in opts)


# --------------------------------------------------------------------------------------------
# sensor streams


@dataclass(frozen=True, eq=False)
class SensorStream:
    """One camera's skeleton, ready to fuse.

    Attributes
    ----------
    sensor_id, sensor_model : the session's sensor id, ``"kinect2"`` / ``"azure_kinect"``.
    names : the joints (``FUSED_JOINTS``).
    time_s : ``(N,)`` on the mocap clock.
    positions_m : ``(N, J, 3)`` in the common frame; NaN where missing.
    level : ``(N, J)`` int8: 2 tracked, 1 inferred / low confidence, 0 absent.
    depth_m : ``(N,)`` spine-base depth along the camera's viewing axis (camera frame).
    theta_y_rad : ``(N,)`` body rotation from the camera (camera frame), in [0, pi].
    tracked_share : ``(N,)`` tracked joints over all the joints of the sensor's layout.
    """

    sensor_id: str
    sensor_model: str
    names: tuple[str, ...]
    time_s: np.ndarray
    positions_m: np.ndarray
    level: np.ndarray
    depth_m: np.ndarray
    theta_y_rad: np.ndarray
    tracked_share: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.time_s.shape[0])


def make_stream(
    recording: SkeletonRecording,
    *,
    sensor_id: str,
    rotation: np.ndarray | None = None,
    translation_m: np.ndarray | None = None,
    time_offset_s: float = 0.0,
    names: Sequence[str] = FUSED_JOINTS,
) -> SensorStream:
    """A :class:`SensorStream` from a camera recording.

    Positions go to the common frame, ``p = R p_cam + t``; times to the mocap clock,
    ``t - time_offset_s``. The heuristic inputs (spine-base depth, body yaw, tracked share)
    are computed in the camera's own frame, before the transform.
    """
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
    t = np.zeros(3) if translation_m is None else np.asarray(translation_m, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) \
            or np.linalg.det(R) < 0:
        raise FusionError(f"sensor {sensor_id}: rotation is not a 3x3 rotation matrix")
    if t.shape != (3,) or not np.isfinite(t).all():
        raise FusionError(f"sensor {sensor_id}: translation_m must be 3 finite numbers")
    if not math.isfinite(time_offset_s):
        raise FusionError(f"sensor {sensor_id}: time offset is not finite")
    time_s = np.asarray(recording.time_s, dtype=float) - float(time_offset_s)
    if time_s.ndim != 1 or time_s.size == 0:
        raise FusionError(f"sensor {sensor_id}: recording has no frames")
    if not (np.isfinite(time_s).all() and np.all(np.diff(time_s) > 0)):
        raise FusionError(f"sensor {sensor_id}: time stamps are not strictly increasing")
    names = tuple(names)
    cam = recording.canonical(names)  # (N, J, 3) camera frame
    tracked = recording.canonical_tracked(names)
    finite = np.isfinite(cam).all(axis=2)
    if recording.has_state:
        state = recording.canonical_state(names)
        inferred = finite & ~tracked & (state >= 1)
    else:
        inferred = np.zeros_like(tracked)
    level = np.where(tracked, TRACKED, np.where(inferred, INFERRED, ABSENT)).astype(np.int8)
    layout = recording.layout
    depth = _spine_base_depth(cam, names, layout.forward_vector())
    theta = _body_yaw(cam, names, layout.up_vector())
    share = w_skeleton(recording.tracked().sum(axis=1), layout.n_joints)  # eq. 12
    common = cam @ R.T + t
    return SensorStream(
        sensor_id=str(sensor_id), sensor_model=recording.sensor_model, names=names,
        time_s=time_s, positions_m=common, level=level, depth_m=depth, theta_y_rad=theta,
        tracked_share=np.asarray(share, dtype=float),
    )


# --------------------------------------------------------------------------------------------
# result


@dataclass(frozen=True, eq=False)
class FusionResult:
    """Output of :func:`fuse` for one trial.

    Attributes
    ----------
    variant : canonical variant name (``"H"``, ``"noH_gate_rts"``, ...).
    names : the 18 joint names of ``positions_m``.
    time_s : ``(N,)`` output times (mocap clock).
    positions_m : ``(N, 18, 3)`` fused joint centres, common frame.
    lengths_m : model length name -> ``(N,)`` estimated length over time.
    segment_lengths : the paper's segments (Table 3) measured on ``positions_m``.
    x : ``(N, 46)`` state (root in the working frame, angles rad, lengths m).
    state_names : names of the columns of ``x``.
    nis : ``(N,)`` normalised innovation squared of the fused update divided by its number
        of measurement rows (about 1 for a consistent filter); NaN where no update.
    weights : ``(N, S)`` heuristic weight of each sensor (1 without heuristics; 0 absent).
    gated : ``(N, S, 18)`` joints left out by the innovation gate.
    n_gated : total of ``gated``.
    n_rows : ``(N,)`` measurement rows used per frame.
    sensor_ids : the S sensor ids, in the order of ``weights``.
    frame_rotation, frame_origin_m : the working frame (columns = its axes in the common frame).
    P_final : the filter's last covariance (active states, plus velocities for ``_cv``).
    sensor_nis, sensor_rows : ``(N, S)`` NIS of each sensor's own innovation against the
        prediction (NaN when it gave no row) and its rows; :meth:`nis_summary` sums them.
    """

    variant: str
    names: tuple[str, ...]
    time_s: np.ndarray
    positions_m: np.ndarray
    lengths_m: dict[str, np.ndarray]
    segment_lengths: dict[str, np.ndarray]
    x: np.ndarray
    state_names: tuple[str, ...]
    nis: np.ndarray
    weights: np.ndarray
    gated: np.ndarray
    n_gated: int
    n_rows: np.ndarray
    sensor_ids: tuple[str, ...]
    frame_rotation: np.ndarray
    frame_origin_m: np.ndarray
    P_final: np.ndarray
    notes: tuple[str, ...] = ()
    sensor_nis: np.ndarray | None = None
    sensor_rows: np.ndarray | None = None
    #: ``_swap``: per sensor id, ``{"episodes": n, "frames": n}`` (empty without ``_swap``)
    swaps: dict[str, dict[str, int]] = field(default_factory=dict)
    #: ``_swap``: ``(N, S, 2)`` bool, leg / arm chain exchanged per frame and sensor (None
    #: without ``_swap``)
    swapped: np.ndarray | None = None
    #: ``_ar``: ``(S, 18)`` the final scale of R per sensor and joint (mean over the axes)
    r_scale: np.ndarray | None = None

    def nis_summary(self, coverage: float = 0.95) -> dict[str, dict[str, float | int]]:
        """Consistency of the filter on this trial: per sensor (and ``"fused"``, the fused
        update), the mean NIS per measurement row over the trial, ``sum NIS / sum rows``, and
        its ``coverage`` chi-square interval ``chi2.ppf((1 -+ c) / 2, rows) / rows`` (where the
        mean lies when R and Q describe the data: innovations are white, so the trial's NIS
        sum is chi-square with the trial's rows). Per sensor: ``nu_s^T (H P H^T + R_s)^-1
        nu_s`` of its own innovation against the prediction. A mean below the interval means
        R or P too large for the data (e.g. the heuristics of "H" divide R by weights < 1),
        above it too small."""
        out: dict[str, dict[str, float | int]] = {}
        lo_q, hi_q = (1.0 - coverage) / 2.0, (1.0 + coverage) / 2.0
        series: list[tuple[str, np.ndarray, np.ndarray]] = [
            ("fused", np.where(self.n_rows > 0, self.nis * self.n_rows, 0.0), self.n_rows)]
        if self.sensor_nis is not None and self.sensor_rows is not None:
            for i, sid in enumerate(self.sensor_ids):
                series.append((sid, np.nan_to_num(self.sensor_nis[:, i]),
                               self.sensor_rows[:, i]))
        for key, total, rows in series:
            n = int(np.sum(rows))
            if n == 0:
                continue
            out[key] = {
                "mean_nis_per_row": float(np.sum(total) / n), "rows": n,
                "frames": int(np.count_nonzero(rows)),
                "interval_low": float(chi2.ppf(lo_q, n) / n),
                "interval_high": float(chi2.ppf(hi_q, n) / n),
            }
        return out

    def joint_centres(self, frame: str = "common") -> JointCentres:
        """The fused skeleton as :class:`~kinect_eval.recordings.JointCentres`."""
        return JointCentres(names=self.names, time_s=self.time_s, positions_m=self.positions_m,
                            frame=frame, source=f"fusion {self.variant}", notes=self.notes)


# --------------------------------------------------------------------------------------------
# initialisation helpers


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(v / n)


def _working_frame(pos: np.ndarray, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (columns: anterior, superior, right) and origin of the body over a window."""
    ix = {n: i for i, n in enumerate(names)}
    need = ("spine_base", "neck", "hip_l", "hip_r")
    if any(n not in ix for n in need):
        raise FusionError("cannot initialise: the skeleton lacks spine_base, neck or the hips")
    origin = np.nanmedian(pos[:, ix["spine_base"]], axis=0)
    up = np.nanmedian(_unit(pos[:, ix["neck"]] - pos[:, ix["spine_base"]]), axis=0)
    right = pos[:, ix["hip_r"]] - pos[:, ix["hip_l"]]
    if "shoulder_r" in ix and "shoulder_l" in ix:
        sh = pos[:, ix["shoulder_r"]] - pos[:, ix["shoulder_l"]]
        right = np.where(np.isfinite(sh), right + sh, right)
    right = np.nanmedian(_unit(right), axis=0)
    if not (np.isfinite(origin).all() and np.isfinite(up).all() and np.isfinite(right).all()):
        raise FusionError(
            "cannot initialise: spine base, neck and hips are never seen together in the "
            "first frames"
        )
    y = _unit(up)
    z = _unit(right - (right @ y) * y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1), origin


#: the model's two-point limb lengths and their joints (without the side suffix)
_LIMBS: dict[str, tuple[str, str]] = {
    "upper_arm": ("shoulder", "elbow"), "forearm": ("elbow", "wrist"),
    "thigh": ("hip", "knee"), "shank": ("knee", "ankle"), "foot": ("ankle", "foot")}


def _length_series(pos: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Per frame of ``pos`` ``(W, J, 3)``, the bone lengths :func:`initial_lengths` takes the
    median of (NaN where a joint is missing)."""
    ix = {n: i for i, n in enumerate(names)}

    def P(n: str) -> np.ndarray:
        return pos[:, ix[n]] if n in ix else np.full((pos.shape[0], 3), np.nan)

    def dist(a: str, b: str) -> np.ndarray:
        return np.asarray(np.linalg.norm(P(b) - P(a), axis=1))

    def both(a: str, b: str) -> np.ndarray:
        return np.asarray(np.nanmean(np.stack([dist(a + "_l", b + "_l"),
                                               dist(a + "_r", b + "_r")]), axis=0))

    def offset(base: str, up_from: str, up_to: str,
               side_joint: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Lateral and vertical parts of base -> side joint, left then right."""
        u = _unit(P(up_to) - P(up_from))
        lat, drop = [], []
        for s in ("_l", "_r"):
            d = P(side_joint + s) - P(base)
            v = np.sum(d * u, axis=1)
            drop.append(-v)
            lat.append(np.linalg.norm(d - v[:, None] * u, axis=1))
        return lat, drop

    with np.errstate(invalid="ignore"), _quiet():
        sh_w, sh_d = offset("neck", "spine_mid", "neck", "shoulder")
        pv_w, pv_d = offset("spine_base", "spine_base", "spine_mid", "hip")
        out = {
            "lower_trunk": dist("spine_base", "spine_mid"),
            "upper_trunk": dist("spine_mid", "neck"),
            "head": dist("neck", "head"),
            "shoulder_half_width": np.nanmean(np.stack(sh_w), axis=0),
            "shoulder_drop": np.nanmean(np.stack(sh_d), axis=0),
            "pelvis_half_width": np.nanmean(np.stack(pv_w), axis=0),
            "hip_drop": np.nanmean(np.stack(pv_d), axis=0),
        }
        for k, (a, b) in _LIMBS.items():
            out[k] = both(a, b)
            # and per side, for a model with [fusion] side_lengths
            for s in ("_l", "_r"):
                out[k + s] = dist(a + s, b + s)
        # (index 0 = left, 1 = right)
        for i, s in enumerate(("_l", "_r")):
            out["shoulder_half_width" + s], out["shoulder_drop" + s] = sh_w[i], sh_d[i]
            out["pelvis_half_width" + s], out["hip_drop" + s] = pv_w[i], pv_d[i]
        return out


class SegmentLengthRows:
    """The filter's measurement function with segment lengths appended (``[fusion]
    length_measurements``).

    ``evaluate(x)`` returns the ``3 J`` rows of the joint centres (``kin``), then, per segment
    ``(a, b)`` (indices of its proximal and distal joint centre), one block of 3 rows
    ``[|p_b - p_a|, 0, 0]`` with the Jacobian row ``u^T (H_b - H_a)``,
    ``u = (p_b - p_a) / |p_b - p_a|``. The two zero rows keep the filter's three rows per
    point (the gate and the hooks work on blocks of 3); their information is 0, so they do
    not count. ``positions(x)`` are the joint centres of ``kin``.

    Why: fitting a rigid model to points whose direction scatters (the simulated cameras'
    shoulders seen from the side, relative to a noisy trunk) gives the length of the *mean
    vector*, which is shorter than the mean length; the camera's own per-frame distance does
    not depend on that direction (docs/fusion.md, "Segment lengths").
    """

    def __init__(self, kin: Kinematics, pairs: Sequence[tuple[int, int]], n_points: int
                 ) -> None:
        self._kin = kin
        J, K = int(n_points), len(pairs)
        self._J, self._K = J, K
        # the first rows of each segment's two points
        self._first_a = np.array([3 * int(a) for a, _ in pairs], dtype=np.int64)
        self._first_b = np.array([3 * int(b) for _, b in pairs], dtype=np.int64)
        self._h = np.zeros(3 * (J + K))
        self._H: np.ndarray | None = None

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``h(x)`` ``(3 (J + K),)`` and ``H`` ``(3 (J + K), n)`` (work buffers)."""
        h, H = self._kin.evaluate(x)
        m = 3 * self._J
        if self._H is None or self._H.shape[1] != H.shape[1]:
            self._H = np.zeros((m + 3 * self._K, H.shape[1]))
        kernels.length_rows(h, H, self._first_a, self._first_b, self._h, self._H)
        return self._h, self._H

    def positions(self, x: np.ndarray) -> np.ndarray:
        """``(J, 3)`` joint centres of state ``x``."""
        return self._kin.positions(x)

    def positions_batch(self, xs: np.ndarray) -> np.ndarray:
        """``(N, J, 3)`` joint centres of the states ``xs`` ``(N, n)``."""
        return self._kin.positions_batch(xs)


def length_measurements(
    z_s: np.ndarray, info_s: np.ndarray, names: Sequence[str], segments: Sequence[str],
    variance_scale: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Each sensor's per-frame segment lengths as measurement blocks (:class:`SegmentLengthRows`).

    ``z_s``, ``info_s`` ``(S, N, 3 J)`` are the joint centres ``names`` and their information
    (1/R, isotropic per joint); ``segments`` are :data:`kinect_eval.joints.SEGMENTS` names.
    Returns ``(S, N, 3 K)`` measurements ``[|z_b - z_a|, 0, 0]`` per segment (lengths by
    :func:`kinect_eval.segments.segment_lengths`) and their information:
    ``1 / (variance_scale * (R_a + R_b))`` where both joints are present, else 0 (so the
    heuristics and the tracking levels that scale a joint's R scale its segments' rows too).
    """
    S, N, m = z_s.shape
    J = m // 3
    pairs = _segment_pairs(names, segments)
    a = np.array([i for i, _ in pairs], dtype=np.intp)
    b = np.array([j for _, j in pairs], dtype=np.intp)
    p = z_s.reshape(S, N, J, 3)
    w = info_s.reshape(S, N, J, 3)[..., 0]
    ok = (w[..., a] > 0) & (w[..., b] > 0)  # (S, N, K)
    which = {seg: SEGMENTS[seg] for seg in segments}
    L = np.stack([np.stack(list(segment_lengths(p[s], names, which).values()), axis=1)
                  for s in range(S)])  # (S, N, K)
    with np.errstate(divide="ignore"):
        r = 1.0 / np.where(ok, w[..., a], 1.0) + 1.0 / np.where(ok, w[..., b], 1.0)
    z = np.zeros((S, N, 3 * a.size))
    info = np.zeros_like(z)
    z[..., 0::3] = np.where(ok, L, 0.0)
    info[..., 0::3] = np.where(ok, 1.0 / (variance_scale * r), 0.0)
    return z, info


def _segment_pairs(names: Sequence[str], segments: Sequence[str]) -> list[tuple[int, int]]:
    ix = {n: i for i, n in enumerate(names)}
    out = []
    for seg in segments:
        a, b = SEGMENTS[seg]
        if a not in ix or b not in ix:
            raise FusionError(
                f"[fusion] length_measurements: segment {seg} needs the joint centres {a} and "
                f"{b}, and the human model has no {a if a not in ix else b} (list only the "
                "model's segments, or set length_measurements = [])")
        out.append((ix[a], ix[b]))
    return out


def swap_companions(segments: Sequence[str], n_points: int) -> list[tuple[int, int, int]]:
    """``(chain, left block, right block)`` for the length rows a left/right swap of that
    limb chain (:data:`kinect_eval.fusion.swaps.LIMB_CHAINS`) exchanges too: a segment pair
    ``x_l`` / ``x_r`` whose proximal or distal joint is in the chain (blocks are numbered after
    the ``n_points`` joint centres)."""
    out = []
    for k, seg in enumerate(segments):
        if not seg.endswith("_l") or seg[:-2] + "_r" not in segments:
            continue
        kr = list(segments).index(seg[:-2] + "_r")
        stems = {j[:-2] for j in SEGMENTS[seg] if j.endswith(("_l", "_r"))}
        for c, chain in enumerate(LIMB_CHAINS):
            if stems & set(chain):
                out.append((c, n_points + k, n_points + kr))
    return out


def initial_lengths(pos: np.ndarray | Sequence[np.ndarray], names: Sequence[str],
                    model: HumanModel) -> np.ndarray:
    """``(n_lengths,)`` median bone lengths over frames ``pos`` ``(W, J, 3)``.

    The shipped model's lengths are measured as their segments say (a lateral and a vertical
    part for the shoulder and hip offsets, both sides averaged; a per-side length of
    ``[fusion] side_lengths``, ``<name>_r`` / ``<name>_l``, from its side only); a length
    this function does not know, or one never seen, takes the model default. Clamped into
    the model's limits.
    ``pos`` may be a sequence of such arrays (one per camera, NaN where a camera has no
    measurement): the median is then over every camera's own bone lengths, pooled.
    """
    blocks = [pos] if isinstance(pos, np.ndarray) else list(pos)
    per = [_length_series(np.asarray(b, dtype=float), names) for b in blocks]
    sl = model.length_slice
    out = model.default_x[sl].copy()
    with np.errstate(invalid="ignore"), _quiet():
        for i, name in enumerate(model.length_names):
            if name not in per[0]:
                continue
            series = np.concatenate([p[name] for p in per])
            if np.isfinite(series).any():
                out[i] = float(np.nanmedian(series))
    return np.clip(out, model.lower[sl], model.upper[sl])


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence numpy's 'all-NaN slice' / 'mean of empty slice' warnings in a block."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


# --------------------------------------------------------------------------------------------
# fusion


def _sensor_information(
    streams: Sequence[SensorStream], names: Sequence[str], t: np.ndarray,
    variant: Variant, cfg: FusionConfig, noise: NoiseEstimate | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sensor, on the output timeline: positions ``(S, N, 54)``, information
    ``1/R`` ``(S, N, 54)`` (0 = no measurement) and weights ``(S, N)``. R is the session's
    estimate per sensor, joint and level when ``noise`` is given, else the protocol's
    constants; either times ``joint_sigma_scale`` (a multiplier of the SD per joint)."""
    S, N, J = len(streams), t.size, len(names)
    z = np.zeros((S, N, 3 * J))
    info = np.zeros((S, N, 3 * J))
    weights = np.zeros((S, N))
    var = {TRACKED: cfg.sigma_tracked_m ** 2, INFERRED: cfg.sigma_inferred_m ** 2}
    for s, st in enumerate(streams):
        # nearest frame of the stream at every output time; delta_max is applied by the
        # weights (sensor_weights), so no tolerance here
        idx, dt = match_frames(t, st.time_s, math.inf)
        cols = [st.names.index(n) if n in st.names else -1 for n in names]
        pos = np.full((N, J, 3), np.nan)
        lev = np.zeros((N, J), dtype=np.int8)
        for j, c in enumerate(cols):
            if c >= 0:
                pos[:, j] = st.positions_m[idx, c]
                lev[:, j] = st.level[idx, c]
                if names[j] in cfg.state_blind_joints:
                    lev[:, j] = np.where(lev[:, j] > 0, TRACKED, lev[:, j])
        which: tuple[str, ...] = ()
        if variant.heuristics:
            if st.sensor_model not in cfg.heuristics:
                raise FusionError(
                    f"sensor {st.sensor_id}: no heuristic set for model {st.sensor_model!r}"
                )
            which = cfg.heuristics[st.sensor_model]
        w = sensor_weights(
            which, depth_m=st.depth_m[idx], theta_y_rad=st.theta_y_rad[idx],
            tracked_share=st.tracked_share[idx], dt_s=dt, delta_max_s=cfg.delta_max_s,
            w_theta_min=cfg.w_theta_min,
        )
        finite = np.isfinite(pos).all(axis=2)
        inv = np.zeros((N, J))
        if noise is not None:
            own = noise.variance_of(st.sensor_id)
            jx = [noise.names.index(n) if n in noise.names else -1 for n in names]
            for level in (TRACKED, INFERRED):
                vj = np.array([own[k, level] if k >= 0 else np.nan for k in jx])
                with np.errstate(divide="ignore", invalid="ignore"):
                    iv = np.where(np.isfinite(vj) & (vj > 0), 1.0 / vj, 0.0)
                sel = (lev == level) & finite
                inv[sel] = np.broadcast_to(iv, (N, J))[sel]
        else:
            for level, v in var.items():
                inv[(lev == level) & finite] = 1.0 / v
        inv *= w[:, None]
        if cfg.joint_sigma_scale:
            scale = np.array([cfg.joint_sigma_scale.get(nm, 1.0) for nm in names])
            inv /= scale[None, :] ** 2
        info[s] = np.repeat(inv, 3, axis=1)
        z[s] = np.where(np.isfinite(pos), pos, 0.0).reshape(N, 3 * J)
        weights[s] = np.where(inv.any(axis=1), w, 0.0)
    return z, info, weights


@dataclass(frozen=True, eq=False)
class FilterSetup:
    """Everything :func:`fuse` hands to the filter loop
    (:func:`kinect_eval.fusion.ekf.batch_filter`),
    built by :func:`initialise`. Arrays are in the working frame.

    Attributes
    ----------
    variant : the parsed variant.
    names : the J joint centres (``model.point_names``), in the order of ``h(x)``.
    time_s : ``(N,)`` output timeline.
    z_s, info_s : ``(S, N, 3J)`` per-sensor measurements (working frame, 0 where absent) and
        information 1/R (0 = no measurement), heuristics and per-joint scales applied.
    z_fused, info_fused : ``(N, 3J)`` their combination (eq. 7, 9; NaN where no row).
    weights : ``(S, N)`` heuristic weight of each sensor (0 when it has no row).
    frame_rotation, frame_origin_m : the working frame (columns: its axes in the common frame).
    k0 : first frame with a measurement.
    x_fixed : ``(n_model,)`` initial full model state (frozen states keep these values).
    active : ``(n_model,)`` bool, the model states the filter estimates (the observable ones).
    kin : the measurement function ``h`` of the active states.
    x0, P0 : initial filter state ``(n,)`` and covariance (active states, then velocities for
        ``_cv``).
    Q, F, schedule : the process model, as :func:`kinect_eval.fusion.ekf.batch_filter` takes it.
    lower, upper : bounds of the active states.
    gate_threshold : chi-square(3) threshold of the gate, or None without ``_gate``.
    length_segments : the segments whose length rows (one block of 3 each) follow the ``3J``
        joint rows of ``z_s``, ``info_s``, ``z_fused``, ``info_fused`` and ``kin``.
    """

    variant: Variant
    names: tuple[str, ...]
    time_s: np.ndarray
    z_s: np.ndarray
    info_s: np.ndarray
    z_fused: np.ndarray
    info_fused: np.ndarray
    weights: np.ndarray
    frame_rotation: np.ndarray
    frame_origin_m: np.ndarray
    k0: int
    x_fixed: np.ndarray
    active: np.ndarray
    kin: Kinematics | SegmentLengthRows
    x0: np.ndarray
    P0: np.ndarray
    Q: np.ndarray
    F: np.ndarray | None
    schedule: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    gate_threshold: float | None
    #: ``[fusion] length_measurements``: the segments whose rows follow the joint centres'
    #: in ``z_s`` / ``info_s`` / ``kin`` (:class:`SegmentLengthRows`)
    length_segments: tuple[str, ...] = ()

    @property
    def n_active(self) -> int:
        return int(self.active.sum())


def _check_inputs(
    streams: Sequence[SensorStream], time_s: np.ndarray | None
) -> tuple[list[SensorStream], np.ndarray]:
    streams = list(streams)
    if not streams:
        raise FusionError("nothing to fuse: no sensor stream")
    ids = [s.sensor_id for s in streams]
    if len(set(ids)) != len(ids):
        raise FusionError(f"sensor ids are not unique: {ids}")
    t = np.asarray(streams[0].time_s if time_s is None else time_s, dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.isfinite(t).all() or np.any(np.diff(t) <= 0):
        raise FusionError("output time line must be finite and strictly increasing")
    return streams, t


def check_length_settings(cfg: FusionConfig) -> None:
    """Raise :class:`KinectEvalError` if the ``[fusion]`` length settings (``side_lengths``,
    ``length_noise_scale``) do not fit the shipped human model (validation runs this before
    any work)."""
    try:
        model = load_model(side_lengths=cfg.side_lengths)
    except ModelError as exc:  # a side_lengths name the model's table has no sides for
        raise KinectEvalError(f"[fusion] {exc}") from None
    length_noise_scales(cfg, model)


def length_noise_scales(cfg: FusionConfig, model: HumanModel) -> dict[str, float]:
    """``[fusion.length_noise_scale]`` per length of ``model``, after checking that the model
    has the per-side lengths ``cfg.side_lengths`` asks for (a pair's name applies to both of
    its sides; a side's own entry wins)."""
    names = set(model.length_names)
    missing = [n for n in cfg.side_lengths if not {n + "_r", n + "_l"} <= names]
    if missing:
        raise KinectEvalError(
            f"[fusion] side_lengths: the model has no per-side lengths for "
            f"{', '.join(missing)} (its lengths: {', '.join(model.length_names)}); load it "
            f"with load_model(side_lengths=config.side_lengths)")
    pairs = set(cfg.side_lengths)  # every one is split (checked above)
    scale = cfg.length_noise_scale
    unknown = sorted(set(scale) - names - pairs)
    if unknown:
        known = ", ".join([*model.length_names, *sorted(pairs)])
        raise KinectEvalError(f"[fusion.length_noise_scale]: unknown length(s) "
                              f"{', '.join(unknown)} (known: {known})")
    out: dict[str, float] = {}
    for n in model.length_names:
        v = scale.get(n, scale.get(n[:-2]) if n[:-2] in pairs else None)
        if v is not None:
            out[n] = float(v)
    return out


def _to_working_frame(
    z_s: np.ndarray, z_all: np.ndarray, win: np.ndarray, names: Sequence[str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The working frame: the body's own orientation over the frames ``win`` ``(N,)`` bool
    (R is isotropic per joint, so rotating all measurements by a constant rotation leaves
    the filter exact). Returns ``z_s`` ``(S, N, 3J)`` and ``z_all`` ``(N, 3J)`` in it, the
    window's fused points ``(W, J, 3)`` in it, and its rotation and origin."""
    S, N, m = z_s.shape
    J = len(names)
    win_pos = z_all[win].reshape(-1, J, 3)
    Rw, ow = _working_frame(win_pos, names)
    z_s = ((z_s.reshape(S, N, J, 3) - ow) @ Rw).reshape(S, N, m)
    z_all = ((z_all.reshape(N, J, 3) - ow) @ Rw).reshape(N, m)
    win_pos = (win_pos - ow) @ Rw
    return z_s, z_all, win_pos, Rw, ow


def _initial_state(
    model: HumanModel, cfg: FusionConfig, t: np.ndarray, k0: int, z_s: np.ndarray,
    info_s: np.ndarray, z_all: np.ndarray, info_all: np.ndarray, win_pos: np.ndarray,
) -> np.ndarray:
    """``(n_model,)`` initial state (working frame): lengths from medians (of each camera's
    own bone lengths, or of the fused window ``win_pos``, by ``cfg.length_init``), angles
    by inverse kinematics on the first frame with data, ``k0``."""
    names = model.point_names
    S, J = z_s.shape[0], len(names)
    x0 = model.default_x.copy()
    if cfg.length_init == "cameras":
        lw = cfg.init_window_s if cfg.length_init_window_s is None else cfg.length_init_window_s
        lwin = (t >= t[k0]) & (t <= t[k0] + lw)
        cams = []
        for s in range(S):
            zs = z_s[s, lwin].reshape(-1, J, 3).copy()
            zs[info_s[s, lwin].reshape(-1, J, 3)[..., 0] <= 0] = np.nan
            cams.append(zs)
        x0[model.length_slice] = initial_lengths(cams, names, model)
    else:
        x0[model.length_slice] = initial_lengths(win_pos, names, model)
    full = Kinematics(model)
    free = model.observable.copy()
    free[model.length_slice] = False
    x0, _ = inverse_kinematics(full, z_all[k0].reshape(J, 3), x0,
                               weights=info_all[k0, ::3], free=free)
    return x0


def _noise_models(
    model: HumanModel, cfg: FusionConfig, var: Variant, t: np.ndarray,
    noise_scale: Mapping[str, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, int]:
    """The noise models on the active (observable) states: the prior variances ``(n,)``
    (velocities appended for ``_cv``), Q, F and the schedule as
    :func:`kinect_eval.fusion.ekf.batch_filter` takes them, and the number of velocity
    states (0 without ``_cv``). ``noise_scale``: :func:`length_noise_scales`."""
    act = model.observable
    na = int(act.sum())
    N = t.size
    root = np.zeros(model.n_state, bool)
    root[: model.n_root] = True
    ang = np.zeros(model.n_state, bool)
    ang[model.angle_slice] = True
    q_rate = np.where(root, cfg.q_root_m_per_sqrt_s ** 2,
                      np.where(ang, cfg.q_angle_rad_per_sqrt_s ** 2,
                               cfg.q_length_m_per_sqrt_s ** 2))[act]
    p0 = np.where(root, cfg.p0_root_m ** 2,
                  np.where(ang, cfg.p0_angle_rad ** 2, cfg.p0_length_m ** 2))[act]
    if noise_scale:
        f_len = np.ones(model.n_state)
        for i, name in enumerate(model.length_names):
            f_len[model.length_slice.start + i] = noise_scale.get(name, 1.0)
        q_rate = q_rate * (f_len[act] ** 2)
        p0 = p0 * (f_len[act] ** 2)
    moving = (root | ang)[act]  # states that get a velocity in the CV model
    nv = int(moving.sum()) if var.cv else 0
    dts = np.diff(t, prepend=t[0])
    F: np.ndarray | None = None
    if var.cv:
        a_rate = np.where(root, cfg.cv_q_root_m_per_s_per_sqrt_s ** 2,
                          cfg.cv_q_angle_rad_per_s_per_sqrt_s ** 2)[act][moving]
        p0_v = np.where(root, cfg.p0_root_velocity_m_per_s ** 2,
                        cfg.p0_velocity_rad_per_s ** 2)[act][moving]
        p0 = np.concatenate([p0, p0_v])
        F, Q, schedule = _cv_model(dts, na, moving, q_rate, a_rate,
                                   cfg.cv_velocity_time_constant_s)
    else:
        Q = q_rate[None, :] * dts[:, None]
        schedule = np.arange(N)
    return p0, Q, F, schedule, nv


def _with_length_rows(
    cfg: FusionConfig, kin: Kinematics, names: Sequence[str], z_s: np.ndarray,
    info_s: np.ndarray, z_all: np.ndarray, info_all: np.ndarray,
) -> tuple[Kinematics | SegmentLengthRows, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The measurement function and ``z_s``, ``info_s``, ``z_all``, ``info_all`` with the
    ``[fusion] length_measurements`` rows appended (:class:`SegmentLengthRows`); unchanged
    without them."""
    if not cfg.length_measurements:
        return kin, z_s, info_s, z_all, info_all
    pairs = _segment_pairs(names, cfg.length_measurements)
    z_l, info_l = length_measurements(z_s, info_s, names, cfg.length_measurements,
                                      cfg.length_measurement_variance_scale)
    zf_l, if_l = ekf.combine(z_l, info_l)
    z_s = np.concatenate([z_s, z_l], axis=2)
    info_s = np.concatenate([info_s, info_l], axis=2)
    z_all = np.concatenate([z_all, zf_l], axis=1)
    info_all = np.concatenate([info_all, if_l], axis=1)
    return SegmentLengthRows(kin, pairs, len(names)), z_s, info_s, z_all, info_all


def initialise(
    streams: Sequence[SensorStream],
    model: HumanModel,
    variant: str | Variant = "H",
    config: FusionConfig | None = None,
    time_s: np.ndarray | None = None,
    noise: NoiseEstimate | None = None,
) -> FilterSetup:
    """Stage 1 of :func:`fuse`: per-sensor measurements and information on the output
    timeline, the working frame, the initial state and the noise models (same parameters as
    :func:`fuse`; ``noise`` already resolved: None = the protocol's constants)."""
    cfg = config or FusionConfig()
    var = parse_variant(variant)
    noise_scale = length_noise_scales(cfg, model)
    streams, t = _check_inputs(streams, time_s)
    names = model.point_names

    z_s, info_s, weights = _sensor_information(streams, names, t, var, cfg, noise)
    z_all, info_all = ekf.combine(z_s, info_s)
    has = info_all.any(axis=1)
    if not has.any():
        raise FusionError(
            "nothing to fuse: no sensor has a usable joint within delta_max_s of the output "
            "times (check time offsets and tracking states)"
        )
    # working frame: the body's own orientation over the first window
    k0 = int(np.argmax(has))
    win = (t >= t[k0]) & (t <= t[k0] + cfg.init_window_s) & has
    z_s, z_all, win_pos, Rw, ow = _to_working_frame(z_s, z_all, win, names)
    x0 = _initial_state(model, cfg, t, k0, z_s, info_s, z_all, info_all, win_pos)
    act = model.observable
    kin = Kinematics(model, act)
    p0, Q, F, schedule, nv = _noise_models(model, cfg, var, t, noise_scale)
    hx, z_s, info_s, z_all, info_all = _with_length_rows(cfg, kin, names, z_s, info_s,
                                                         z_all, info_all)
    return FilterSetup(
        variant=var, names=tuple(names), time_s=t, z_s=z_s, info_s=info_s, z_fused=z_all,
        info_fused=info_all, weights=weights, frame_rotation=Rw, frame_origin_m=ow, k0=k0,
        x_fixed=x0.copy(), active=act, kin=hx, x0=np.concatenate([x0[act], np.zeros(nv)]),
        P0=np.diag(p0), Q=Q, F=F, schedule=schedule, lower=model.lower[act],
        upper=model.upper[act],
        gate_threshold=float(chi2.ppf(cfg.gate_probability, 3)) if var.gate else None,
        length_segments=tuple(cfg.length_measurements),
    )


def _cv_model(
    dts: np.ndarray, na: int, moving: np.ndarray, q_rate: np.ndarray, a_rate: np.ndarray,
    tau: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F and Q of the damped constant-velocity model (exact discretisation,
    :func:`kinect_eval.fusion.ekf.ou_velocity_discretisation`), one per distinct step (dt rounded to
    1 ns), and the schedule mapping each frame to its pair."""
    nv = int(moving.sum())
    n = na + nv
    keys = np.round(dts, 9)
    uniq, first, schedule = np.unique(keys, return_index=True, return_inverse=True)
    E = np.zeros((na, nv))
    E[np.flatnonzero(moving), np.arange(nv)] = 1.0
    mi = np.flatnonzero(moving)
    vi = na + np.arange(nv)
    Fs = np.zeros((uniq.size, n, n))
    Qs = np.zeros((uniq.size, n, n))
    for u, k in enumerate(first):
        dt = float(dts[k])
        f12, f22, q11, q12, q22 = ekf.ou_velocity_discretisation(
            dt, tau, q_rate[moving], a_rate)
        F = np.eye(n)
        F[:na, na:] = f12 * E
        F[na:, na:] *= f22
        Q = np.zeros((n, n))
        Q[np.arange(na), np.arange(na)] = q_rate * dt
        Q[mi, mi] = q11
        Q[mi, vi] = Q[vi, mi] = q12
        Q[vi, vi] = q22
        Fs[u], Qs[u] = F, Q
    return Fs, Qs, schedule.reshape(-1)


def fuse(
    streams: Sequence[SensorStream],
    model: HumanModel,
    variant: str | Variant = "H",
    config: FusionConfig | None = None,
    time_s: np.ndarray | None = None,
    *,
    hooks: Sequence[ekf.FilterHook] = (),
    noise: NoiseEstimate | None = None,
) -> FusionResult:
    """Fuse the skeleton streams of several cameras (already in one common frame).

    Three stages: :func:`initialise` (measurements, working frame, initial state, noise
    models), the filter loop :func:`kinect_eval.fusion.ekf.batch_filter` (pure, on arrays), and
    :func:`make_result` (smoother, positions, :class:`FusionResult`). All three run with one
    BLAS thread (``threadpoolctl``), whatever the environment asks for.

    Parameters
    ----------
    streams : one :class:`SensorStream` per camera (any number >= 1; distinct sensor ids).
    model : the human model (:func:`load_model`).
    variant : ``"H"``, ``"noH"`` or a combination such as ``"noH_gate_rts"``.
    config : :class:`FusionConfig` (default values when None).
    time_s : ``(N,)`` output timeline on the mocap clock; default the first stream's times.
    hooks : per-frame :class:`kinect_eval.fusion.ekf.FilterHook` objects (adaptive R, swap
        correction; see ``docs/fusion.md``). Their ``z`` / ``info`` are in the working frame.
    noise : the cameras' noise (:func:`session_noise`, e.g. pooled over a session's trials);
        with ``[fusion] noise = "session"`` and None, it is estimated from ``streams``.
    """
    return fuse_variants(streams, model, (variant,), config, time_s, hooks=hooks,
                         noise=noise)[0]


def session_noise(groups: Sequence[Sequence[SensorStream]], config: FusionConfig | None = None
                  ) -> NoiseEstimate | None:
    """The noise estimate of one sensor model's fused cameras from every trial's streams
    (:func:`kinect_eval.fusion.noise.estimate_noise`), or None with ``[fusion] noise =
    "protocol"``."""
    cfg = config or FusionConfig()
    if cfg.noise == "protocol":
        return None
    return estimate_noise(groups, sigma_tracked_m=cfg.sigma_tracked_m,
                          sigma_inferred_m=cfg.sigma_inferred_m, delta_max_s=cfg.delta_max_s,
                          level_override={j: TRACKED for j in cfg.state_blind_joints})


def _blind_rows(names: Sequence[str], cfg: FusionConfig, m: int) -> np.ndarray:
    """``(m,)`` bool: the measurement rows of the state-blind joints (adaptive R keeps them)."""
    rows = np.zeros(m, dtype=bool)
    for j, nm in enumerate(names):
        if nm in cfg.state_blind_joints:
            rows[3 * j: 3 * j + 3] = True
    return rows


def forward_key(variant: str | Variant) -> Variant:
    """The part of a variant its forward filter depends on: everything but ``_rts`` (the
    smoother is a backward pass over the forward filter's output)."""
    return dataclasses.replace(parse_variant(variant), rts=False)


def fuse_variants(
    streams: Sequence[SensorStream],
    model: HumanModel,
    variants: Sequence[str | Variant],
    config: FusionConfig | None = None,
    time_s: np.ndarray | None = None,
    *,
    hooks: Sequence[ekf.FilterHook] = (),
    noise: NoiseEstimate | None = None,
) -> list[FusionResult]:
    """:func:`fuse` for several variants that share one forward filter (the same
    :func:`forward_key`, e.g. ``noH_swap_gate`` and ``noH_swap_gate_rts``): the filter runs
    once, the ``_rts`` ones are smoothed from its output. Each result is the one :func:`fuse`
    gives for its variant (the same arithmetic). Raises :class:`KinectEvalError` when the
    variants do not share a forward filter."""
    cfg = config or FusionConfig()
    vs = [parse_variant(v) for v in variants]
    if not vs or any(forward_key(v) != forward_key(vs[0]) for v in vs):
        raise KinectEvalError("fuse_variants: the variants must differ only by _rts, got "
                              + ", ".join(v.name for v in vs))
    keep = any(v.rts for v in vs)
    # one BLAS thread: the filter's matrices (<= 91 states, 54 rows) gain nothing from more,
    # and extra threads fight with other processes for the cores
    with threadpool_limits(limits=1, user_api="blas"):
        if noise is None and cfg.noise == "session":
            noise = session_noise([_check_inputs(streams, time_s)[0]], cfg)
        if cfg.noise == "protocol":
            noise = None
        setup = initialise(streams, model, dataclasses.replace(vs[0], rts=keep), cfg, time_s,
                           noise=noise)
        S, N, m = setup.z_s.shape
        own: list[Any] = []
        swap_hook: SwapDetector | None = None
        ar_hook: AdaptiveR | None = None
        if setup.variant.swap:
            swap_hook = SwapDetector(
                setup.names, S, N, on_threshold=cfg.swap_on_threshold,
                off_threshold=cfg.swap_off_threshold,
                companions=swap_companions(setup.length_segments, len(setup.names)))
            own.append(swap_hook)
        if setup.variant.ar:
            dt = float(np.median(np.diff(setup.time_s))) if N > 1 else 1.0 / 30.0
            ar_hook = AdaptiveR(S, m, dt, time_constant_s=cfg.ar_time_constant_s,
                                prior_s=cfg.ar_prior_s, alpha_min=cfg.ar_alpha_min,
                                alpha_max=cfg.ar_alpha_max, pool_sensors=not cfg.ar_per_sensor,
                                fixed_rows=_blind_rows(setup.names, cfg, m))
            own.append(ar_hook)  # after the swap correction: it scales the corrected rows
        out = ekf.batch_filter(
            setup.x0, setup.P0, setup.z_s, setup.info_s, setup.kin, setup.Q, F=setup.F,
            schedule=setup.schedule, lower=setup.lower, upper=setup.upper,
            gate_threshold=setup.gate_threshold, keep_covariances=keep,
            covariance_dtype=np.float32,  # RTS only; moves it < 1e-8 m (docs/fusion.md)
            packed_covariances=True,  # upper triangles: half of that memory again
            n_h=setup.n_active, hooks=[*own, *hooks], z_fused=setup.z_fused,
            info_fused=setup.info_fused,
        )
        ids = tuple(s.sensor_id for s in streams)
        results = [make_result(dataclasses.replace(setup, variant=v), out, model, ids)
                   for v in vs]
    extra: dict[str, Any] = {}
    if swap_hook is not None:
        extra["swaps"] = swap_hook.counts(ids)
        extra["swapped"] = swap_hook.swapped
    if ar_hook is not None:
        extra["r_scale"] = ar_hook.alpha.reshape(S, -1, 3)[:, : len(setup.names)].mean(axis=2)
    return [dataclasses.replace(r, **extra) if extra else r for r in results]


def make_result(
    setup: FilterSetup, out: ekf.FilterOutput, model: HumanModel, sensor_ids: tuple[str, ...]
) -> FusionResult:
    """Stage 3 of :func:`fuse`: the RTS pass (``_rts``), positions back in the common frame,
    lengths and segment lengths, the :class:`FusionResult`."""
    var, names, t = setup.variant, setup.names, setup.time_s
    N, J = t.size, len(names)
    na = setup.n_active
    xs = out.x
    if var.rts:
        # the (U, ...) tables and the schedule: no per-frame copy of F or Q
        xs, _ = ekf.rts_smooth(xs, out.P, setup.Q, setup.F,  # type: ignore[arg-type]
                               schedule=setup.schedule)
        np.clip(xs[:, :na], setup.lower, setup.upper, out=xs[:, :na])

    X = np.tile(setup.x_fixed, (N, 1))
    X[:, setup.active] = xs[:, :na]
    pos_w = setup.kin.positions_batch(xs[:, :na])
    Rw, ow = setup.frame_rotation, setup.frame_origin_m
    positions = pos_w @ Rw.T + ow
    lengths = {nm: X[:, model.index(nm)].copy() for nm in model.length_names}
    rows = np.maximum(out.n_rows, 1)
    nis = np.where(out.n_rows > 0, out.nis / rows, np.nan)
    notes: list[str] = []
    if setup.k0 > 0:
        notes.append(f"first {setup.k0} output frame(s) precede any measurement "
                     "(initial pose held)")
    return FusionResult(
        variant=var.name, names=tuple(names), time_s=t, positions_m=positions,
        lengths_m=lengths, segment_lengths=segment_lengths(positions, names), x=X,
        state_names=model.state_names, nis=nis, weights=setup.weights.T.copy(),
        gated=out.gated[:, :, :J], n_gated=int(out.gated[:, :, :J].sum()), n_rows=out.n_rows,
        sensor_ids=sensor_ids, frame_rotation=Rw, frame_origin_m=ow, P_final=out.P_final,
        notes=tuple(notes), sensor_nis=out.sensor_nis, sensor_rows=out.sensor_rows,
    )
