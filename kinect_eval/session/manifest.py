"""A recording session as data: the parsed ``session.toml`` manifest (see ``docs/session.md``).

The manifest is read and checked by :func:`kinect_eval.session.manifest_file.load_session`;
everything here
is pure (no file access): the frozen dataclasses and the manifest's vocabulary. The guesses
``kinect-eval init`` makes from file names are in :mod:`kinect_eval.session.propose`.

Time offsets: ``time_offsets_s[sensor]`` is the camera clock minus the mocap clock, so a camera
sample stamped ``t_cam`` happened at mocap time ``t_cam - offset``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from kinect_eval.joints import SENSOR_MODELS

#: The only manifest schema this version reads.
SCHEMA_VERSION = 1

#: Sensor and trial ids: letters, digits, ``_`` and ``-``.
ID_PATTERN = re.compile(r"^[A-Za-z0-9_-]+$")

#: Longest sensor or trial id: ids become parts of output file names
#: (``fused/<trial>_<model>_<variant>.c3d``), which file systems limit to 255 bytes.
MAX_ID_LENGTH = 64

#: Units a sensor's ``units`` override may name.
UNITS: tuple[str, ...] = ("m", "mm")

#: Keys allowed in ``[subject_measurements]`` (all millimetres, Plug-in Gait style).
MEASUREMENT_KEYS: tuple[str, ...] = (
    "marker_diameter_mm",
    "elbow_width_mm",
    "wrist_width_mm",
    "knee_width_mm",
    "ankle_width_mm",
    "hand_thickness_mm",
    "shoulder_offset_mm",
    "leg_length_mm",
    "height_mm",
)

#: Marker formats a trial's mocap file may have (``trials[].c3d`` holds its path).
MOCAP_FORMATS: tuple[str, ...] = ("c3d", "trc", "vicon_csv")

#: Recording formats (``kinect_eval.io.detect.detect_format``) -> sensor model.
FORMAT_MODEL: dict[str, str] = {
    "kinect2_csv": "kinect2",
    "azure_csv": "azure_kinect",
    "azure_json": "azure_kinect",
}

__all__ = [
    "FORMAT_MODEL",
    "ID_PATTERN",
    "MAX_ID_LENGTH",
    "MEASUREMENT_KEYS",
    "SCHEMA_VERSION",
    "SENSOR_MODELS",
    "UNITS",
    "SensorSpec",
    "Session",
    "SyncGroupSpec",
    "TrialSpec",
    "is_valid_id",
    "sanitize_id",
]


@dataclass(frozen=True)
class SensorSpec:
    """One depth camera of the session.

    ``model`` is ``"kinect2"`` or ``"azure_kinect"``; ``placement_deg`` the camera's angle around
    the subject in degrees (0 in front, negative towards the subject's left); ``sdk_version`` and
    ``units`` (``"m"``/``"mm"``) are None when the manifest leaves them to the file.
    """

    id: str
    model: str
    sdk_version: str | None
    placement_deg: float
    units: str | None = None
    sync_group: str | None = None


@dataclass(frozen=True)
class SyncGroupSpec:
    """A synchronisation group: sensors on one clock (daisy-chained Azure Kinects, cameras on
    one PC) that share one offset to the mocap.

    ``mocap_sync`` True declares the group hardware-synchronised with the mocap: its offset is
    then known, ``offset_s`` (camera clock minus mocap clock, s; 0 by default), and never
    estimated. A group named by a sensor's ``sync_group`` but absent from ``[[sync_groups]]``
    is a plain group (one clock, offset unknown).
    """

    id: str
    mocap_sync: bool = False
    offset_s: float | None = None


@dataclass(frozen=True)
class TrialSpec:
    """One trial: its C3D and one skeleton recording per sensor id (absolute paths).

    ``time_offsets_s`` holds only the offsets the manifest states (camera minus mocap clock, s).
    """

    id: str
    task: str
    c3d: Path
    recordings: dict[str, Path]
    time_offsets_s: dict[str, float] = field(default_factory=dict)
    recording_run: str | None = None

    def time_offset(self, sensor_id: str) -> float | None:
        """The stated offset of ``sensor_id`` (s), or None when the manifest gives none."""
        return self.time_offsets_s.get(sensor_id)


@dataclass(frozen=True)
class Session:
    """A parsed, schema-checked session manifest; every path is absolute.

    ``root`` is the session folder, ``manifest_path`` its ``session.toml``; ``protocol_path`` the
    resolved protocol file; ``marker_set`` a shipped marker-set name or an absolute path to one;
    ``measurements`` the ``[subject_measurements]`` table (millimetres).
    """

    root: Path
    manifest_path: Path
    name: str
    protocol_path: Path
    subject: str | None
    marker_set: str
    measurements: dict[str, float]
    sensors: tuple[SensorSpec, ...]
    trials: tuple[TrialSpec, ...]
    sync_groups: tuple[SyncGroupSpec, ...] = ()

    def clock_of(self, sensor_id: str) -> str:
        """The clock a sensor runs on: ``"group:<id>"`` for a sensor of a sync group, else
        ``"sensor:<id>"`` (its own clock)."""
        g = self.sensor(sensor_id).sync_group
        return f"group:{g}" if g else f"sensor:{sensor_id}"

    def sync_group(self, group_id: str) -> SyncGroupSpec:
        """The group ``group_id`` as declared (a plain group when only sensors name it)."""
        for g in self.sync_groups:
            if g.id == group_id:
                return g
        return SyncGroupSpec(id=group_id)

    def known_group_offset(self, sensor_id: str) -> float | None:
        """The offset of a hardware-synchronised group the sensor belongs to, else None."""
        g = self.sensor(sensor_id).sync_group
        if not g:
            return None
        spec = self.sync_group(g)
        if not spec.mocap_sync:
            return None
        return float(spec.offset_s) if spec.offset_s is not None else 0.0

    @property
    def sensor_ids(self) -> tuple[str, ...]:
        return tuple(s.id for s in self.sensors)

    @property
    def trial_ids(self) -> tuple[str, ...]:
        return tuple(t.id for t in self.trials)

    def sensor(self, sensor_id: str) -> SensorSpec:
        """The sensor ``sensor_id``; KeyError when the session has none of that id."""
        for s in self.sensors:
            if s.id == sensor_id:
                return s
        raise KeyError(sensor_id)

    def trial(self, trial_id: str) -> TrialSpec:
        """The trial ``trial_id``; KeyError when the session has none of that id."""
        for t in self.trials:
            if t.id == trial_id:
                return t
        raise KeyError(trial_id)

    def sensors_of_model(self, model: str) -> tuple[SensorSpec, ...]:
        """The sensors of one model, in manifest order."""
        return tuple(s for s in self.sensors if s.model == model)

    def files(self) -> tuple[Path, ...]:
        """Every data file the manifest names (C3D then recordings, trial by trial)."""
        out: list[Path] = []
        for t in self.trials:
            out.append(t.c3d)
            out.extend(t.recordings[s.id] for s in self.sensors if s.id in t.recordings)
        return tuple(out)


def is_valid_id(text: object) -> bool:
    """True when ``text`` is a string usable as a sensor or trial id."""
    return (isinstance(text, str) and bool(ID_PATTERN.match(text))
            and len(text) <= MAX_ID_LENGTH)


def sanitize_id(text: str, fallback: str = "x") -> str:
    """``text`` made into a valid id: other characters become ``_``, ends trimmed."""
    out = re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_-")[:MAX_ID_LENGTH].strip("_-")
    return out or fallback
