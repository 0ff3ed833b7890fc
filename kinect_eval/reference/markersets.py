"""Marker set files: ``protocols/markersets/<name>.toml`` (or any path) -> :class:`MarkerSet`.

Layout::

    name = "plugin_gait"            # optional, defaults to the file stem
    description = "..."             # optional
    [landmarks]                     # landmark key -> the lab's marker label
    asis_l = "LASI"
    asis_r = "RASI"
    sacrum = "SACR"                 # or psis_l / psis_r
    ...
    [virtual]                       # optional: landmark key -> labels whose mean it is
    toe_l = ["LFM1", "LFM5"]        # e.g. the toe as mid(first, fifth metatarsal head)

Landmark keys are those of :data:`kinect_eval.reference.centres.LANDMARKS`. A landmark may be absent
(no medial markers, no PSIS, one side, the upper or the lower body only): the joint centres
that need it are then absent (NaN, with a note). Problems raise
:class:`~kinect_eval.errors.MarkerSetError` naming the file.
"""

from __future__ import annotations

from pathlib import Path

from kinect_eval.errors import KinectEvalError, MarkerSetError
from kinect_eval.io.resources import data_dir, read_toml, resolve_data_file
from kinect_eval.reference.centres import MarkerSet

__all__ = ["known_marker_sets", "load_marker_set"]


def known_marker_sets() -> list[str]:
    """Names of the shipped marker sets."""
    return sorted(f.stem for f in (data_dir() / "markersets").glob("*.toml"))


def load_marker_set(name_or_path: str | Path) -> MarkerSet:
    """Read a shipped marker set by name (``"plugin_gait_medial"``) or a marker-set file."""
    try:
        path = resolve_data_file("markersets", name_or_path)
    except MarkerSetError:
        raise
    except KinectEvalError as exc:  # unknown name: the message lists the shipped sets
        raise MarkerSetError(str(exc)) from None
    d = read_toml(path)
    allowed = {"name", "description", "landmarks", "virtual"}
    extra = sorted(set(d) - allowed)
    if extra:
        raise MarkerSetError(
            f"{path}: unknown key(s) {', '.join(map(repr, extra))} "
            f"(a marker set has name, description, a [landmarks] and a [virtual] table)"
        )
    virtual = d.get("virtual", {})
    if not isinstance(virtual, dict):
        raise MarkerSetError(f"{path}: [virtual] must be a table (landmark = [\"LABEL\", ...])")
    for k, v in virtual.items():
        if not isinstance(v, list):
            raise MarkerSetError(f"{path}: virtual landmark {k!r} must map to a list of "
                                 f"labels, got {v!r}")
    landmarks = d.get("landmarks", {} if virtual else None)
    if not isinstance(landmarks, dict) or not (landmarks or virtual):
        raise MarkerSetError(f"{path}: needs a non-empty [landmarks] table (landmark = \"LABEL\")")
    for k, v in landmarks.items():
        if not isinstance(v, str):
            raise MarkerSetError(f"{path}: landmark {k!r} must map to a label string, got {v!r}")
    name = d.get("name", path.stem)
    if not isinstance(name, str) or not name:
        raise MarkerSetError(f"{path}: 'name' must be a non-empty string")
    description = d.get("description", "")
    if not isinstance(description, str):
        raise MarkerSetError(f"{path}: 'description' must be a string")
    try:
        return MarkerSet(name=name, labels=dict(landmarks), description=description,
                         source=path, virtual={k: tuple(v) for k, v in virtual.items()})
    except MarkerSetError as exc:
        msg = str(exc)
        raise MarkerSetError(msg if str(path) in msg else f"{path}: {msg}") from None
