"""Skin markers placed on the true skeleton by inverting the reference rules.

Each anatomical marker is placed so that the reference rules of :mod:`kinect_eval.reference.centres`
(Bell hip, Rab shoulder, medial/lateral midpoints, C7/CLAV neck, mean of the head markers,
TOE = foot) give back the true joint centre exactly; then a soft-tissue artefact is added
(a smooth low-pass random displacement of a few mm plus a slide proportional to the flexion
of the nearest joint), a small white measurement noise, and occasional short gaps (NaN).

Positions are metres in the lab frame, ``(N, M, 3)``; marker keys are the landmark keys of the
marker set (``asis_l`` ...), turned into the lab's labels by the caller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinect_eval.simulate.anthropometry import Subject
from kinect_eval.simulate.noise import lowpass_noise
from kinect_eval.simulate.truth import Pose, apply

__all__ = ["BELL_1990", "MarkerModel", "RAB_2002_FRACTION", "simulate_markers"]

# The published rules the simulator inverts to place markers, typed here from the publications
# and NOT imported from kinect_eval.reference.centres: tests/simulate/test_markers.py then checks
# the
# reference's rules against the literature (a wrong coefficient there fails the test).
#: Bell, Pedersen & Brand (1990), J Biomech 23(6):617-621, as in Plug-in Gait: from the
#: mid-ASIS point, the hip centre is 19 % posterior, 30 % inferior and 36 % lateral of the
#: inter-ASIS distance, in the pelvic frame.
BELL_1990 = {"posterior": -0.19, "inferior": -0.30, "lateral": 0.36}
#: Rab, Petuskey & Bagley (2002), Gait Posture 15(2):113-119: the shoulder centre lies 17 % of
#: the inter-acromion distance below each acromion, along the trunk axis.
RAB_2002_FRACTION = 0.17


@dataclass(frozen=True)
class MarkerModel:
    """Soft-tissue artefact and gaps (lengths in mm in the protocol, metres here)."""

    sta_sd_m: float = 0.0012          # per axis, smooth random part
    sta_tau_s: float = 0.4
    sta_slide_m_per_rad: float = 0.002  # slide along the segment per radian of flexion
    white_sd_m: float = 0.0002
    gap_rate_per_min: float = 0.4     # per marker
    gap_frames: tuple[int, int] = (2, 8)


def _segment_markers(pose: Pose, subject: Subject) -> dict[str, np.ndarray]:
    """Marker positions (no artefact) by landmark key, ``(N, 3)`` metres."""
    p, f = pose.points, pose.frames
    s = subject.scale
    out: dict[str, np.ndarray] = {}
    # pelvis (Bell frame: x anterior, y superior, z right)
    r_p = f["pelvis"]
    x, y, z = r_p[:, :, 0], r_p[:, :, 2], -r_p[:, :, 1]
    hl, hr = p["hip_l"], p["hip_r"]
    d = np.linalg.norm(hr - hl, axis=1, keepdims=True) / (2 * BELL_1990["lateral"])
    zz = (hr - hl) / np.linalg.norm(hr - hl, axis=1, keepdims=True)
    mid_hip = 0.5 * (hl + hr)
    # hip = midASIS + d (BP x + BI y) +- d BL z  =>  midASIS = mid_hip - d (BP x + BI y)
    mid_asis = mid_hip - d * (BELL_1990["posterior"] * x + BELL_1990["inferior"] * y)
    out["asis_l"] = mid_asis - 0.5 * d * zz
    out["asis_r"] = mid_asis + 0.5 * d * zz
    depth = subject.lengths["pelvis_depth"]
    mid_psis = mid_asis - depth * x
    out["psis_l"] = mid_psis - 0.045 * s * zz
    out["psis_r"] = mid_psis + 0.045 * s * zz
    del y, z
    # trunk: neck = mid(C7, CLAV); v = unit(mid(C7,CLAV) - mid(T10,STRN)) = thorax z
    r_th = f["thorax"]
    neck = p["neck"]
    half = apply(r_th, np.array([0.065, 0.0, -0.030]) * s)
    out["c7"], out["clav"] = neck - half, neck + half
    v = r_th[:, :, 2]
    m2 = neck - 0.12 * subject.stature_m * v
    half2 = apply(r_th, np.array([0.080, 0.0, 0.0]) * s)
    out["t10"], out["strn"] = m2 - half2, m2 + half2
    out["back"] = neck + apply(r_th, np.array([-0.09, -0.10, -0.11]) * s)
    # acromions: shoulder = acromion - 0.17 |RSHO - LSHO| v, and RSHO - LSHO = sh_r - sh_l
    w = np.linalg.norm(p["shoulder_r"] - p["shoulder_l"], axis=1, keepdims=True)
    out["acromion_l"] = p["shoulder_l"] + RAB_2002_FRACTION * w * v
    out["acromion_r"] = p["shoulder_r"] + RAB_2002_FRACTION * w * v
    # head: the mean of the four = head centre
    r_h = f["head"]
    for key, off in (("head_front_l", (0.08, 0.055, 0.03)), ("head_front_r", (0.08, -0.055, 0.03)),
                     ("head_back_l", (-0.08, 0.055, -0.03)),
                     ("head_back_r", (-0.08, -0.055, -0.03))):
        out[key] = p["head"] + apply(r_h, np.array(off) * s)
    meas = subject.measurements_mm()
    for side, sg in (("l", -1.0), ("r", 1.0)):
        lat = -sg  # local +y is the left: lateral is +y on the left, -y on the right
        # elbow: lateral / medial epicondyles along the humerus y axis
        r_hu = f[f"humerus_{side}"]
        e = 0.5 * meas["elbow_width_mm"] / 1000.0
        ax = r_hu[:, :, 1] * lat
        out[f"elbow_lat_{side}"] = p[f"elbow_{side}"] + e * ax
        out[f"elbow_med_{side}"] = p[f"elbow_{side}"] - e * ax
        # wrist: radial / ulnar styloids along the (pronated) forearm y axis
        r_fa = f[f"forearm_{side}"]
        ww = 0.5 * meas["wrist_width_mm"] / 1000.0
        ax = r_fa[:, :, 1] * lat
        out[f"wrist_radial_{side}"] = p[f"wrist_{side}"] + ww * ax
        out[f"wrist_ulnar_{side}"] = p[f"wrist_{side}"] - ww * ax
        out[f"upper_arm_{side}"] = (0.45 * p[f"shoulder_{side}"] + 0.55 * p[f"elbow_{side}"]
                                    + apply(r_hu, np.array([-0.01, 0.045 * lat, 0.0]) * s))
        out[f"forearm_{side}"] = (0.5 * p[f"elbow_{side}"] + 0.5 * p[f"wrist_{side}"]
                                  + apply(r_fa, np.array([-0.035, 0.0, 0.0]) * s))
        out[f"finger_{side}"] = p[f"wrist_{side}"] + apply(
            r_fa, np.array([-0.02, 0.0, -0.45 * subject.lengths["hand"]]))
        # knee: epicondyles along the thigh y axis; ankle: malleoli along the shank y axis
        r_t = f[f"thigh_{side}"]
        k = 0.5 * meas["knee_width_mm"] / 1000.0
        ax = r_t[:, :, 1] * lat
        out[f"knee_lat_{side}"] = p[f"knee_{side}"] + k * ax
        out[f"knee_med_{side}"] = p[f"knee_{side}"] - k * ax
        r_s = f[f"shank_{side}"]
        a = 0.5 * meas["ankle_width_mm"] / 1000.0
        ax = r_s[:, :, 1] * lat
        ax2 = r_s[:, :, 0] * 0.25 * lat * (-1.0)   # malleolar axis ~15 deg externally rotated
        axis = ax + ax2
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        out[f"ankle_lat_{side}"] = p[f"ankle_{side}"] + a * axis
        out[f"ankle_med_{side}"] = p[f"ankle_{side}"] - a * axis
        out[f"thigh_{side}"] = (0.5 * p[f"hip_{side}"] + 0.5 * p[f"knee_{side}"]
                                + apply(r_t, np.array([0.0, 0.075 * lat, 0.0]) * s))
        out[f"tibia_{side}"] = (0.5 * p[f"knee_{side}"] + 0.5 * p[f"ankle_{side}"]
                                + apply(r_s, np.array([0.01, 0.05 * lat, 0.0]) * s))
        out[f"toe_{side}"] = p[f"foot_{side}"]
        out[f"heel_{side}"] = p[f"heel_{side}"]
    return out


#: markers that slide with the flexion of a joint: landmark prefix -> (channel, segment axis)
_SLIDE = {
    "knee_lat": ("knee", "thigh"), "knee_med": ("knee", "thigh"),
    "elbow_lat": ("elbow", "humerus"), "elbow_med": ("elbow", "humerus"),
    "thigh": ("knee", "thigh"), "tibia": ("knee", "shank"),
}


def simulate_markers(
    pose: Pose,
    subject: Subject,
    keys: list[str],
    model: MarkerModel,
    rate_hz: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Marker trajectories ``(N, M, 3)`` metres for the landmark ``keys`` at the pose's instants
    (regularly sampled at ``rate_hz``): exact placement + soft-tissue artefact + noise + gaps."""
    base = _segment_markers(pose, subject)
    missing = [k for k in keys if k not in base]
    if missing:
        raise ValueError(f"the simulator cannot place landmarks {missing}")
    n = pose.time_s.size
    m = len(keys)
    pos = np.stack([base[k] for k in keys], axis=1)
    sta = lowpass_noise(rng, (n, m, 3), model.sta_tau_s * rate_hz) * model.sta_sd_m
    pos = pos + sta
    for j, k in enumerate(keys):
        for pre, (chan, seg) in _SLIDE.items():
            if k.startswith(pre):
                side = k[-1]
                ang = pose.channels[f"{chan}_{side}"]
                axis = pose.frames[f"{seg}_{side}"][:, :, 2]
                pos[:, j] += (model.sta_slide_m_per_rad * ang)[:, None] * axis
    pos = pos + rng.standard_normal(pos.shape) * model.white_sd_m
    dur_min = n / rate_hz / 60.0
    for j in range(m):
        for _ in range(int(rng.poisson(model.gap_rate_per_min * dur_min))):
            ln = int(rng.integers(model.gap_frames[0], model.gap_frames[1] + 1))
            start = int(rng.integers(0, max(1, n - ln)))
            pos[start:start + ln, j] = np.nan
    return pos
