"""Depth-camera models: what one Kinect 2 / Azure Kinect reports of the true skeleton.

Per camera (pose from its placement), per trial:

1. sample instants: a regular 30 Hz grid on the mocap clock, starting a little after the mocap
   and stopping a little before; stamps = instant + clock offset + jitter (Kinect 2: each
   camera unsynchronised; Azure: one shared daisy-chain offset plus the subordinate delay);
2. each joint's *target* q = truth + systematic bias (fixed per-camera direction in the
   segment frame mixed with a pull towards the camera, magnitude per placement and joint) +
   slow error (:func:`~kinect_eval.simulate.noise.lowpass_noise`, amplitude times a slow
   log-normal envelope, the occlusion gain and the depth/view-angle modulation);
3. the tracker's own segment lengths (true + bias + slow variation) are imposed down the
   kinematic tree (neck -> shoulders -> elbows -> wrists, spine base -> hips -> knees ->
   ankles -> feet), each joint placed on the line from its (camera) parent towards its target;
4. camera frame and axes of the layout; white jitter (grows as depth squared); glitches
   (a joint jumping for one frame); Kinect 2: far-side self-occluded joints Inferred, left/right
   swap when the body is seen from behind; lost frames dropped.

Pure arrays: positions metres ``(K, J, 3)``, times seconds ``(K,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from kinect_eval.joints import SEGMENTS, JointLayout
from kinect_eval.simulate.anthropometry import Subject
from kinect_eval.simulate.noise import lowpass_noise, stream
from kinect_eval.simulate.protocol import SensorModel
from kinect_eval.simulate.truth import (
    DEG,
    TRUTH_JOINTS,
    Pose,
    TaskTiming,
    pose_at,
    rot_x,
    rot_y,
    rot_z,
)

__all__ = ["CameraPose", "CameraTrial", "camera_pose", "loss_bursts", "occlusion", "outside_fov",
           "simulate_camera", "swap_episodes", "view_angle"]

_AXIS_WORDS = ("left", "right", "up", "down", "forward", "backward")


@dataclass(frozen=True)
class CameraPose:
    """Camera ``id`` in the lab: ``p_lab = rotation @ p_cam + position_m``.

    ``rotation`` (3, 3) has the camera's axes (in the layout's convention, e.g. Kinect 2 x left,
    y up, z forward) as columns, in lab coordinates.
    """

    id: str
    model: str
    placement_deg: float
    position_m: np.ndarray
    rotation: np.ndarray

    def to_camera(self, p_lab: np.ndarray) -> np.ndarray:
        """Lab points ``(..., 3)`` -> camera frame."""
        return np.asarray((np.asarray(p_lab) - self.position_m) @ self.rotation)

    def to_lab(self, p_cam: np.ndarray) -> np.ndarray:
        return np.asarray(np.asarray(p_cam) @ self.rotation.T + self.position_m)


def camera_pose(
    sensor_id: str, model: str, placement_deg: float, axes: tuple[str, str, str], *,
    distance_m: float, height_m: float, look_at_height_m: float, lateral_m: float,
    jitter_deg: float, jitter_m: float, rng: np.random.Generator,
) -> CameraPose:
    """The true pose of a camera at ``placement_deg`` around the subject (0 in front, -80 the
    subject's left = lab +Y), ``distance_m`` from the standing position, looking at it."""
    th = placement_deg * DEG
    radial = np.array([np.cos(th), -np.sin(th), 0.0])
    tangent = np.array([np.sin(th), np.cos(th), 0.0])
    pos = distance_m * radial + lateral_m * tangent + np.array([0.0, 0.0, height_m])
    pos = pos + rng.normal(0.0, jitter_m, 3)
    target = np.array([0.0, 0.0, look_at_height_m])
    fwd = target - pos
    fwd /= np.linalg.norm(fwd)
    left = np.cross([0.0, 0.0, 1.0], fwd)
    left /= np.linalg.norm(left)
    up = np.cross(fwd, left)
    basis = np.stack([left, up, fwd], axis=1)        # columns: left, up, forward
    a = rng.normal(0.0, jitter_deg * DEG, 3)
    basis = basis @ (rot_x(a[:1]) @ rot_y(a[1:2]) @ rot_z(a[2:]))[0]
    words = {"left": basis[:, 0], "right": -basis[:, 0], "up": basis[:, 1],
             "down": -basis[:, 1], "forward": basis[:, 2], "backward": -basis[:, 2]}
    rot = np.stack([words[w] for w in axes], axis=1)
    return CameraPose(id=sensor_id, model=model, placement_deg=placement_deg, position_m=pos,
                      rotation=rot)


@dataclass(frozen=True)
class CameraTrial:
    """What one camera recorded in one trial (before the file is written).

    ``time_s`` (K,) stamps on the camera clock; ``instant_s`` (K,) the true mocap instants;
    ``positions_m`` (K, J, 3) in the camera frame, layout order; ``state`` (K, J) int8
    (Kinect 2 TrackingState; -1 without state); ``truth_m`` (K, 24, 3) the truth at the
    instants in the lab (TRUTH_JOINTS order); ``occluded`` (K, 24) smoothed occlusion 0..1;
    ``offset_s`` the clock offset; ``n_lost`` frames dropped; ``n_swapped`` frames swapped.
    """

    sensor_id: str
    layout: JointLayout
    time_s: np.ndarray
    instant_s: np.ndarray
    positions_m: np.ndarray
    state: np.ndarray
    truth_m: np.ndarray
    occluded: np.ndarray
    offset_s: float
    n_lost: int
    n_swapped: int
    n_glitches: int
    #: side-view chain swaps: (first instant s, last instant s, "leg" | "arm")
    swap_episodes: tuple[tuple[float, float, str], ...] = ()
    n_burst_lost: int = 0


# joint -> (segment frame carrying its bias, kinematic parent or None)
_SEG_OF = {
    "spine_base": "pelvis", "spine_mid": "thorax", "spine_chest": "thorax",
    "spine_shoulder": "thorax", "neck": "thorax", "head": "head",
}
for _s in "lr":
    _SEG_OF.update({f"clavicle_{_s}": "thorax", f"shoulder_{_s}": "thorax",
                    f"elbow_{_s}": f"humerus_{_s}", f"wrist_{_s}": f"forearm_{_s}",
                    f"hand_{_s}": f"forearm_{_s}", f"hip_{_s}": "pelvis",
                    f"knee_{_s}": f"thigh_{_s}", f"ankle_{_s}": f"shank_{_s}",
                    f"foot_{_s}": f"foot_{_s}"})
#: SEGMENTS as distal joint -> (segment, proximal joint), in tree order
_TREE = [(dist, seg, prox) for seg, (prox, dist) in SEGMENTS.items()]
_TREE.sort(key=lambda t: ["shoulder", "elbow", "wrist", "hip", "knee", "ankle", "foot"].index(
    t[0][:-2]))
_CHAINS = {"trunk": ("neck", "spine_base", "spine_mid", "spine_chest", "spine_shoulder", "head"),
           "arm_l": ("clavicle_l", "shoulder_l", "elbow_l", "wrist_l", "hand_l"),
           "arm_r": ("clavicle_r", "shoulder_r", "elbow_r", "wrist_r", "hand_r"),
           "leg_l": ("hip_l", "knee_l", "ankle_l", "foot_l"),
           "leg_r": ("hip_r", "knee_r", "ankle_r", "foot_r")}
_CHAIN_OF = {j: k for k, js in _CHAINS.items() for j in js}


def _seg_dist(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach of segments p0p1 and q0q1 (all (N, 3)): (distance, parameter on p)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = np.sum(d1 * d1, 1)
    e = np.sum(d2 * d2, 1)
    f = np.sum(d2 * r, 1)
    c = np.sum(d1 * r, 1)
    b = np.sum(d1 * d2, 1)
    den = a * e - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(den > 1e-12, np.clip((b * f - c * e) / den, 0, 1), 0.0)
        t = (b * s + f) / e
        t = np.clip(t, 0, 1)
        s = np.clip((b * t - c) / a, 0, 1)
    cp = p0 + s[:, None] * d1
    cq = q0 + t[:, None] * d2
    return np.linalg.norm(cp - cq, axis=1), s


def occlusion(pose: Pose, cam_pos: np.ndarray, torso_r: float, limb_r: float) -> np.ndarray:
    """``(N, 24)`` bool: the line of sight from the camera to the joint passes through the
    torso capsule (spine base - neck) or a limb capsule of another limb, before the joint."""
    P = pose.points
    occluders: list[tuple[str, np.ndarray, np.ndarray, float]] = [
        ("trunk", P["spine_base"], P["neck"], torso_r)]
    for s in "lr":
        occluders += [
            (f"leg_{s}", P[f"hip_{s}"], P[f"knee_{s}"], limb_r),
            (f"leg_{s}", P[f"knee_{s}"], P[f"ankle_{s}"], 0.8 * limb_r),
            (f"arm_{s}", P[f"shoulder_{s}"], P[f"elbow_{s}"], 0.8 * limb_r),
            (f"arm_{s}", P[f"elbow_{s}"], P[f"wrist_{s}"], 0.7 * limb_r),
        ]
    n = pose.time_s.size
    cam = np.broadcast_to(cam_pos, (n, 3))
    out = np.zeros((n, len(TRUTH_JOINTS)), dtype=bool)
    for j, name in enumerate(TRUTH_JOINTS):
        if name == "head":
            continue
        tgt = pose.joints_m[:, j]
        dist_cam = np.linalg.norm(tgt - cam, axis=1)
        own = _CHAIN_OF[name]
        for chain, a, b, r in occluders:
            if chain == own:
                continue
            d, s_par = _seg_dist(cam, tgt, a, b)
            out[:, j] |= (d < r) & (s_par < 1.0 - 0.03 / dist_cam)
    return out


def _first_order(x: np.ndarray, tau_frames: float) -> np.ndarray:
    rho = float(np.exp(-1.0 / max(tau_frames, 1e-6)))
    return np.asarray(lfilter([1 - rho], [1, -rho], x, axis=0, zi=x[:1] * rho)[0])


def view_angle(pose: Pose, cam_pos: np.ndarray) -> np.ndarray:
    """``(N,)`` radians: horizontal angle between the pelvis forward axis and the direction
    from the body to the camera (0 facing the camera, pi seen from behind)."""
    fwd = pose.frames["pelvis"][:, :, 0].copy()
    fwd[:, 2] = 0
    to_cam = cam_pos[None, :] - pose.points["spine_base"]
    to_cam[:, 2] = 0
    c = np.sum(fwd * to_cam, 1) / (np.linalg.norm(fwd, axis=1) * np.linalg.norm(to_cam, axis=1))
    return np.asarray(np.arccos(np.clip(c, -1, 1)))


def _prior(model: SensorModel, j: str) -> np.ndarray:
    """Unit prior bias direction of joint ``j`` in its segment frame (zero when none)."""
    base = j[:-2] if j[-2:] in ("_l", "_r") else j
    prior = np.array(model.bias_direction.get(base, (0.0, 0.0, 0.0)), dtype=float)
    if j.endswith("_r"):
        prior = prior * np.array([1.0, -1.0, 1.0])
    nrm = np.linalg.norm(prior)
    return prior / nrm if nrm > 0 else prior


def _directions(model: SensorModel, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Per-camera bias directions (segment frame, unit mix of prior and random)."""
    out = {}
    for j in TRUTH_JOINTS:
        prior = _prior(model, j)
        v = prior + model.direction_randomness * rng.standard_normal(3)
        out[j] = v / max(float(np.linalg.norm(v)), 1e-9)
    return out


def simulate_camera(
    seed: int,
    trial_id: str,
    subject: Subject,
    timing: TaskTiming,
    cam: CameraPose,
    model: SensorModel,
    layout: JointLayout,
    *,
    rate_hz: float,
    distance_m: float,
    offset_s: float,
    start_delay_s: tuple[float, float],
    stop_early_s: tuple[float, float],
) -> CameraTrial:
    """One camera's recording of one trial (see the module docstring).

    The stages draw, in this order, from the trial's camera stream (``stream(seed, "camera",
    cam.id, trial_id)``): the sampling window, the slow errors, the segment lengths, the white
    jitter and glitches, the clock jitter and the lost frames; the pelvis errors, the side-view
    swaps and the loss bursts have streams of their own.
    """
    rng = stream(seed, "camera", cam.id, trial_id)
    dirs = _bias_directions(seed, cam, model)
    instants = _sample_instants(rng, timing, rate_hz, start_delay_s, stop_early_s)
    pose = pose_at(subject, timing, instants)
    truth = pose.joints_m
    occ_s, phi, gain = _view_and_gain(pose, cam, model, rate_hz=rate_hz, distance_m=distance_m)
    q = _targets(rng, seed, trial_id, pose, cam, model, dirs, gain, rate_hz)
    est = _impose_lengths(rng, q, truth, model, rate_hz)
    cam_xyz, gl = _camera_frame_noise(rng, est, cam, model, distance_m)
    # Kinect 2 tracking state: Inferred (1) where occluded, else Tracked (2)
    state_c = np.where(occ_s > model.inferred_threshold, 1, 2).astype(np.int8)
    back, n_swapped = _mirror_back_views(cam_xyz, state_c, phi, model)
    episodes: list[tuple[int, int, str]] = []
    if model.swap_rate_per_min > 0:
        episodes = swap_episodes(stream(seed, "camera-swaps", cam.id, trial_id), phi, back,
                                 model, rate_hz)
        n_swapped += _apply_swaps(cam_xyz, state_c, episodes)
    pos = _to_layout(cam_xyz, layout, cam, pose)
    state = _layout_state(state_c, layout, model)
    stamps, keep, n_burst = _clock_and_losses(rng, seed, trial_id, cam, instants, model,
                                              rate_hz=rate_hz, offset_s=offset_s)
    return CameraTrial(
        sensor_id=cam.id, layout=layout, time_s=stamps, instant_s=instants[keep],
        positions_m=pos[keep], state=state[keep], truth_m=truth[keep], occluded=occ_s[keep],
        offset_s=float(offset_s), n_lost=int((~keep).sum()), n_swapped=n_swapped,
        n_glitches=int(gl[keep].sum()),
        swap_episodes=tuple((float(instants[a]), float(instants[b - 1]), kind)
                            for a, b, kind in episodes),
        n_burst_lost=n_burst,
    )


def _bias_directions(seed: int, cam: CameraPose, model: SensorModel) -> dict[str, np.ndarray]:
    """Unit bias direction ``(3,)`` of every joint, in the frame of :func:`_bias_frame`: drawn
    per camera, or, with the ``camera`` and ``world`` bias frames, per sensor model: one
    direction per joint for every camera of the model, the same in each camera's own axes
    ("camera": a tracker's error in its image/depth axes) or the same in the lab for every
    camera ("world": the cameras agree, fusion cannot average it)."""
    if model.bias_frame in ("camera", "world"):
        return _directions(model, stream(seed, "model-directions", model.name))
    return _directions(model, stream(seed, "camera-directions", cam.id))


def _sample_instants(rng: np.random.Generator, timing: TaskTiming, rate_hz: float,
                     start_delay_s: tuple[float, float], stop_early_s: tuple[float, float]
                     ) -> np.ndarray:
    """``(K,)`` s: the camera's sampling instants on the mocap clock, a regular ``rate_hz``
    grid starting U(start_delay_s) after the mocap and stopping U(stop_early_s) before it."""
    t0 = rng.uniform(*start_delay_s)
    t1 = timing.duration_s - rng.uniform(*stop_early_s)
    return t0 + np.arange(int(np.floor((t1 - t0) * rate_hz)) + 1) / rate_hz


def _view_and_gain(pose: Pose, cam: CameraPose, model: SensorModel, *, rate_hz: float,
                   distance_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Occlusion (and joints outside the field of view), view angle and depth:
    ``(occ_s (K, 24) smoothed occlusion 0..1, phi (K,) view angle rad, gain (K, 24))``, the
    slow error's gain from the view angle, the depth (against ``distance_m``) and the
    occlusion."""
    truth = pose.joints_m
    occ_b = occlusion(pose, cam.position_m, model.occlusion_torso_radius_m,
                      model.occlusion_limb_radius_m)
    if model.fov_deg is not None:
        occ_b |= outside_fov(cam, truth, model.fov_deg)
    occ = occ_b.astype(float)
    occ_s = _first_order(occ, model.occlusion_smoothing_s * rate_hz)
    phi = view_angle(pose, cam.position_m)
    depth = np.linalg.norm(truth - cam.position_m, axis=2)                # (N, J)
    g_angle = 1.0 + model.angle_gain * (np.abs(np.sin(phi)) - abs(np.sin(cam.placement_deg
                                                                           * DEG)))
    gain = (np.clip(g_angle, 0.3, 3.0)[:, None]
            * np.clip(1.0 + model.depth_gain_per_m * (depth - distance_m), 0.3, 3.0)
            * (1.0 + (model.occlusion_gain - 1.0) * occ_s))
    return occ_s, phi, gain


def _targets(rng: np.random.Generator, seed: int, trial_id: str, pose: Pose, cam: CameraPose,
             model: SensorModel, dirs: dict[str, np.ndarray], gain: np.ndarray, rate_hz: float
             ) -> np.ndarray:
    """``(K, 24, 3)`` lab m: each joint's target, the truth plus its systematic bias and slow
    error (amplitude x log-normal envelope per chain x ``gain``)."""
    truth = pose.joints_m
    n, nj = truth.shape[0], len(TRUTH_JOINTS)
    table = model.joint_error_at(cam.placement_deg)
    slow = lowpass_noise(rng, (n, nj, 3), model.slow_tau_s * rate_hz)
    zc = lowpass_noise(rng, (n, len(_CHAINS)), model.envelope_tau_s * rate_hz)
    chain_names = list(_CHAINS)
    q = truth.copy()
    # the pelvis (spine base and hips) moves as one: a common error that leaves the body
    # frame alone; the spine base itself only carries the tracker's anatomical offset
    pelvis_err = lowpass_noise(rng, (n, 3), model.slow_tau_s * rate_hz) * model.pelvis_slow_m
    spine = truth[:, TRUTH_JOINTS.index("neck")] - truth[:, TRUTH_JOINTS.index("spine_base")]
    spine_dir = spine / np.linalg.norm(spine, axis=1, keepdims=True)
    pelvis_own = model.pelvis_error_m[0] > 0 or model.pelvis_error_m[1] > 0
    if pelvis_own:   # stress profiles: each pelvis joint's own error, as large as any joint's
        pel_slow = lowpass_noise(stream(seed, "camera-pelvis", cam.id, trial_id), (n, 3, 3),
                                 model.slow_tau_s * rate_hz)
    for j, name in enumerate(TRUTH_JOINTS):
        if pelvis_own and name in _PELVIS:
            k = _PELVIS.index(name)
            u = np.einsum("nij,j->ni", _bias_frame(model, pose, cam, name), dirs[name])
            u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
            q[:, j] += (model.pelvis_error_m[0] * u
                        + model.pelvis_error_m[1] * gain[:, j, None] * pel_slow[:, k])
        if name == "spine_base":
            bias = pose.frames["pelvis"] @ model.spine_base_offset_m
            q[:, j] += bias + pelvis_err
            continue
        if name.startswith("hip_"):
            q[:, j] += pelvis_err
        m, sd, tail = table.get(name, (model.other_bias_m, model.other_slow_m, 0.3))
        if name == "neck":
            # the tracker's neck sits on the trunk axis, higher or lower than the mid C7-CLAV:
            # bias and most of the slow error along the trunk (so the body frame stays put)
            env = np.exp(tail * zc[:, chain_names.index("trunk")] - tail * tail)
            along = m + sd * gain[:, j] * env * slow[:, j, 0] * np.sqrt(3.0) * 0.9
            q[:, j] += along[:, None] * spine_dir + (0.25 * sd * gain[:, j] * env)[:, None] \
                * slow[:, j]
            continue
        bias = m * _bias_unit(model, pose, cam, name, dirs[name], truth[:, j])
        env = np.exp(tail * zc[:, chain_names.index(_CHAIN_OF[name])] - tail * tail)
        q[:, j] += bias + (sd * gain[:, j] * env)[:, None] * slow[:, j]
    return q


def _bias_unit(model: SensorModel, pose: Pose, cam: CameraPose, name: str,
               direction: np.ndarray, truth_j: np.ndarray) -> np.ndarray:
    """``(K, 3)`` unit lab direction of the systematic bias of joint ``name`` (not the spine
    base or the neck), whose true positions are ``truth_j`` ``(K, 3)``: a hip's along the hip
    axis only (wider / narrower: the body frame's x axis keeps its direction; the height of the
    hips comes with the spine-base offset); any other joint's ``direction`` ``(3,)`` (fixed in
    the frame of :func:`_bias_frame`) mixed with a pull towards the camera."""
    if name.startswith("hip_"):
        u = np.einsum("nij,j->ni", pose.frames[_SEG_OF[name]], _prior(model, name))
    else:
        dvec = np.einsum("nij,j->ni", _bias_frame(model, pose, cam, name), direction)
        to_cam = cam.position_m - truth_j
        to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
        u = dvec + model.toward_camera_weight * to_cam
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    return u


def _impose_lengths(rng: np.random.Generator, q: np.ndarray, truth: np.ndarray,
                    model: SensorModel, rate_hz: float) -> np.ndarray:
    """``(K, 24, 3)`` lab m: the targets ``q`` with the tracker's own segment lengths (true +
    bias + slow variation, from the ``(K, 24, 3)`` ``truth``) imposed down the tree, each
    joint placed on the line from its (estimated) parent towards its target; a hand follows
    its wrist."""
    n = q.shape[0]
    est = q.copy()
    zl = lowpass_noise(rng, (n, len(SEGMENTS)), model.length_tau_s * rate_hz)
    zle = lowpass_noise(rng, (n, len(SEGMENTS)), model.envelope_tau_s * rate_hz)
    seg_names = list(SEGMENTS)
    for child, segname, parent in _TREE:
        jc, jp = TRUTH_JOINTS.index(child), TRUTH_JOINTS.index(parent)
        b, sd, tail = model.length_error.get(segname, (0.0, 0.0, 0.0))
        k = seg_names.index(segname)
        true_len = np.linalg.norm(truth[:, jc] - truth[:, jp], axis=1)
        env = np.exp(tail * zle[:, k] - tail * tail)
        length = np.maximum(true_len + b + sd * env * zl[:, k], 0.02)
        v = q[:, jc] - est[:, jp]
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
        shift = est[:, jp] + length[:, None] * v - q[:, jc]
        est[:, jc] = q[:, jc] + shift
        if child.startswith("wrist"):          # the hand follows its wrist
            jh = TRUTH_JOINTS.index("hand" + child[-2:])
            est[:, jh] += shift
    return est


def _camera_frame_noise(rng: np.random.Generator, est: np.ndarray, cam: CameraPose,
                        model: SensorModel, distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The estimated joints ``est`` ``(K, 24, 3)`` (lab) in the camera frame with white jitter
    (SD ``white_sd_m`` times (depth / ``distance_m``) squared) and glitches (a joint jumping
    U(glitch_size_m) in a random direction for one frame): ``(positions (K, 24, 3) camera
    frame m, glitched (K, 24) bool)``."""
    n, nj = est.shape[:2]
    cam_xyz = cam.to_camera(est)                                          # (N, J, 3)
    dfac = (np.linalg.norm(est - cam.position_m, axis=2) / distance_m) ** 2
    cam_xyz += rng.standard_normal(cam_xyz.shape) * model.white_sd_m * dfac[:, :, None]
    gl = rng.random((n, nj)) < model.glitch_probability
    if gl.any():
        dirv = rng.standard_normal((int(gl.sum()), 3))
        dirv /= np.linalg.norm(dirv, axis=1, keepdims=True)
        size = rng.uniform(*model.glitch_size_m, int(gl.sum()))
        cam_xyz[gl] += dirv * size[:, None]
    return cam_xyz, gl


def _mirror_back_views(cam_xyz: np.ndarray, state_c: np.ndarray, phi: np.ndarray,
                       model: SensorModel) -> tuple[np.ndarray, int]:
    """The tracker's facing assumption: in the frames seen from behind (view angle ``phi``
    ``(K,)`` beyond ``swap_view_angle_deg``; never when it is 0) the whole body's left and
    right are swapped, in place in ``cam_xyz`` ``(K, 24, 3)`` and ``state_c`` ``(K, 24)``.
    Returns ``(back (K,) bool, number of frames swapped)``."""
    n_swapped = 0
    back = np.zeros(phi.size, dtype=bool)
    if model.swap_view_angle_deg > 0:
        back = phi > model.swap_view_angle_deg * DEG
        n_swapped = int(back.sum())
        if n_swapped:
            perm = [TRUTH_JOINTS.index(_mirror(j)) for j in TRUTH_JOINTS]
            cam_xyz[back] = cam_xyz[back][:, perm]
            state_c[back] = state_c[back][:, perm]
    return back, n_swapped


def _apply_swaps(cam_xyz: np.ndarray, state_c: np.ndarray,
                 episodes: list[tuple[int, int, str]]) -> int:
    """Swap the left and right chain of each side-view episode ``(first, end, kind)`` in place
    in ``cam_xyz`` ``(K, 24, 3)``, flagging both Tracked in ``state_c`` ``(K, 24)`` as the SDK
    does; returns the number of frames swapped."""
    n_swapped = 0
    for a, b, kind in episodes:
        left, right = _SWAP_INDEX[kind]
        cam_xyz[a:b, left], cam_xyz[a:b, right] = (cam_xyz[a:b, right].copy(),
                                                   cam_xyz[a:b, left].copy())
        state_c[a:b, left] = 2               # flagged Tracked, as the SDK does
        state_c[a:b, right] = 2
        n_swapped += b - a
    return n_swapped


def _layout_state(state_c: np.ndarray, layout: JointLayout, model: SensorModel) -> np.ndarray:
    """``(K, J)`` int8 tracking state in the layout's joint order from the canonical
    ``state_c`` ``(K, 24)`` (the SDK joints without a canonical name take their neighbour's);
    all -1 for a sensor model without state."""
    n = state_c.shape[0]
    if not model.has_state:
        return np.full((n, layout.n_joints), -1, dtype=np.int8)
    state = np.full((n, layout.n_joints), 2, dtype=np.int8)
    for cj, name in enumerate(TRUTH_JOINTS):
        idx = layout.canonical_index(name)
        if idx is not None:
            state[:, idx] = state_c[:, cj]
    for sdk, src in _EXTRA_STATE.items():
        if sdk in layout.joints:
            state[:, layout.joints.index(sdk)] = state_c[:, TRUTH_JOINTS.index(src)]
    return state


def _clock_and_losses(rng: np.random.Generator, seed: int, trial_id: str, cam: CameraPose,
                      instants: np.ndarray, model: SensorModel, *, rate_hz: float,
                      offset_s: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Camera clock and lost frames: ``(stamps (K',) s on the camera clock, keep (K,) bool
    frames kept, number of frames dropped by a loss burst that the isolated losses spared)``.
    Stamps are the ``instants`` ``(K,)`` plus ``offset_s`` and jitter, made monotonic; the
    first and last frames are always kept."""
    n = instants.size
    jitter = rng.standard_normal(n) * model.clock_jitter_sd_s
    stamps = instants + offset_s + jitter
    keep = rng.random(n) >= model.frame_loss_probability
    n_burst = 0
    if model.loss_burst_rate_per_min > 0:
        burst = loss_bursts(stream(seed, "camera-bursts", cam.id, trial_id), n, rate_hz,
                            model.loss_burst_rate_per_min, model.loss_burst_s)
        n_burst = int((burst & keep).sum())
        keep &= ~burst
    keep[0] = keep[-1] = True
    stamps = stamps[keep]
    bad = np.diff(stamps) <= 0
    if bad.any():   # jitter can never reorder frames: a camera's clock is monotonic
        stamps = np.maximum.accumulate(stamps + np.arange(stamps.size) * 1e-7)
    return stamps, keep, n_burst


_PELVIS = ("spine_base", "hip_l", "hip_r")
_SWAP_CHAINS = {"leg": ("hip", "knee", "ankle", "foot"),
                "arm": ("shoulder", "elbow", "wrist", "hand")}
_SWAP_INDEX = {k: ([TRUTH_JOINTS.index(f"{j}_l") for j in js],
                   [TRUTH_JOINTS.index(f"{j}_r") for j in js]) for k, js in _SWAP_CHAINS.items()}


def _bias_frame(model: SensorModel, pose: Pose, cam: CameraPose, joint: str) -> np.ndarray:
    """``(N, 3, 3)`` or ``(3, 3)``: the frame a joint's bias direction is fixed in."""
    if model.bias_frame == "segment":
        return pose.frames[_SEG_OF[joint]]
    if model.bias_frame == "body":
        return pose.frames["pelvis"]
    if model.bias_frame == "camera":
        return np.broadcast_to(cam.rotation, (pose.time_s.size, 3, 3))
    return np.broadcast_to(np.eye(3), (pose.time_s.size, 3, 3))     # world (lab) axes


def outside_fov(cam: CameraPose, points_lab: np.ndarray, fov_deg: tuple[float, float]
                ) -> np.ndarray:
    """``(N, J)`` bool: the point lies outside the camera's horizontal x vertical field of
    view (full angles, degrees), or behind it."""
    p = cam.to_camera(points_lab)       # every shipped layout's 3rd axis is the depth
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.abs(np.arctan2(p[..., 0], p[..., 2]))
        v = np.abs(np.arctan2(p[..., 1], p[..., 2]))
    return (p[..., 2] <= 0) | (h > fov_deg[0] / 2 * DEG) | (v > fov_deg[1] / 2 * DEG)


def swap_episodes(rng: np.random.Generator, phi: np.ndarray, excluded: np.ndarray,
                  model: SensorModel, rate_hz: float) -> list[tuple[int, int, str]]:
    """Side-view left/right swaps of a leg or an arm chain: ``(first, end, kind)`` frame
    ranges. Episodes start as a Poisson process of rate ``swap_rate_per_min`` times the
    view factor ``clip((|sin phi| - sin m) / (1 - sin m), 0, 1)`` (m = swap_min_view_deg:
    none facing the camera, the full rate side on), last U(swap_duration_s), never overlap
    and never start while the whole body is mirrored (seen from behind)."""
    n = phi.size
    s0 = np.sin(model.swap_min_view_deg * DEG)
    factor = np.clip((np.abs(np.sin(phi)) - s0) / max(1.0 - s0, 1e-9), 0.0, 1.0)
    p = model.swap_rate_per_min / 60.0 / rate_hz * factor
    u = rng.random(n)
    kinds = rng.random(n)
    durs = rng.uniform(*model.swap_duration_s, n)
    out: list[tuple[int, int, str]] = []
    k = 0
    while k < n:
        if u[k] < p[k] and not excluded[k]:
            end = min(n, k + max(1, int(round(durs[k] * rate_hz))))
            out.append((k, end, "leg" if kinds[k] < model.swap_leg_fraction else "arm"))
            k = end + 1
        else:
            k += 1
    return out


def loss_bursts(rng: np.random.Generator, n: int, rate_hz: float, rate_per_min: float,
                duration_s: tuple[float, float]) -> np.ndarray:
    """``(n,)`` bool: frames lost in bursts (Poisson starts, U(duration_s) lengths)."""
    starts = rng.random(n) < rate_per_min / 60.0 / rate_hz
    durs = rng.uniform(*duration_s, n)
    lost = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(starts):
        lost[k:k + max(1, int(round(durs[k] * rate_hz)))] = True
    return lost


def _mirror(name: str) -> str:
    if name.endswith("_l"):
        return name[:-2] + "_r"
    if name.endswith("_r"):
        return name[:-2] + "_l"
    return name


_EXTRA_STATE = {"HandTipLeft": "hand_l", "ThumbLeft": "hand_l", "HandTipRight": "hand_r",
                "ThumbRight": "hand_r", "NOSE": "head", "EYE_LEFT": "head", "EAR_LEFT": "head",
                "EYE_RIGHT": "head", "EAR_RIGHT": "head"}


def _to_layout(cam_xyz: np.ndarray, layout: JointLayout, cam: CameraPose, pose: Pose
               ) -> np.ndarray:
    """Canonical camera-frame joints -> the layout's joint order, deriving the SDK joints that
    have no canonical name (hand tips, thumbs, face points) from the estimated neighbours."""
    n = cam_xyz.shape[0]
    out = np.full((n, layout.n_joints, 3), np.nan)
    for cj, name in enumerate(TRUTH_JOINTS):
        idx = layout.canonical_index(name)
        if idx is not None:
            out[:, idx] = cam_xyz[:, cj]

    def c(name: str) -> np.ndarray:
        return cam_xyz[:, TRUTH_JOINTS.index(name)]

    head_rot = np.einsum("ji,njk->nik", cam.rotation, pose.frames["head"])  # head axes in cam
    extra: dict[str, np.ndarray] = {}
    for s, side in (("l", "Left"), ("r", "Right")):
        hand, wrist = c(f"hand_{s}"), c(f"wrist_{s}")
        extra[f"HandTip{side}"] = hand + 0.9 * (hand - wrist)
        extra[f"Thumb{side}"] = hand + 0.4 * (hand - wrist) + head_rot[:, :, 0] * 0.03
        lat = 1.0 if s == "l" else -1.0
        extra[f"EYE_{side.upper()}"] = c("head") + head_rot @ np.array([0.08, 0.032 * lat, 0.03])
        extra[f"EAR_{side.upper()}"] = c("head") + head_rot @ np.array([0.0, 0.075 * lat, 0.0])
    extra["NOSE"] = c("head") + head_rot @ np.array([0.10, 0.0, 0.0])
    for sdk, v in extra.items():
        if sdk in layout.joints:
            out[:, layout.joints.index(sdk)] = v
    return out
