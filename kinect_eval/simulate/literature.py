"""A second camera error model, from published characterisations of the Kinect 2 and the
Azure Kinect body trackers (``error_model = "literature"`` in a sensor model's table).

It is written independently of the first model (:mod:`kinect_eval.simulate.sensors`, fitted to
the paper's raw columns) and shares only its interface: :func:`simulate_literature_camera` takes
the arguments of :func:`~kinect_eval.simulate.sensors.simulate_camera` and returns the same
:class:`~kinect_eval.simulate.sensors.CameraTrial`, so the session writer and every loader work
unchanged. Its parameters are :class:`~kinect_eval.simulate.literature_params.LiteratureModel`
(``[sensor_models.<model>.literature]``). Per camera, per trial:

1. sample instants: a regular grid at ``rate_hz`` on the mocap clock, starting U(start_delay_s)
   after the mocap and stopping U(stop_early_s) before its end; stamps = instant + clock offset
   + N(0, clock_jitter_sd_s);
2. each camera's quality ``q`` = its configured factor x a per-camera log-normal draw
   (``quality_log_sd``; the same for every trial of the session);
3. the geometry of every frame: each joint's depth along the camera's axis, the view angle
   (horizontal angle between the pelvis forward axis and the direction from the pelvis to the
   camera) and each far-side limb joint's occlusion weight (0 facing the camera, ramping to 1
   between ``far_side_onset_deg`` and ``far_side_full_deg`` of lateral view);
4. the joint's noise SD per camera axis (the class SD x ``q`` x depth, view-angle and far-side
   factors; along the line of sight x ``depth_axis_ratio``); the error is the sum of
   - a systematic offset fixed in the joint's segment frame: the SDK's (mirrored left/right) plus
     each camera's own random one, the same for every trial,
   - a temporally correlated AR(1) part of time constant ``correlated_tau_s``,
   - a white part, multivariate Student-t with ``tail_dof`` degrees of freedom (unit variance per
     axis; heavier tails than a Gaussian),
   - outliers: with ``outlier_probability`` per joint and frame, a N(0, q x outlier_sd) jump;
5. the tracking flags of a state-carrying layout (Kinect 2 TrackingState, Azure confidence):
   a joint is flagged Inferred / LOW with probability ``visible_inferred_share`` +
   (``far_side_inferred_share`` - ``visible_inferred_share``) x its occlusion weight, else
   Tracked / MEDIUM, in runs of time constant ``flag_tau_s`` (0: independently per sample), so
   a share of the occluded samples stays flagged Tracked whatever their error;
6. lost frames (independent, ``lost_frame_probability``, and Poisson bursts of U(loss_burst_s))
   are dropped.

Every term draws from its own :func:`~kinect_eval.simulate.noise.stream` (session seed, camera,
trial, term), so changing one parameter leaves the other terms' draws unchanged; the same seed
gives the same arrays. Pure arrays: positions metres ``(K, J, 3)`` in the camera frame and the
layout's axes, times seconds ``(K,)``.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter
from scipy.special import ndtr

from kinect_eval.errors import KinectEvalError
from kinect_eval.joints import JointLayout
from kinect_eval.simulate.anthropometry import Subject
from kinect_eval.simulate.literature_params import JOINT_CLASS, SEGMENT_OF, LiteratureModel
from kinect_eval.simulate.noise import stream
from kinect_eval.simulate.protocol import SensorModel
from kinect_eval.simulate.sensors import CameraPose, CameraTrial
from kinect_eval.simulate.truth import TRUTH_JOINTS, Pose, TaskTiming, pose_at

__all__ = ["EXTRA_JOINTS", "ar1", "camera_quality", "far_side_weight", "joint_offsets",
           "lost_frames", "multivariate_t", "noise_sd", "simulate_literature_camera",
           "view_geometry"]

#: layout joints no canonical joint stands for: (normalised SDK name) -> (canonical base joint,
#: truth frame, offset in that frame in metres); the point moves with its base joint's estimate
EXTRA_JOINTS: dict[str, tuple[str, str, tuple[float, float, float]]] = {
    **{f"HANDTIP{side}": (f"hand_{s}", f"forearm_{s}", (0.0, 0.0, -0.08))
       for s, side in (("l", "LEFT"), ("r", "RIGHT"))},
    **{f"THUMB{side}": (f"hand_{s}", f"forearm_{s}", (0.03, 0.0, -0.03))
       for s, side in (("l", "LEFT"), ("r", "RIGHT"))},
    "NOSE": ("head", "head", (0.10, 0.0, -0.02)),
    **{f"EYE{side}": ("head", "head", (0.08, y * 0.032, 0.01))
       for side, y in (("LEFT", 1.0), ("RIGHT", -1.0))},
    **{f"EAR{side}": ("head", "head", (0.0, y * 0.075, -0.01))
       for side, y in (("LEFT", 1.0), ("RIGHT", -1.0))},
}

_J = len(TRUTH_JOINTS)


def ar1(rng: np.random.Generator, shape: tuple[int, ...], tau_frames: float) -> np.ndarray:
    """Stationary zero-mean unit-variance AR(1) noise along axis 0:
    ``x[k] = rho x[k-1] + sqrt(1 - rho^2) e[k]``, ``rho = exp(-1 / tau_frames)``, started from
    its stationary distribution (``x[0] ~ N(0, 1)``); ``tau_frames`` 0 gives white noise."""
    e = rng.standard_normal(shape)
    if tau_frames <= 0 or shape[0] == 0:
        return e
    rho = float(np.exp(-1.0 / tau_frames))
    u = e * np.sqrt(1.0 - rho * rho)
    u[0] = e[0]
    return np.asarray(lfilter([1.0], [1.0, -rho], u, axis=0))


def multivariate_t(rng: np.random.Generator, n: int, dof: float) -> np.ndarray:
    """``(n, J, 3)`` Student-t noise of ``dof`` degrees of freedom, scaled to unit variance
    per axis, one chi-square draw per joint and frame (the three axes of a sample share it, so a
    heavy-tailed sample is a whole point off); ``dof = inf`` is Gaussian."""
    g = rng.standard_normal((n, _J, 3))
    if not np.isfinite(dof):
        return g
    chi2 = rng.chisquare(dof, (n, _J))
    return np.asarray(g * np.sqrt((dof - 2.0) / chi2)[..., None])


def camera_quality(seed: int, sensor_id: str, lit: LiteratureModel) -> float:
    """The camera's quality factor: the configured one x exp(N(0, quality_log_sd)), drawn once
    per session (the same for every trial)."""
    r = stream(seed, "literature", sensor_id, "quality")
    return lit.quality(sensor_id) * float(np.exp(lit.quality_log_sd * r.standard_normal()))


def view_geometry(pose: Pose, cam: CameraPose, layout: JointLayout
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame of ``pose`` (N frames): ``depth_m`` (N, 24) of each true joint along the
    camera's viewing axis, ``cos_view`` (N,) the cosine of the horizontal angle between the
    pelvis forward axis and the direction from the pelvis to the camera, ``lateral_deg`` (N,)
    the signed lateral view angle, ``degrees(arcsin(sin view))``: +90 seen from the subject's
    left, -90 from the right."""
    fwd_lab = cam.rotation @ layout.forward_vector()
    depth = (pose.joints_m - cam.position_m) @ fwd_lab
    to_cam = cam.position_m[None, :2] - pose.joint("spine_base")[:, :2]
    to_cam = to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True)
    pelvis = pose.frames["pelvis"]
    ahead, left = pelvis[:, :2, 0], pelvis[:, :2, 1]
    ahead = ahead / np.linalg.norm(ahead, axis=1, keepdims=True)
    left = left / np.linalg.norm(left, axis=1, keepdims=True)
    cos_view = np.clip(np.sum(ahead * to_cam, axis=1), -1.0, 1.0)
    sin_lat = np.clip(np.sum(left * to_cam, axis=1), -1.0, 1.0)
    return depth, cos_view, np.degrees(np.arcsin(sin_lat))


def far_side_weight(lateral_deg: np.ndarray, lit: LiteratureModel) -> np.ndarray:
    """``(N, 24)`` occlusion weight 0..1 of the far-side limb joints (the classes of
    ``far_side_joints`` on the side away from the camera): a linear ramp of the lateral view
    angle from ``far_side_onset_deg`` (0) to ``far_side_full_deg`` (1); 0 for every other
    joint."""
    a, b = lit.far_side_onset_deg, lit.far_side_full_deg
    out = np.zeros((lateral_deg.size, _J))
    for side, sign in (("r", 1.0), ("l", -1.0)):       # seen from the left: the right is far
        x = sign * lateral_deg
        w = (x >= a).astype(float) if b <= a else np.clip((x - a) / (b - a), 0.0, 1.0)
        for j, name in enumerate(TRUTH_JOINTS):
            if name.endswith(f"_{side}") and JOINT_CLASS[name] in lit.far_side_joints:
                out[:, j] = w
    return out


def noise_sd(lit: LiteratureModel, part: int, q: float, depth_m: np.ndarray,
             cos_view: np.ndarray, far_w: np.ndarray) -> np.ndarray:
    """``(N, 24)`` SD (metres, per camera axis across the line of sight) of noise part ``part``
    (1 correlated, 2 white: the index into ``sd_m``) for a camera of quality ``q``."""
    base = np.array([lit.sd_m[JOINT_CLASS[j]][part] for j in TRUTH_JOINTS])
    depth = (np.maximum(depth_m, 0.05) / lit.reference_depth_m) ** lit.depth_exponent
    angle = 1.0 + lit.angle_gain * (1.0 - cos_view)
    far = 1.0 + (lit.far_side_gain - 1.0) * far_w
    return np.asarray(q * base[None, :] * depth * angle[:, None] * far)


def joint_offsets(seed: int, sensor_id: str, lit: LiteratureModel, q: float, pose: Pose
                  ) -> np.ndarray:
    """``(N, 24, 3)`` systematic offsets in the lab: per joint, the SDK's offset of its class
    (given for the left side, y mirrored on the right) plus the camera's own N(0, q x sd)
    random vector, both fixed in the joint's segment frame (drawn once per session)."""
    r = stream(seed, "literature", sensor_id, "offsets")
    rand = r.standard_normal((_J, 3))
    out = np.empty_like(pose.joints_m)
    for j, name in enumerate(TRUTH_JOINTS):
        c = JOINT_CLASS[name]
        local = lit.offset_m[c] * (np.array([1.0, -1.0, 1.0]) if name.endswith("_r") else 1.0)
        local = local + q * lit.sd_m[c][0] * rand[j]
        out[:, j] = pose.frames[SEGMENT_OF[name]] @ local
    return out


def lost_frames(rng: np.random.Generator, instant_s: np.ndarray, lit: LiteratureModel
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(lost, burst)`` (K,) bool: frames lost independently with ``lost_frame_probability``
    or inside a burst (Poisson starts at ``loss_burst_rate_per_min`` over the trial, each
    U(loss_burst_s) long); ``burst`` marks the frames only a burst lost."""
    iid = rng.random(instant_s.size) < lit.lost_frame_probability
    burst = np.zeros(instant_s.size, dtype=bool)
    if instant_s.size and lit.loss_burst_rate_per_min > 0:
        t0, t1 = float(instant_s[0]), float(instant_s[-1])
        n = int(rng.poisson(lit.loss_burst_rate_per_min * (t1 - t0) / 60.0))
        starts = rng.uniform(t0, t1, n)
        lengths = rng.uniform(*lit.loss_burst_s, n)
        for a, d in zip(starts, lengths, strict=True):
            burst |= (instant_s >= a) & (instant_s < a + d)
    return iid | burst, burst & ~iid


def _instants(rng: np.random.Generator, timing: TaskTiming, rate_hz: float,
              start_delay_s: tuple[float, float], stop_early_s: tuple[float, float]
              ) -> np.ndarray:
    t0 = float(rng.uniform(*start_delay_s))
    t1 = timing.duration_s - float(rng.uniform(*stop_early_s))
    n = int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    if n < 2:
        raise KinectEvalError(f"trial {timing.task!r} is too short for a camera recording "
                              f"({timing.duration_s:.2f} s)")
    return t0 + np.arange(n) / rate_hz


def _flags(rng: np.random.Generator, lit: LiteratureModel, far_w: np.ndarray,
           rate_hz: float) -> np.ndarray:
    """``(K, 24)`` True where the SDK flags the joint Inferred / LOW."""
    p = lit.visible_inferred_share + (lit.far_side_inferred_share
                                      - lit.visible_inferred_share) * far_w
    u = ndtr(ar1(rng, far_w.shape, lit.flag_tau_s * rate_hz))
    return np.asarray(u < p)


def _layout_positions(est_cam: np.ndarray, pose: Pose, cam: CameraPose,
                      layout: JointLayout) -> tuple[np.ndarray, np.ndarray]:
    """``(K, J, 3)`` layout-order positions from the 24 estimated canonical joints (camera
    frame), and ``(J,)`` the canonical joint index each layout joint follows."""
    inverse = {sdk: c for c, sdk in layout.canonical.items()}
    out = np.empty((est_cam.shape[0], layout.n_joints, 3))
    base = np.empty(layout.n_joints, dtype=int)
    for i, sdk in enumerate(layout.joints):
        if sdk in inverse:
            base[i] = TRUTH_JOINTS.index(inverse[sdk])
            out[:, i] = est_cam[:, base[i]]
            continue
        key = sdk.upper().replace("_", "")
        if key not in EXTRA_JOINTS:
            raise KinectEvalError(f"layout {layout.name!r}: joint {sdk!r} maps onto no "
                                  f"canonical joint and the literature model cannot place it")
        joint, frame, off = EXTRA_JOINTS[key]
        base[i] = TRUTH_JOINTS.index(joint)
        off_cam = (pose.frames[frame] @ np.asarray(off)) @ cam.rotation
        out[:, i] = est_cam[:, base[i]] + off_cam
    return out, base


def _errors_cam(seed: int, tid: str, cam: CameraPose, lit: LiteratureModel, q: float,
                layout: JointLayout, pose: Pose, rate_hz: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, 24, 3)`` noise in camera axes (correlated + white + outliers), ``(K, 24)`` far-side
    weight and ``(K, 24)`` outlier mask."""
    n = pose.time_s.size
    depth, cos_view, lateral = view_geometry(pose, cam, layout)
    far_w = far_side_weight(lateral, lit)
    axes = np.ones(3)
    axes[int(np.argmax(np.abs(layout.forward_vector())))] = lit.depth_axis_ratio
    corr = ar1(stream(seed, "literature", cam.id, tid, "correlated"), (n, _J, 3),
               lit.correlated_tau_s * rate_hz)
    white = multivariate_t(stream(seed, "literature", cam.id, tid, "white"), n, lit.tail_dof)
    noise = (corr * noise_sd(lit, 1, q, depth, cos_view, far_w)[..., None]
             + white * noise_sd(lit, 2, q, depth, cos_view, far_w)[..., None]) * axes
    r_out = stream(seed, "literature", cam.id, tid, "outliers")
    jump = r_out.random((n, _J)) < lit.outlier_probability
    noise += jump[..., None] * r_out.normal(0.0, q * lit.outlier_sd_m, (n, _J, 3))
    return noise, far_w, jump


def simulate_literature_camera(
    seed: int, trial_id: str, subject: Subject, timing: TaskTiming, cam: CameraPose,
    model: SensorModel, layout: JointLayout, *, rate_hz: float, distance_m: float,
    offset_s: float, start_delay_s: tuple[float, float], stop_early_s: tuple[float, float],
) -> CameraTrial:
    """One camera's recording of one trial under the literature model (module docstring);
    the arguments of :func:`~kinect_eval.simulate.sensors.simulate_camera` (``distance_m`` is
    not used: the model's SDs hold at its own ``reference_depth_m``)."""
    lit = model.literature
    if lit is None:
        raise KinectEvalError(f"sensor model {model.name!r}: error_model \"literature\" needs "
                              f"a [sensor_models.{model.name}.literature] table")
    instants = _instants(stream(seed, "literature", cam.id, trial_id, "timing"), timing,
                         rate_hz, start_delay_s, stop_early_s)
    pose = pose_at(subject, timing, instants)
    q = camera_quality(seed, cam.id, lit)
    noise, far_w, jump = _errors_cam(seed, trial_id, cam, lit, q, layout, pose, rate_hz)
    est_lab = pose.joints_m + joint_offsets(seed, cam.id, lit, q, pose)
    est_cam = (est_lab - cam.position_m) @ cam.rotation + noise
    positions, base = _layout_positions(est_cam, pose, cam, layout)
    if model.has_state:
        inferred = _flags(stream(seed, "literature", cam.id, trial_id, "flags"), lit, far_w,
                          rate_hz)[:, base]
        state = np.where(inferred, 1, 2).astype(np.int8)
    else:
        state = np.full(positions.shape[:2], -1, dtype=np.int8)
    lost, burst = lost_frames(stream(seed, "literature", cam.id, trial_id, "lost"), instants,
                              lit)
    keep = ~lost
    if keep.sum() < 2:
        raise KinectEvalError(f"camera {cam.id!r}, trial {trial_id!r}: the literature model "
                              f"lost every frame (lost_frame_probability, loss bursts)")
    jitter = stream(seed, "literature", cam.id, trial_id, "clock").normal(
        0.0, model.clock_jitter_sd_s, instants.size)
    return CameraTrial(
        sensor_id=cam.id, layout=layout, time_s=(instants + offset_s + jitter)[keep],
        instant_s=instants[keep], positions_m=positions[keep], state=state[keep],
        truth_m=pose.joints_m[keep], occluded=far_w[keep], offset_s=float(offset_s),
        n_lost=int(lost.sum()), n_swapped=0, n_glitches=int(jump[keep].sum()),
        swap_episodes=(), n_burst_lost=int(burst.sum()))
