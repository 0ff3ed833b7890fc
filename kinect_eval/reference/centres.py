"""Reference joint centres from optical markers: the study's ground truth (paper §2.1).

Colombel et al. (2020) compute the 15 retained joint centres from 39 Plug-in Gait markers plus
medial markers at the elbows, knees and ankles: midpoints of medial and lateral markers for the
elbows, wrists, knees and ankles, Bell's regression for the hips, and an offset below the
acromion along the trunk axis for the shoulders. This module implements exactly those rules,
plus the joints the Kinect also reports (neck, spine base, head, foot) placed where the Kinect
places them, and a Plug-in Gait style fallback for recordings without medial markers.

Every rule is a pure function on ``(N, 3)`` arrays in metres (time first, any right-handed lab
frame); a NaN input sample gives a NaN output sample in that frame and no other, so a joint
centre is NaN exactly in the frames where a marker it needs is missing.

Which label carries which anatomical landmark is data (:class:`MarkerSet`, read from
``protocols/markersets/<name>.toml`` by :func:`kinect_eval.reference.markersets.load_marker_set`).

The pelvic frame (used by both hip rules), from Bell et al. 1990 / ISB (Wu et al. 2002):
origin mid-ASIS; ``z = unit(RASI - LASI)`` (to the right); ``x`` = unit component of
``(mid-ASIS - mid-PSIS)`` orthogonal to ``z`` (anterior; ``mid-PSIS`` is the sacrum marker when
the set has one sacrum marker instead of two PSIS markers); ``y = z × x`` (superior).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kinect_eval.errors import KinectEvalError, MarkerSetError
from kinect_eval.recordings import JointCentres, MarkerRecording
from kinect_eval.reference.gaps import fill_gaps

__all__ = ["BELL_INFERIOR", "BELL_LATERAL", "BELL_POSTERIOR", "DEFAULT_MEASUREMENTS_MM",
    "ELBOW_MIN_SINE", "HIP_METHODS", "LANDMARKS", "MarkerSet", "RAB_FRACTION", "REFERENCE_JOINTS",
    "ankle_no_medial", "chord_joint_centre", "elbow_no_medial", "foot", "head", "hip_bell",
    "hip_harrington", "knee_no_medial", "midpoint", "neck", "pelvic_frame",
    "plugin_gait_offset_m", "reference_joint_centres", "shoulder_rab", "spine_base"]

#: The joint centres :func:`reference_joint_centres` returns, in this order.
REFERENCE_JOINTS: tuple[str, ...] = (
    "spine_base", "neck", "head",
    "shoulder_l", "shoulder_r", "elbow_l", "elbow_r", "wrist_l", "wrist_r",
    "hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r", "foot_l", "foot_r",
)

#: Anatomical landmarks a marker set may map to labels. The first block is the shared contract;
#: the second holds the Plug-in Gait wands and other markers (only ``thigh_*`` and ``tibia_*``
#: are used: by the no-medial knee and ankle fallback).
LANDMARKS: tuple[str, ...] = (
    "asis_l", "asis_r", "psis_l", "psis_r", "sacrum",
    "acromion_l", "acromion_r",
    "elbow_lat_l", "elbow_lat_r", "elbow_med_l", "elbow_med_r",
    "wrist_radial_l", "wrist_radial_r", "wrist_ulnar_l", "wrist_ulnar_r",
    "knee_lat_l", "knee_lat_r", "knee_med_l", "knee_med_r",
    "ankle_lat_l", "ankle_lat_r", "ankle_med_l", "ankle_med_r",
    "heel_l", "heel_r", "toe_l", "toe_r",
    "c7", "clav", "strn", "t10",
    "head_front_l", "head_front_r", "head_back_l", "head_back_r",
    # Plug-in Gait wands and the rest of the 39 (not used by the rules except thigh/tibia)
    "thigh_l", "thigh_r", "tibia_l", "tibia_r",
    "upper_arm_l", "upper_arm_r", "forearm_l", "forearm_r",
    "finger_l", "finger_r", "back",
)

#: Bell et al. 1990 coefficients (fractions of the inter-ASIS distance), pelvic frame.
BELL_POSTERIOR = -0.19
BELL_INFERIOR = -0.30
BELL_LATERAL = 0.36

#: Rab et al. 2002: shoulder centre 17 % of the bi-acromial distance below the acromion.
RAB_FRACTION = 0.17

#: Default subject measurements (millimetres) for the no-medial fallback, adult values.
DEFAULT_MEASUREMENTS_MM: dict[str, float] = {
    "marker_diameter_mm": 14.0,
    "elbow_width_mm": 70.0,
    "wrist_width_mm": 55.0,
    "knee_width_mm": 100.0,
    "ankle_width_mm": 70.0,
}

#: Below this sine of the angle at ELB between shoulder centre and wrist centre (3 degrees from
#: collinear) the arm plane is undefined and the no-medial elbow is NaN.
ELBOW_MIN_SINE = 0.05

HIP_METHODS = ("bell", "harrington")


# --------------------------------------------------------------------------------------------
# Marker sets
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerSet:
    """Which label a lab uses for each anatomical landmark.

    Attributes
    ----------
    name : the set's name (file stem for a shipped set).
    labels : landmark key (of :data:`LANDMARKS`) -> marker label. A landmark may be absent
        (medial markers in plain Plug-in Gait, PSIS markers in a sacrum set, a whole side or
        half of the body): each joint centre is computed when its rule's landmarks are there
        and is absent (NaN, with a note) otherwise.
    description : free text.
    source : the file it was read from, or None.
    virtual : landmark key -> marker labels whose mean is that landmark (a virtual landmark,
        e.g. the toe as the midpoint of the first and fifth metatarsal heads); a landmark is
        either a label or virtual, not both.

    A pelvis, when the set has one, needs both ASIS and both PSIS or the sacrum (with both,
    the two PSIS are used); sides come in pairs only where a rule needs both (ASIS, PSIS).
    """

    name: str
    labels: Mapping[str, str]
    description: str = ""
    source: Path | None = None
    virtual: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = f"marker set {self.name!r}" + (f" ({self.source})" if self.source else "")
        unknown = [k for k in (*self.labels, *self.virtual) if k not in LANDMARKS]
        if unknown:
            raise MarkerSetError(
                f"{where}: unknown landmark(s) {', '.join(map(repr, unknown))}; "
                f"known landmarks: {', '.join(LANDMARKS)}"
            )
        for k, v in self.labels.items():
            if not isinstance(v, str) or not v.strip():
                raise MarkerSetError(f"{where}: landmark {k!r} needs a non-empty label string")
        for k, labs in self.virtual.items():
            if k in self.labels:
                raise MarkerSetError(f"{where}: landmark {k!r} is both a label and virtual")
            if (isinstance(labs, str) or not labs
                    or not all(isinstance(v, str) and v.strip() for v in labs)):
                raise MarkerSetError(f"{where}: virtual landmark {k!r} needs a list of one or "
                                     f"more marker labels (their mean is the landmark)")
        seen: dict[str, str] = {}
        for k, v in self.labels.items():
            if v in seen:
                raise MarkerSetError(
                    f"{where}: label {v!r} is given to both {seen[v]!r} and {k!r}"
                )
            seen[v] = k
        for a, b in (("asis_l", "asis_r"), ("psis_l", "psis_r")):
            if self.has(a) != self.has(b):
                raise MarkerSetError(f"{where}: {a!r} and {b!r} go together (one is missing)")
        for joint in ("elbow", "knee", "ankle"):
            for side in ("l", "r"):
                if self.has(f"{joint}_med_{side}") and not self.has(f"{joint}_lat_{side}"):
                    raise MarkerSetError(
                        f"{where}: a medial {joint} marker ({joint}_med_{side}) without the "
                        f"lateral one ({joint}_lat_{side}): the centre is their midpoint")
        if self.has("psis_l") or self.has("sacrum"):
            if not self.has("asis_l"):
                raise MarkerSetError(f"{where}: the pelvis needs 'asis_l' and 'asis_r'")
        if self.has_pelvis is False and self.has("asis_l"):
            raise MarkerSetError(
                f"{where}: the pelvis needs 'psis_l' and 'psis_r', or 'sacrum'"
            )

    # -- queries ------------------------------------------------------------------------------
    def has(self, landmark: str) -> bool:
        return landmark in self.labels or landmark in self.virtual

    def label(self, landmark: str) -> str:
        """The label of ``landmark``; MarkerSetError when the set does not define it."""
        try:
            return self.labels[landmark]
        except KeyError:
            raise MarkerSetError(
                f"marker set {self.name!r} defines no label for landmark {landmark!r}"
            ) from None

    def labels_of(self, landmark: str) -> tuple[str, ...]:
        """The marker labels ``landmark`` is made of: its label, or a virtual one's labels."""
        if landmark in self.virtual:
            return tuple(self.virtual[landmark])
        return (self.label(landmark),)

    @property
    def has_pelvis(self) -> bool:
        """Both ASIS, and both PSIS or the sacrum: the hip rules' landmarks."""
        return self.has("asis_l") and self.has("asis_r") and (self.has_psis or self.has_sacrum)

    @property
    def has_psis(self) -> bool:
        return self.has("psis_l") and self.has("psis_r")

    @property
    def has_sacrum(self) -> bool:
        return self.has("sacrum")

    def has_medial_for(self, joint: str, side: str | None = None) -> bool:
        """True when ``joint`` (``"elbow"``, ``"knee"``, ``"ankle"``) has a medial marker on
        ``side`` (``"l"``/``"r"``), or on both sides when ``side`` is None."""
        sides = ("l", "r") if side is None else (side,)
        return all(self.has(f"{joint}_med_{s}") for s in sides)

    @property
    def has_medial(self) -> bool:
        """True when elbows, knees and ankles all have medial markers (the study's set)."""
        return all(self.has_medial_for(j) for j in ("elbow", "knee", "ankle"))

    @property
    def missing_medial(self) -> tuple[str, ...]:
        """The joints among elbow/knee/ankle with a lateral marker but no medial one on some
        side (their centre there is the Plug-in Gait-style approximation)."""
        return tuple(j for j in ("elbow", "knee", "ankle")
                     if any(self.has(f"{j}_lat_{s}") and not self.has(f"{j}_med_{s}")
                            for s in ("l", "r")))

    def required_landmarks(self) -> tuple[str, ...]:
        """Landmarks the rules use with this set, in :data:`LANDMARKS` order."""
        need: set[str] = set()
        if self.has_pelvis:
            need |= {"asis_l", "asis_r"}
            need |= {"psis_l", "psis_r"} if self.has_psis else {"sacrum"}
        optional = {
            "acromion_l", "acromion_r", "c7", "clav", "strn", "t10",
            "wrist_radial_l", "wrist_radial_r", "wrist_ulnar_l", "wrist_ulnar_r",
            "toe_l", "toe_r", "head_front_l", "head_front_r", "head_back_l", "head_back_r",
        }
        for s in ("l", "r"):
            for j in ("elbow", "knee", "ankle"):
                optional.add(f"{j}_lat_{s}")
                if self.has_medial_for(j, s):
                    optional.add(f"{j}_med_{s}")
            if not self.has_medial_for("knee", s):
                optional.add(f"thigh_{s}")
            if not self.has_medial_for("ankle", s):
                optional.add(f"tibia_{s}")
        need |= {k for k in optional if self.has(k)}
        return tuple(k for k in LANDMARKS if k in need)

    def required_labels(self) -> tuple[str, ...]:
        """Labels a recording must hold for the rules (those of :meth:`required_landmarks`,
        a virtual landmark's labels each)."""
        out: list[str] = []
        for k in self.required_landmarks():
            out.extend(lab for lab in self.labels_of(k) if lab not in out)
        return tuple(out)

    def check(self, markers: MarkerRecording) -> None:
        """Raise :class:`MarkerSetError` when ``markers`` lacks a label this set needs.

        The message names each landmark, the label it looked for (with close matches), and the
        labels the recording has.
        """
        have = tuple(markers.labels)
        missing = [(k, lab) for k in self.required_landmarks() for lab in self.labels_of(k)
                   if lab not in have]
        if not missing:
            return
        src = str(markers.source) if markers.source is not None else "the recording"
        parts = []
        for k, lab in missing:
            close = difflib.get_close_matches(lab, have, n=2, cutoff=0.6)
            hint = f" (close: {', '.join(close)})" if close else ""
            parts.append(f"landmark {k!r} looks for label {lab!r}{hint}")
        raise MarkerSetError(
            f"marker set {self.name!r} does not fit {src}: " + "; ".join(parts)
            + f"; the file has {len(have)} labels: {', '.join(have) or '(none)'}"
        )


# --------------------------------------------------------------------------------------------
# Small vector helpers on (N, 3) arrays
# --------------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    """Row-wise unit vectors of ``(N, 3)``; NaN rows where the norm is zero or NaN."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = v / n
    out[~(n[..., 0] > 0)] = np.nan
    return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def _norm(a: np.ndarray) -> np.ndarray:
    return np.linalg.norm(a, axis=-1)


def midpoint(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(a + b) / 2`` of two ``(N, 3)`` trajectories.

    Used, as in Colombel et al. 2020 §2.1, for the elbow (lateral and medial humeral
    epicondyles, ELB/ELM), the wrist (radial and ulnar styloid markers, WRA/WRB), the knee
    (lateral and medial femoral epicondyles, KNE/KNM) and the ankle (lateral and medial
    malleoli, ANK/MED): the joint's flexion axis passes close to both landmarks, and its centre
    is taken halfway between them.
    """
    return 0.5 * (np.asarray(a, dtype=float) + np.asarray(b, dtype=float))


def pelvic_frame(
    asis_l: np.ndarray, asis_r: np.ndarray, psis_mid: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pelvic frame of Bell et al. 1990 (module docstring), per frame.

    Parameters: ``(N, 3)`` metres; ``psis_mid`` is mid(LPSI, RPSI) or the sacrum marker.
    Returns ``(origin, x, y, z)``, each ``(N, 3)``: mid-ASIS and the anterior, superior and
    right unit axes.
    """
    origin = midpoint(asis_l, asis_r)
    z = _unit(np.asarray(asis_r, dtype=float) - asis_l)
    back_to_front = origin - psis_mid
    x = _unit(back_to_front - _dot(back_to_front, z)[:, None] * z)
    y = np.cross(z, x)
    return origin, x, y, z


def hip_bell(
    asis_l: np.ndarray, asis_r: np.ndarray, psis_mid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Hip joint centres by Bell, Pedersen & Brand (1990), J Biomech 23(6):617-621.

    In the pelvic frame (origin mid-ASIS, ``x`` anterior, ``y`` superior, ``z`` right):
    ``hip = mid-ASIS + d * (-0.19 x - 0.30 y ± 0.36 z)`` with ``d = |RASI - LASI|`` and ``+``
    for the right hip: 19 % of the inter-ASIS distance posterior, 30 % inferior and 36 % lateral.
    (Some open implementations use -0.19 for the inferior term by a copy error; the published
    inferior coefficient is 0.30.) This is the rule of Colombel et al. 2020 §2.1.

    Parameters: ``(N, 3)`` metres. Returns ``(hip_l, hip_r)``, ``(N, 3)`` metres.
    """
    origin, x, y, z = pelvic_frame(asis_l, asis_r, psis_mid)
    d = _norm(np.asarray(asis_r, dtype=float) - asis_l)[:, None]
    base = origin + d * (BELL_POSTERIOR * x + BELL_INFERIOR * y)
    lateral = d * BELL_LATERAL * z
    return base - lateral, base + lateral


def hip_harrington(
    asis_l: np.ndarray, asis_r: np.ndarray, psis_mid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Hip joint centres by Harrington et al. (2007), J Biomech 40(3):595-602.

    The regression on pelvic width and depth only (MRI of adults and children), published in
    millimetres, in the pelvic frame (origin mid-ASIS, ``x`` anterior, ``y`` superior,
    ``z`` right)::

        x = -0.24 PD - 9.9 mm,   y = -0.30 PW - 10.9 mm,   z = ±(0.33 PW + 7.3 mm)

    ``PW`` is the inter-ASIS distance, ``PD`` the distance from mid-ASIS to mid-PSIS (or to
    the sacrum marker), ``+`` for the right hip. The constants are converted to metres here.

    Parameters: ``(N, 3)`` metres. Returns ``(hip_l, hip_r)``, ``(N, 3)`` metres.
    """
    origin, x, y, z = pelvic_frame(asis_l, asis_r, psis_mid)
    pw = _norm(np.asarray(asis_r, dtype=float) - asis_l)[:, None]
    pd = _norm(origin - psis_mid)[:, None]
    base = origin + (-0.24 * pd - 0.0099) * x + (-0.30 * pw - 0.0109) * y
    lateral = (0.33 * pw + 0.0073) * z
    return base - lateral, base + lateral


def shoulder_rab(
    acromion_l: np.ndarray,
    acromion_r: np.ndarray,
    c7: np.ndarray,
    clav: np.ndarray,
    t10: np.ndarray,
    strn: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Shoulder (glenohumeral) centres by Rab, Petuskey & Bagley (2002), Gait Posture 15:113.

    The trunk's vertical axis is ``v = unit(mid(C7, CLAV) - mid(T10, STRN))``; each shoulder
    centre lies below its acromion marker along it by 17 % of the bi-acromial distance:
    ``shoulder = acromion - 0.17 |RSHO - LSHO| v`` (Colombel et al. 2020 §2.1: "an offset under
    the acromion markers along the vertical axis defined by the trunk segment").

    Parameters: ``(N, 3)`` metres. Returns ``(shoulder_l, shoulder_r)``, ``(N, 3)`` metres.
    """
    v = _unit(midpoint(c7, clav) - midpoint(t10, strn))
    drop = RAB_FRACTION * _norm(np.asarray(acromion_r, dtype=float) - acromion_l)[:, None] * v
    return acromion_l - drop, acromion_r - drop


def shoulder_one_acromion(
    acromion: np.ndarray,
    c7: np.ndarray,
    clav: np.ndarray,
    t10: np.ndarray,
    strn: np.ndarray,
) -> np.ndarray:
    """A shoulder centre from one acromion marker and the trunk (a unilateral set).

    Rab's rule (:func:`shoulder_rab`) needs the bi-acromial distance; with one acromion it is
    taken as twice that acromion's distance from the trunk's vertical axis (the line through
    ``mid(C7, CLAV)`` along ``v = unit(mid(C7, CLAV) - mid(T10, STRN))``), i.e. the acromia
    are assumed symmetric about the trunk axis. Then ``shoulder = acromion - 0.17 w v``
    (Rab, Petuskey & Bagley 2002): for a symmetric trunk this is exactly Rab's centre (tested).
    Parameters ``(N, 3)`` metres; returns ``(N, 3)`` metres.
    """
    top = midpoint(c7, clav)
    v = _unit(top - midpoint(t10, strn))
    rel = np.asarray(acromion, dtype=float) - top
    radial = rel - _dot(rel, v)[:, None] * v
    width = 2.0 * _norm(radial)
    return acromion - RAB_FRACTION * width[:, None] * v


def neck(c7: np.ndarray, clav: np.ndarray) -> np.ndarray:
    """Neck = mid(C7, CLAV), ``(N, 3)`` metres.

    The Kinect "Neck" joint sits at the base of the neck, on the cervico-thoracic junction
    between the back of the neck and the top of the sternum; the midpoint of the C7 spinous
    process and the jugular notch (CLAV) is that point on the trunk's axis (it is also the
    top of the trunk axis used by :func:`shoulder_rab`).
    """
    return midpoint(c7, clav)


def spine_base(hip_l: np.ndarray, hip_r: np.ndarray) -> np.ndarray:
    """Spine base = mid(hip_l, hip_r), ``(N, 3)`` metres.

    The Kinect "SpineBase" joint is the pelvis centre between its two hip joints (the SDK's
    hips hang symmetrically off it, and the paper's body frame, §2.4, has its origin there
    with its x axis from the right to the left hip); the midpoint of the two hip centres is
    that point, and it makes the paper's ``hip`` segment (spine base to hip) half the
    inter-hip distance, as in the Kinect skeleton.
    """
    return midpoint(hip_l, hip_r)


def head(
    front_l: np.ndarray, front_r: np.ndarray, back_l: np.ndarray, back_r: np.ndarray
) -> np.ndarray:
    """Head = mean of LFHD, RFHD, LBHD, RBHD, ``(N, 3)`` metres.

    The four Plug-in Gait head markers sit on a band around the skull at the temples and the
    back of the head; their centroid is inside the skull at about the level of the
    temples, where the Kinect "Head" joint (centre of the head) is placed.
    """
    return 0.25 * (
        np.asarray(front_l, dtype=float) + front_r + np.asarray(back_l, dtype=float) + back_r
    )


def foot(toe: np.ndarray) -> np.ndarray:
    """Foot = the TOE marker, ``(N, 3)`` metres.

    Plug-in Gait places TOE on the second metatarsal head, on the forefoot; the Kinect
    "Foot" joint is also on the forefoot (the tip of the SDK's foot segment that starts at the
    ankle), so the paper's ``foot`` segment (ankle to foot) compares like with like.
    """
    return np.array(toe, dtype=float, copy=True)


# --------------------------------------------------------------------------------------------
# Plug-in Gait fallback without medial markers
# --------------------------------------------------------------------------------------------


def plugin_gait_offset_m(width_mm: float, marker_diameter_mm: float) -> float:
    """Distance from a lateral marker's centre to the joint centre, metres.

    Plug-in Gait: half the joint width (measured across the epicondyles or malleoli) plus the
    marker radius (the marker sits on the skin over the lateral landmark).
    """
    return (0.5 * float(width_mm) + 0.5 * float(marker_diameter_mm)) / 1000.0


def chord_joint_centre(
    proximal: np.ndarray, marker: np.ndarray, plane_point: np.ndarray, offset_m: float
) -> np.ndarray:
    """Plug-in Gait's "chord function" (Davis et al. 1991; Vicon Plug-in Gait), ``(N, 3)`` m.

    Finds ``J`` in the plane of ``proximal`` (the proximal joint centre), ``marker`` (the
    lateral marker) and ``plane_point`` (the segment's wand), at ``offset_m`` from the marker,
    with the angle ``proximal - J - marker`` a right angle (so the marker-to-centre line is
    perpendicular to the segment axis ``proximal -> J``), on the side of the line
    ``proximal -- marker`` opposite to ``plane_point``: the wand and the lateral marker are on
    the lateral side, the joint axis runs medially from the marker.

    With ``u = unit(proximal - marker)``, ``L = |proximal - marker|``, ``w`` the in-plane unit
    normal to ``u`` toward ``plane_point`` and ``cos a = offset / L``:
    ``J = marker + offset (cos a u - sin a w)``. NaN where the three points are collinear or
    ``L <= offset``.
    """
    p = np.asarray(proximal, dtype=float)
    m = np.asarray(marker, dtype=float)
    a = np.asarray(plane_point, dtype=float)
    d = p - m
    length = _norm(d)
    u = _unit(d)
    toward = a - m
    w = _unit(toward - _dot(toward, u)[:, None] * u)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = offset_m / length
        s = np.sqrt(np.where(c < 1.0, 1.0 - c * c, np.nan))
    return m + offset_m * (c[:, None] * u - s[:, None] * w)


def knee_no_medial(
    hip: np.ndarray, knee_lat: np.ndarray, thigh: np.ndarray, offset_m: float
) -> np.ndarray:
    """Knee centre without a medial marker (Plug-in Gait), ``(N, 3)`` metres.

    :func:`chord_joint_centre` with the hip centre, KNE and the thigh wand THI: the knee
    centre is ``offset_m`` (knee width / 2 + marker radius) from KNE, perpendicular to the
    thigh axis hip -> knee, in the plane of hip, KNE and THI, medial of KNE. That plane is
    Plug-in Gait's frontal plane of the thigh (THI is placed so that it contains the knee
    flexion axis), so the offset runs along the flexion axis, from the lateral epicondyle
    toward the medial one, which is where the midpoint of KNE and KNM would be.
    """
    return chord_joint_centre(hip, knee_lat, thigh, offset_m)


def ankle_no_medial(
    knee: np.ndarray, ankle_lat: np.ndarray, tibia: np.ndarray, offset_m: float
) -> np.ndarray:
    """Ankle centre without a medial marker (Plug-in Gait), ``(N, 3)`` metres.

    :func:`chord_joint_centre` with the knee centre, ANK and the tibia wand TIB: ``offset_m``
    (ankle width / 2 + marker radius) from ANK, perpendicular to the shank axis, in the plane
    of knee centre, ANK and TIB, medial of ANK (toward where the medial malleolus marker would
    be).
    """
    return chord_joint_centre(knee, ankle_lat, tibia, offset_m)


def elbow_no_medial(
    shoulder: np.ndarray, elbow_lat: np.ndarray, wrist: np.ndarray, offset_m: float, side: str
) -> np.ndarray:
    """Elbow centre without a medial marker (after Plug-in Gait), ``(N, 3)`` metres.

    The elbow's flexion axis is normal to the plane of the arm (shoulder centre, ELB, wrist
    centre). The medial direction along it is ``m = s unit((shoulder - ELB) × (wrist - ELB))``
    with ``s = +1`` for the right arm and ``-1`` for the left (elbow flexion brings the forearm
    anterior; in a right-handed lab frame ``up × forward`` points to the subject's left, medial
    for the right arm). The centre is the chord point: ``offset_m`` (elbow width / 2 + marker
    radius) from ELB, in the plane spanned by ``shoulder - ELB`` and ``m``, with a right angle
    ``shoulder - J - ELB``, on the medial side: ``J = ELB + offset (cos a u + sin a m)``,
    ``u = unit(shoulder - ELB)``, ``cos a = offset / |shoulder - ELB|``.

    This is Plug-in Gait's elbow (it reproduces Vicon's own elbow centres to 0.01 mm, see the
    tests). Like Plug-in Gait it is best with the elbow flexed: as the arm straightens the plane
    through the lateral marker tilts away from the flexion plane, and the offset turns from
    medial toward antero-posterior. NaN where shoulder centre, ELB and wrist centre are
    collinear (sine of the angle at ELB below :data:`ELBOW_MIN_SINE`): no plane there.
    """
    if side not in ("l", "r"):
        raise ValueError("side must be 'l' or 'r'")
    sgn = 1.0 if side == "r" else -1.0
    e = np.asarray(elbow_lat, dtype=float)
    up = np.asarray(shoulder, dtype=float) - e
    fore = np.asarray(wrist, dtype=float) - e
    normal = np.cross(up, fore)
    with np.errstate(invalid="ignore", divide="ignore"):
        sine = _norm(normal) / (_norm(up) * _norm(fore))
    m = sgn * _unit(normal)
    m[~(sine >= ELBOW_MIN_SINE)] = np.nan
    length = _norm(up)
    u = _unit(up)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = offset_m / length
        s = np.sqrt(np.where(c < 1.0, 1.0 - c * c, np.nan))
    return e + offset_m * (c[:, None] * u + s[:, None] * m)


# --------------------------------------------------------------------------------------------
# All joint centres of a recording
# --------------------------------------------------------------------------------------------


def _fallback_notes(marker_set: MarkerSet, meas: Mapping[str, float], defaulted: Sequence[str],
                    out: Mapping[str, np.ndarray], lm: Mapping[str, np.ndarray],
                    undefined: Mapping[str, list[str]]) -> list[str]:
    """Notes on the Plug-in Gait-style approximation used where a medial marker is missing
    (which joints, the widths and marker diameter, collinear-arm frames)."""
    notes: list[str] = []
    dia = meas["marker_diameter_mm"]
    missing_medial = marker_set.missing_medial
    if missing_medial:
        how = {
            "elbow": "elbow: normal to the arm plane (shoulder centre, ELB, wrist centre)",
            "knee": "knee: perpendicular to the thigh in the plane of hip centre, KNE and THI",
            "ankle": "ankle: perpendicular to the shank in the plane of knee centre, ANK and TIB",
        }
        widths = ", ".join(
            f"{j} width {meas[f'{j}_width_mm']:g} mm"
            + (" (default)" if f"{j}_width_mm" in defaulted else "")
            for j in missing_medial
        )
        notes.append(
            f"medial markers are missing for {', '.join(missing_medial)} in marker set "
            f"{marker_set.name!r}: those joint centres are approximated Plug-in Gait style, "
            "half the joint width plus the marker radius from the lateral marker toward the "
            f"joint axis ({'; '.join(how[j] for j in missing_medial)}); {widths}, marker "
            f"diameter {dia:g} mm"
            + (" (default)" if "marker_diameter_mm" in defaulted else "")
        )
        if "elbow" in missing_medial:
            for s in ("l", "r"):
                if marker_set.has_medial_for("elbow", s) or f"elbow_{s}" in undefined:
                    continue
                inputs_ok = (np.isfinite(out[f"shoulder_{s}"]).all(axis=1)
                             & np.isfinite(out[f"wrist_{s}"]).all(axis=1)
                             & (np.isfinite(lm[f"elbow_lat_{s}"]).all(axis=1)
                                if f"elbow_lat_{s}" in lm else False))
                straight = int(np.sum(inputs_ok & ~np.isfinite(out[f"elbow_{s}"]).all(axis=1)))
                if straight:
                    notes.append(
                        f"elbow_{s}: NaN in {straight} frame(s) where shoulder centre, "
                        "ELB and wrist centre are collinear (no arm plane without a medial "
                        "marker)"
                    )
    return notes


def _defined(undefined: Mapping[str, object], *joints: str) -> tuple[str, ...]:
    """For :func:`reference_joint_centres`'s ``need``: the joint centres among ``joints`` the
    set cannot define, named ``"<joint> centre"`` (so the note says what a fallback lacks)."""
    return tuple(f"{j} centre" for j in joints if j in undefined)


def _measurements_mm(
    measurements: Mapping[str, float] | None,
) -> tuple[dict[str, float], list[str]]:
    """Merge user measurements over the defaults; returns (values, keys taken from defaults)."""
    values = dict(DEFAULT_MEASUREMENTS_MM)
    given = dict(measurements or {})
    for k, v in given.items():
        if k not in DEFAULT_MEASUREMENTS_MM:
            continue  # other subject measurements are not used here
        try:
            fv = float(v)
        except (TypeError, ValueError):
            raise KinectEvalError(f"subject measurement {k} = {v!r} is not a number") from None
        if not (np.isfinite(fv) and fv > 0):
            raise KinectEvalError(f"subject measurement {k} = {v!r} must be a positive number (mm)")
        values[k] = fv
    defaulted = [k for k in DEFAULT_MEASUREMENTS_MM if k not in given]
    return values, defaulted


def _check_options(hip_method: str, fill_gaps_max_s: float) -> None:
    """:func:`reference_joint_centres`'s ``hip_method`` and ``fill_gaps_max_s``."""
    if hip_method not in HIP_METHODS:
        raise KinectEvalError(
            f"unknown hip method {hip_method!r}; choose one of {', '.join(HIP_METHODS)}"
        )
    if not (np.isfinite(fill_gaps_max_s) and fill_gaps_max_s >= 0):
        raise KinectEvalError(f"gap length {fill_gaps_max_s!r} s must be >= 0")


def _landmark_positions(markers: MarkerRecording, marker_set: MarkerSet,
                        fill_gaps_max_s: float, notes: list[str]) -> dict[str, np.ndarray]:
    """Landmark -> ``(N, 3)`` metres for the set's required landmarks: invalid samples NaN,
    gaps up to ``fill_gaps_max_s`` filled (> 0; the filled share noted in ``notes``), a
    virtual landmark the mean of its markers (NaN where one of them is missing)."""
    landmarks = marker_set.required_landmarks()
    labels = marker_set.required_labels()
    idx = [markers.labels.index(lab) for lab in labels]
    pos = np.array(markers.positions_m[:, idx, :], dtype=float)
    valid = np.asarray(markers.valid, dtype=bool)
    if valid.shape == markers.positions_m.shape[:2]:
        pos[~valid[:, idx]] = np.nan
    if fill_gaps_max_s > 0:
        pos, share = fill_gaps(pos, markers.time_s, fill_gaps_max_s)
        notes.append(
            f"gap filling: {100.0 * share:.2f} % of the needed marker samples were filled by "
            f"a cubic spline (gaps up to {fill_gaps_max_s:g} s)"
        )
    col = {lab: i for i, lab in enumerate(labels)}
    return {k: pos[:, [col[lab] for lab in marker_set.labels_of(k)], :].mean(axis=1)
            for k in landmarks}


@dataclass
class _Centres:
    """The joint centres of one recording while :func:`reference_joint_centres` computes
    them: ``lm`` landmark -> ``(N, 3)`` positions, ``out`` joint -> ``(N, 3)`` centre (m),
    ``undefined`` joint -> the landmarks (or centres) the set lacks for it."""

    lm: Mapping[str, np.ndarray]
    nan3: np.ndarray  # (N, 3) NaN: the centre of an undefined joint
    out: dict[str, np.ndarray] = field(default_factory=dict)
    undefined: dict[str, list[str]] = field(default_factory=dict)

    def need(self, joint: str, *keys: str) -> bool:
        """True when every landmark of ``keys`` is there; else ``joint`` is undefined (NaN,
        the missing keys recorded for its note)."""
        miss = [k for k in keys if k not in self.lm]
        if miss:
            self.undefined[joint] = miss
            self.out[joint] = self.nan3.copy()
            return False
        return True


def _pelvis_and_hips(c: _Centres, marker_set: MarkerSet, hip_method: str) -> None:
    """The hip centres (``hip_method``'s regression) and the spine base between them."""
    lm, out = c.lm, c.out
    if marker_set.has_pelvis:
        psis_mid = (midpoint(lm["psis_l"], lm["psis_r"]) if marker_set.has_psis
                    else lm["sacrum"])
        hip_fn = hip_bell if hip_method == "bell" else hip_harrington
        out["hip_l"], out["hip_r"] = hip_fn(lm["asis_l"], lm["asis_r"], psis_mid)
        out["spine_base"] = spine_base(out["hip_l"], out["hip_r"])
    else:
        for j in ("hip_l", "hip_r", "spine_base"):
            c.need(j, "asis_l", "asis_r", "psis_l/psis_r or sacrum")


def _trunk_head_and_shoulders(c: _Centres, notes: list[str]) -> None:
    """Neck, head and shoulders (Rab's rule; from one acromion, noted, when a side lacks
    its own)."""
    lm, out = c.lm, c.out
    if c.need("neck", "c7", "clav"):
        out["neck"] = neck(lm["c7"], lm["clav"])
    if c.need("head", "head_front_l", "head_front_r", "head_back_l", "head_back_r"):
        out["head"] = head(lm["head_front_l"], lm["head_front_r"],
                           lm["head_back_l"], lm["head_back_r"])
    axis = ("c7", "clav", "t10", "strn")
    if all(k in lm for k in ("acromion_l", "acromion_r", *axis)):
        out["shoulder_l"], out["shoulder_r"] = shoulder_rab(
            lm["acromion_l"], lm["acromion_r"], *(lm[k] for k in axis))
    else:
        for s in ("l", "r"):
            if c.need(f"shoulder_{s}", f"acromion_{s}", *axis):
                out[f"shoulder_{s}"] = shoulder_one_acromion(lm[f"acromion_{s}"],
                                                             *(lm[k] for k in axis))
                notes.append(
                    f"shoulder_{s}: one acromion marker; the bi-acromial width of Rab's rule "
                    "is taken as twice its distance from the trunk axis "
                    "(kinect_eval.reference.centres.shoulder_one_acromion)")


def _limb_centres(c: _Centres, marker_set: MarkerSet, s: str,
                  meas: Mapping[str, float]) -> None:
    """Wrist, knee, ankle, elbow and foot of side ``s`` (``"l"``/``"r"``): midpoints of the
    medial and lateral markers, or the Plug-in Gait-style fallback with the widths of
    ``meas`` (mm) where the set has no medial marker."""
    lm, out, undefined, need = c.lm, c.out, c.undefined, c.need
    dia = meas["marker_diameter_mm"]
    if need(f"wrist_{s}", f"wrist_radial_{s}", f"wrist_ulnar_{s}"):
        out[f"wrist_{s}"] = midpoint(lm[f"wrist_radial_{s}"], lm[f"wrist_ulnar_{s}"])
    # knee (the fallback needs this side's hip centre)
    if marker_set.has_medial_for("knee", s):
        if need(f"knee_{s}", f"knee_lat_{s}", f"knee_med_{s}"):
            out[f"knee_{s}"] = midpoint(lm[f"knee_lat_{s}"], lm[f"knee_med_{s}"])
    elif need(f"knee_{s}", f"knee_lat_{s}", f"thigh_{s}", *_defined(undefined, f"hip_{s}")):
        out[f"knee_{s}"] = knee_no_medial(
            out[f"hip_{s}"], lm[f"knee_lat_{s}"], lm[f"thigh_{s}"],
            plugin_gait_offset_m(meas["knee_width_mm"], dia))
    # ankle (the fallback needs this side's knee centre)
    if marker_set.has_medial_for("ankle", s):
        if need(f"ankle_{s}", f"ankle_lat_{s}", f"ankle_med_{s}"):
            out[f"ankle_{s}"] = midpoint(lm[f"ankle_lat_{s}"], lm[f"ankle_med_{s}"])
    elif need(f"ankle_{s}", f"ankle_lat_{s}", f"tibia_{s}", *_defined(undefined, f"knee_{s}")):
        out[f"ankle_{s}"] = ankle_no_medial(
            out[f"knee_{s}"], lm[f"ankle_lat_{s}"], lm[f"tibia_{s}"],
            plugin_gait_offset_m(meas["ankle_width_mm"], dia))
    # elbow (the fallback needs this side's shoulder and wrist centres)
    if marker_set.has_medial_for("elbow", s):
        if need(f"elbow_{s}", f"elbow_lat_{s}", f"elbow_med_{s}"):
            out[f"elbow_{s}"] = midpoint(lm[f"elbow_lat_{s}"], lm[f"elbow_med_{s}"])
    elif need(f"elbow_{s}", f"elbow_lat_{s}",
              *_defined(undefined, f"shoulder_{s}", f"wrist_{s}")):
        out[f"elbow_{s}"] = elbow_no_medial(
            out[f"shoulder_{s}"], lm[f"elbow_lat_{s}"], out[f"wrist_{s}"],
            plugin_gait_offset_m(meas["elbow_width_mm"], dia), s)
    if need(f"foot_{s}", f"toe_{s}"):
        out[f"foot_{s}"] = foot(lm[f"toe_{s}"])


def reference_joint_centres(
    markers: MarkerRecording,
    marker_set: MarkerSet,
    *,
    hip_method: str = "bell",
    measurements: Mapping[str, float] | None = None,
    fill_gaps_max_s: float = 0.0,
) -> JointCentres:
    """The reference joint centres :data:`REFERENCE_JOINTS` of one marker recording.

    Parameters
    ----------
    markers : the recording (positions ``(N, M, 3)`` metres, lab frame).
    marker_set : which label is which landmark; :meth:`MarkerSet.check` is applied first (a
        missing label raises :class:`MarkerSetError`).
    hip_method : ``"bell"`` (the paper's, :func:`hip_bell`) or ``"harrington"``
        (:func:`hip_harrington`).
    measurements : subject measurements in millimetres (session ``[subject_measurements]``:
        ``marker_diameter_mm``, ``elbow_width_mm``, ``wrist_width_mm``, ``knee_width_mm``,
        ``ankle_width_mm``); only used without medial markers; defaults
        :data:`DEFAULT_MEASUREMENTS_MM`.
    fill_gaps_max_s : when > 0, gaps of the needed markers up to this long are filled by a
        cubic spline before the rules (:func:`kinect_eval.reference.gaps.fill_gaps`) and the filled
        share
        is reported in ``notes``; 0 (default) lets NaN propagate.

    Returns
    -------
    :class:`JointCentres` with ``names = REFERENCE_JOINTS``, ``time_s = markers.time_s``,
    positions ``(N, 17, 3)`` metres in the markers' frame (``frame="mocap"``), NaN in a frame
    where a marker a joint needs is missing (and, without medial markers, where the fallback
    geometry is undefined). ``notes`` carry the warnings: medial markers missing and the
    approximation used, landmarks the set does not define, gap filling.
    """
    _check_options(hip_method, fill_gaps_max_s)
    marker_set.check(markers)
    notes: list[str] = []
    n = markers.n_frames
    lm = _landmark_positions(markers, marker_set, fill_gaps_max_s, notes)
    c = _Centres(lm, np.full((n, 3), np.nan))
    _pelvis_and_hips(c, marker_set, hip_method)
    _trunk_head_and_shoulders(c, notes)
    meas, defaulted = _measurements_mm(measurements)
    for s in ("l", "r"):
        _limb_centres(c, marker_set, s, meas)

    notes += _fallback_notes(marker_set, meas, defaulted, c.out, lm, c.undefined)
    for joint, miss in c.undefined.items():
        notes.append(
            f"{joint}: marker set {marker_set.name!r} defines no {', '.join(miss)}; "
            f"{joint} is NaN"
        )
    positions = np.stack([c.out[j] for j in REFERENCE_JOINTS], axis=1)
    return JointCentres(
        names=REFERENCE_JOINTS,
        time_s=np.asarray(markers.time_s, dtype=float),
        positions_m=positions,
        frame="mocap",
        source=str(markers.source) if markers.source is not None else "",
        notes=tuple(notes),
    )
