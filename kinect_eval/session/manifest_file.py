"""Read and write the session manifest ``session.toml`` (schema in ``docs/session.md``).

:func:`load_session` parses the manifest and checks it against the schema, collecting every
problem (unknown keys, wrong types, bad values, ids that do not match) and raising one
:class:`ManifestProblems` that lists them all, each naming the file and the key path
(``session.toml: sensors[1].model: 'kinect3' is not one of kinect2, azure_kinect``; list
indices count from 0, as in Python). Whether the data files exist and load is
:func:`kinect_eval.session.validate.validate_session`'s job.

:func:`write_manifest` writes a manifest (text or a structure) atomically; :func:`dump_manifest`
turns a structure into TOML; :func:`starter_manifest` is what ``kinect-eval init`` writes.
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path, PurePosixPath
from typing import Any

from kinect_eval.errors import KinectEvalError, ManifestError, OutputError, UnknownFormatError
from kinect_eval.io.atomic import write_text
from kinect_eval.io.resources import read_toml, resolve_data_file
from kinect_eval.io.toml_out import toml_key, toml_value
from kinect_eval.session.manifest import (
    ID_PATTERN,
    MAX_ID_LENGTH,
    MEASUREMENT_KEYS,
    SCHEMA_VERSION,
    SENSOR_MODELS,
    UNITS,
    SensorSpec,
    Session,
    SyncGroupSpec,
    TrialSpec,
)
from kinect_eval.session.propose import ProposedSession, propose_session

__all__ = ["MANIFEST_NAME", "ManifestProblems", "SCAN_SUFFIXES", "dump_manifest", "init_session",
    "load_session", "manifest_path_of", "manifest_structure", "scan_folder", "starter_manifest",
    "write_manifest"]

#: File name of the manifest inside a session folder.
MANIFEST_NAME = "session.toml"

_TOP_KEYS = ("schema_version", "session", "subject_measurements", "sensors", "trials",
             "sync_groups")
_SESSION_KEYS = ("name", "protocol", "subject", "marker_set")
_SENSOR_KEYS = ("id", "model", "sdk_version", "placement_deg", "units", "sync_group")
_TRIAL_KEYS = ("id", "task", "c3d", "recordings", "time_offsets_s", "recording_run")
_GROUP_KEYS = ("id", "mocap_sync", "offset_s")

#: File suffixes ``init`` looks at.
SCAN_SUFFIXES = (".c3d", ".trc", ".csv", ".json")


class ManifestProblems(ManifestError):
    """A manifest with schema problems; ``problems`` lists every one (file and key named)."""

    def __init__(self, manifest_path: Path, problems: Sequence[str]) -> None:
        self.manifest_path = manifest_path
        self.problems = list(problems)
        super().__init__(
            f"{manifest_path}: {len(self.problems)} problem(s) in the session manifest:\n"
            + "\n".join(self.problems)
        )


# --------------------------------------------------------------------------------------------
# Loading and schema checks
# --------------------------------------------------------------------------------------------


class _Checker:
    """Collects problems, each prefixed with the manifest's file name and a key path."""

    def __init__(self, fname: str) -> None:
        self.fname = fname
        self.problems: list[str] = []

    def add(self, key: str, msg: str) -> None:
        self.problems.append(f"{self.fname}: {key}: {msg}" if key else f"{self.fname}: {msg}")

    def unknown_keys(self, table: Mapping[str, Any], known: Sequence[str], where: str) -> None:
        for k in table:
            if k not in known:
                hint = difflib.get_close_matches(k, known, n=1)
                did = f"did you mean {hint[0]!r}? " if hint else ""
                self.add(_join(where, k), f"unknown key ({did}known: {', '.join(known)})")

    def table(self, parent: Mapping[str, Any], key: str, where: str,
              required: bool) -> dict[str, Any] | None:
        path = _join(where, key)
        if key not in parent:
            if required:
                self.add(path, "missing (required table)")
            return None
        v = parent[key]
        if not isinstance(v, dict):
            self.add(path, f"must be a table, not {_tname(v)}")
            return None
        return v

    def string(self, parent: Mapping[str, Any], key: str, where: str,
               required: bool) -> str | None:
        path = _join(where, key)
        if key not in parent:
            if required:
                self.add(path, "missing (required)")
            return None
        v = parent[key]
        if not isinstance(v, str):
            hint = f' (quote it: "{v}")' if isinstance(v, int | float) else ""
            self.add(path, f"must be a string, not {_tname(v)}{hint}")
            return None
        if not v.strip():
            self.add(path, "must not be empty")
            return None
        return v

    def number(self, parent: Mapping[str, Any], key: str, where: str,
               required: bool) -> float | None:
        path = _join(where, key)
        if key not in parent:
            if required:
                self.add(path, "missing (required number)")
            return None
        return self.number_value(parent[key], path)

    def number_value(self, v: Any, path: str) -> float | None:
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.add(path, f"must be a number, not {_tname(v)}")
            return None
        if not math.isfinite(v):
            self.add(path, f"must be finite, not {v}")
            return None
        return float(v)


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _tname(v: Any) -> str:
    if isinstance(v, bool):
        return f"a boolean ({str(v).lower()})"
    if isinstance(v, int | float):
        return f"a number ({v})"
    if isinstance(v, str):
        return f"a string ({v!r})"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def _is_path_like(value: str) -> bool:
    return "/" in value or "\\" in value or bool(PurePosixPath(value).suffix)


def _abs(root: Path, rel: str) -> Path:
    return Path(os.path.normpath(root / Path(rel).expanduser()))


def manifest_path_of(session_dir: str | Path) -> Path:
    """The manifest of a session folder (or ``session_dir`` itself when it is a file)."""
    p = Path(session_dir)
    return p if p.is_file() else p / MANIFEST_NAME


def load_session(session_dir: str | Path) -> Session:
    """Parse and schema-check ``<session_dir>/session.toml`` (or the manifest file given).

    Returns a :class:`~kinect_eval.session.manifest.Session` with absolute paths: data paths are
    relative to the session folder; the protocol is a shipped name (``protocols/<name>.toml``)
    or a path. Raises :class:`ManifestProblems` listing every schema problem, or
    :class:`~kinect_eval.errors.InputFileError` when the manifest is missing or not TOML.
    """
    given = Path(session_dir)
    if not given.exists():
        raise ManifestError(f"{given}: no such session folder")
    mpath = manifest_path_of(given)
    if not mpath.is_file() and (mpath.exists() or mpath.is_symlink()):
        from kinect_eval.io.files import input_problem

        raise ManifestError(f"{mpath}: {input_problem(mpath)}")
    if not mpath.is_file():
        raise ManifestError(
            f"{given}: no {MANIFEST_NAME} in this folder "
            f"(`kinect-eval init {given}` writes a starter one)"
        )
    data = read_toml(mpath)
    mpath = mpath.resolve()
    root = mpath.parent
    ck = _Checker(mpath.name)

    ck.unknown_keys(data, _TOP_KEYS, "")
    if "schema_version" not in data:
        ck.add("schema_version", f"missing (required; this version reads {SCHEMA_VERSION})")
    else:
        v = data["schema_version"]
        if isinstance(v, bool) or not isinstance(v, int):
            ck.add("schema_version", f"must be the integer {SCHEMA_VERSION}, not {_tname(v)}")
        elif v != SCHEMA_VERSION:
            ck.add("schema_version", f"{v} is not supported (this version reads "
                                     f"{SCHEMA_VERSION})")

    # [session]
    name = protocol_path = subject = marker_set = None
    sess = ck.table(data, "session", "", required=True)
    if sess is not None:
        ck.unknown_keys(sess, _SESSION_KEYS, "session")
        name = ck.string(sess, "name", "session", required=False)
        subject = ck.string(sess, "subject", "session", required=False)
        protocol = ck.string(sess, "protocol", "session", required=True)
        if protocol is not None:
            protocol_path = _resolve_protocol(ck, protocol, root)
        ms = ck.string(sess, "marker_set", "session", required=True)
        if ms is not None:
            marker_set = str(_abs(root, ms)) if _is_path_like(ms) else ms

    # [subject_measurements]
    measurements: dict[str, float] = {}
    meas = ck.table(data, "subject_measurements", "", required=False)
    if meas is not None:
        ck.unknown_keys(meas, MEASUREMENT_KEYS, "subject_measurements")
        for k in MEASUREMENT_KEYS:
            x = ck.number(meas, k, "subject_measurements", required=False)
            if x is None:
                continue
            if x <= 0.0:
                ck.add(f"subject_measurements.{k}", f"must be positive (millimetres), not {x}")
            else:
                measurements[k] = x

    sensors, ids_complete = _check_sensors(ck, data)
    sensor_ids = [s.id for s in sensors]
    # a sensor whose id is itself wrong has been reported; do not repeat it in every trial
    trials = _check_trials(ck, data, root, sensor_ids,
                           report_unknown=ids_complete)
    groups = _check_sync_groups(ck, data, sensors)

    if ck.problems:
        raise ManifestProblems(mpath, ck.problems)
    assert protocol_path is not None and marker_set is not None
    return Session(
        root=root,
        manifest_path=mpath,
        name=name if name is not None else root.name,
        protocol_path=protocol_path,
        subject=subject,
        marker_set=marker_set,
        measurements=measurements,
        sensors=tuple(sensors),
        trials=tuple(trials),
        sync_groups=tuple(groups),
    )


def _resolve_protocol(ck: _Checker, protocol: str, root: Path) -> Path | None:
    if _is_path_like(protocol):
        p = _abs(root, protocol)
        if not p.is_file():
            ck.add("session.protocol", f"protocol file not found: {p}")
            return None
        return p
    try:
        return resolve_data_file("", protocol).resolve()
    except KinectEvalError as exc:
        ck.add("session.protocol", str(exc))
        return None


def _array_of_tables(ck: _Checker, data: Mapping[str, Any], key: str) -> list[Any]:
    if key not in data:
        ck.add(key, f"missing (at least one [[{key}]] table is required)")
        return []
    arr = data[key]
    if not isinstance(arr, list):
        ck.add(key, f"must be an array of tables ([[{key}]]), not {_tname(arr)}")
        return []
    if not arr:
        ck.add(key, f"is empty (at least one [[{key}]] table is required)")
    return arr


def _check_id(ck: _Checker, tab: Mapping[str, Any], where: str, seen: dict[str, int],
              what: str) -> str | None:
    sid = ck.string(tab, "id", where, required=True)
    if sid is None:
        return None
    if not ID_PATTERN.match(sid):
        ck.add(f"{where}.id", f"{sid!r} is not a valid id (letters, digits, '_' and '-' only)")
        return None
    if len(sid) > MAX_ID_LENGTH:
        ck.add(f"{where}.id", f"{sid[:20]}... is {len(sid)} characters long, the limit is "
                              f"{MAX_ID_LENGTH} (ids become parts of output file names)")
        return None
    if sid in seen:
        array = where.split("[", 1)[0]
        ck.add(f"{where}.id", f"duplicate {what} id {sid!r} (also {array}[{seen[sid]}])")
        return None
    return sid


def _check_sensors(ck: _Checker, data: Mapping[str, Any]) -> tuple[list[SensorSpec], bool]:
    """The sensors whose id is right, and whether every sensor's id was."""
    out: list[SensorSpec] = []
    seen: dict[str, int] = {}
    complete = True
    for i, tab in enumerate(_array_of_tables(ck, data, "sensors")):
        where = f"sensors[{i}]"
        if not isinstance(tab, dict):
            ck.add(where, f"must be a table, not {_tname(tab)}")
            complete = False
            continue
        ck.unknown_keys(tab, _SENSOR_KEYS, where)
        sid = _check_id(ck, tab, where, seen, "sensor")
        if sid is not None:
            seen[sid] = i
        else:
            complete = False
        model = ck.string(tab, "model", where, required=True)
        if model is not None and model not in SENSOR_MODELS:
            ck.add(f"{where}.model", f"{model!r} is not one of {', '.join(SENSOR_MODELS)}")
            model = None
        sdk = ck.string(tab, "sdk_version", where, required=False)
        placement = ck.number(tab, "placement_deg", where, required=True)
        if placement is not None and not -180.0 <= placement <= 180.0:
            ck.add(f"{where}.placement_deg", f"{placement} is outside -180..180 degrees")
            placement = None
        units = ck.string(tab, "units", where, required=False)
        if units is not None and units not in UNITS:
            ck.add(f"{where}.units", f"{units!r} is not one of {', '.join(UNITS)}")
            units = None
        group = ck.string(tab, "sync_group", where, required=False)
        if group is not None and not ID_PATTERN.match(group):
            ck.add(f"{where}.sync_group", f"{group!r} is not a valid group id (letters, "
                                          "digits, '_' and '-' only)")
            group = None
        if sid is not None and model is not None and placement is not None:
            out.append(SensorSpec(id=sid, model=model, sdk_version=sdk,
                                  placement_deg=placement, units=units, sync_group=group))
        elif sid is not None:
            # keep the id known so the trials' checks do not repeat the sensor's problem
            out.append(SensorSpec(id=sid, model=model or "", sdk_version=sdk,
                                  placement_deg=placement or 0.0, units=units,
                                  sync_group=group))
    return out, complete


def _check_trials(ck: _Checker, data: Mapping[str, Any], root: Path,
                  sensor_ids: Sequence[str], report_unknown: bool) -> list[TrialSpec]:
    out: list[TrialSpec] = []
    seen: dict[str, int] = {}
    known_sensors = ", ".join(sensor_ids) if sensor_ids else "none"

    def unknown_sensor(key: str, sid: str) -> None:
        if not report_unknown:
            return
        hint = difflib.get_close_matches(sid, sensor_ids, n=1)
        did = f"; did you mean {hint[0]!r}?" if hint else ""
        ck.add(key, f"{sid!r} is not a sensor id (sensors: {known_sensors}){did}")
    for i, tab in enumerate(_array_of_tables(ck, data, "trials")):
        where = f"trials[{i}]"
        if not isinstance(tab, dict):
            ck.add(where, f"must be a table, not {_tname(tab)}")
            continue
        ck.unknown_keys(tab, _TRIAL_KEYS, where)
        tid = _check_id(ck, tab, where, seen, "trial")
        if tid is not None:
            seen[tid] = i
        task = ck.string(tab, "task", where, required=True)
        c3d = ck.string(tab, "c3d", where, required=True)

        recordings: dict[str, Path] = {}
        recs = ck.table(tab, "recordings", where, required=True)
        if recs is not None:
            rwhere = f"{where}.recordings"
            for sid, rel in recs.items():
                if sid not in sensor_ids:
                    unknown_sensor(f"{rwhere}.{sid}", sid)
                    continue
                if not isinstance(rel, str) or not rel.strip():
                    ck.add(f"{rwhere}.{sid}", f"must be a path string, not {_tname(rel)}")
                    continue
                recordings[sid] = _abs(root, rel)
            for sid in sensor_ids:
                if sid not in recs:
                    ck.add(rwhere, f"sensor {sid!r} has no recording")

        offsets: dict[str, float] = {}
        offs = ck.table(tab, "time_offsets_s", where, required=False)
        if offs is not None:
            owhere = f"{where}.time_offsets_s"
            for sid, val in offs.items():
                if sid not in sensor_ids:
                    unknown_sensor(f"{owhere}.{sid}", sid)
                    continue
                x = ck.number_value(val, f"{owhere}.{sid}")
                if x is not None:
                    offsets[sid] = x
        run = ck.string(tab, "recording_run", where, required=False)
        if run is not None and not ID_PATTERN.match(run):
            ck.add(f"{where}.recording_run", f"{run!r} is not a valid id (letters, digits, "
                                             "'_' and '-' only)")
            run = None
        if tid is not None and task is not None and c3d is not None:
            out.append(TrialSpec(id=tid, task=task, c3d=_abs(root, c3d),
                                 recordings=recordings, time_offsets_s=offsets,
                                 recording_run=run))
    return out


def _check_sync_groups(ck: _Checker, data: Mapping[str, Any],
                       sensors: Sequence[SensorSpec]) -> list[SyncGroupSpec]:
    """``[[sync_groups]]`` (optional): each declared group must be named by a sensor."""
    if "sync_groups" not in data:
        return []
    arr = data["sync_groups"]
    if not isinstance(arr, list):
        ck.add("sync_groups", f"must be an array of tables ([[sync_groups]]), not {_tname(arr)}")
        return []
    named = {s.sync_group for s in sensors if s.sync_group}
    sensor_ids = {s.id for s in sensors}
    out: list[SyncGroupSpec] = []
    seen: dict[str, int] = {}
    for i, tab in enumerate(arr):
        where = f"sync_groups[{i}]"
        if not isinstance(tab, dict):
            ck.add(where, f"must be a table, not {_tname(tab)}")
            continue
        ck.unknown_keys(tab, _GROUP_KEYS, where)
        gid = _check_id(ck, tab, where, seen, "sync group")
        if gid is None:
            continue
        seen[gid] = i
        ok = True
        if gid not in named:
            hint = difflib.get_close_matches(gid, sorted(named), n=1)
            did = f"; did you mean {hint[0]!r}?" if hint else ""
            ck.add(f"{where}.id", f"no sensor names sync group {gid!r} in its sync_group "
                                  f"(groups named: {', '.join(sorted(named)) or 'none'}){did}")
            ok = False
        if gid in sensor_ids:
            ck.add(f"{where}.id", f"{gid!r} is also a sensor id; give the group its own name")
            ok = False
        mocap_sync = False
        if "mocap_sync" in tab:
            v = tab["mocap_sync"]
            if not isinstance(v, bool):
                ck.add(f"{where}.mocap_sync", f"must be true or false, not {_tname(v)}")
                ok = False
            else:
                mocap_sync = v
        off = ck.number(tab, "offset_s", where, required=False)
        if off is not None and not mocap_sync:
            ck.add(f"{where}.offset_s", "a known offset needs mocap_sync = true (a group "
                                        "without it has its offset estimated)")
            ok = False
        if ok:
            out.append(SyncGroupSpec(id=gid, mocap_sync=mocap_sync, offset_s=off))
    return out


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def dump_manifest(manifest: Mapping[str, Any]) -> str:
    """TOML text of a manifest structure (tables and arrays of tables; nested tables inline).

    ``None`` values are left out. ``tomllib.loads(dump_manifest(d))`` gives ``d`` back.
    """
    lines: list[str] = []
    scalars = {k: v for k, v in manifest.items() if v is not None
               and not isinstance(v, Mapping) and not _is_table_array(v)}
    for k, v in scalars.items():
        lines.append(f"{toml_key(k)} = {toml_value(v, k)}")
    for k, v in manifest.items():
        if isinstance(v, Mapping):
            lines += ["", f"[{toml_key(k)}]"]
            lines += [f"{toml_key(str(a))} = {toml_value(b, f'{k}.{a}')}"
                      for a, b in v.items() if b is not None]
        elif _is_table_array(v):
            for i, tab in enumerate(v):
                lines += ["", f"[[{toml_key(k)}]]"]
                lines += [f"{toml_key(str(a))} = {toml_value(b, f'{k}[{i}].{a}')}"
                          for a, b in tab.items() if b is not None]
    return "\n".join(lines) + "\n"


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list | tuple) and bool(v) and all(isinstance(x, Mapping) for x in v)


def write_manifest(path: str | Path, manifest: str | Mapping[str, Any], *,
                   overwrite: bool = False) -> Path:
    """Write a manifest (TOML text, or a structure for :func:`dump_manifest`) atomically.

    ``path`` is the manifest file or its session folder (then ``session.toml`` in it). Refuses
    (:class:`~kinect_eval.errors.OutputError`) to replace an existing manifest unless
    ``overwrite``. Returns the path written.
    """
    p = Path(path)
    if p.is_dir():
        p = p / MANIFEST_NAME
    if p.exists() and not overwrite:
        raise OutputError(f"{p}: already exists (use --force to overwrite it)")
    text = manifest if isinstance(manifest, str) else dump_manifest(manifest)
    write_text(p, text)
    return p


def manifest_structure(session: Session) -> dict[str, Any]:
    """The manifest structure of ``session`` (paths relative to its folder when inside it)."""

    def rel(p: Path) -> str:
        try:
            return p.relative_to(session.root).as_posix()
        except ValueError:
            return p.as_posix()

    return {
        "schema_version": SCHEMA_VERSION,
        "session": {
            "name": session.name,
            "protocol": session.protocol_path.as_posix(),
            "subject": session.subject,
            "marker_set": session.marker_set,
        },
        **({"subject_measurements": dict(session.measurements)} if session.measurements
           else {}),
        "sensors": [
            {"id": s.id, "model": s.model, "sdk_version": s.sdk_version,
             "placement_deg": s.placement_deg, "units": s.units, "sync_group": s.sync_group}
            for s in session.sensors
        ],
        "trials": [
            {"id": t.id, "task": t.task, "c3d": rel(t.c3d),
             "recordings": {k: rel(v) for k, v in t.recordings.items()},
             **({"time_offsets_s": dict(t.time_offsets_s)} if t.time_offsets_s else {}),
             "recording_run": t.recording_run}
            for t in session.trials
        ],
        **({"sync_groups": [{"id": g.id, "mocap_sync": g.mocap_sync, "offset_s": g.offset_s}
                            for g in session.sync_groups]} if session.sync_groups else {}),
    }


# --------------------------------------------------------------------------------------------
# init: scanning a folder and the starter manifest
# --------------------------------------------------------------------------------------------


def scan_folder(folder: str | Path) -> tuple[list[tuple[str, str]], list[str]]:
    """The ``.c3d``/``.csv``/``.json`` files under ``folder`` with their detected format.

    Returns ``([(relative POSIX path, format)], notes)``; hidden folders are skipped, files
    whose format is not recognised are left out with a note.
    """
    from kinect_eval.io.detect import detect_format

    root = Path(folder)
    found: list[tuple[str, str]] = []
    notes: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for fn in sorted(filenames):
            if fn.startswith(".") or Path(fn).suffix.lower() not in SCAN_SUFFIXES:
                continue
            full = Path(dirpath) / fn
            rel = full.relative_to(root).as_posix()
            try:
                fmt = detect_format(full)
            except UnknownFormatError as exc:
                notes.append(f"{rel}: not a recording ({exc.problem}); left out")
                continue
            except KinectEvalError as exc:
                notes.append(f"{rel}: cannot read ({exc}); left out")
                continue
            found.append((rel, fmt))
    return found, notes


def starter_manifest(name: str, proposed: ProposedSession, *, protocol: str = "colombel2020",
                     marker_set: str = "plugin_gait_medial",
                     extra_notes: Sequence[str] = ()) -> str:
    """The commented ``session.toml`` text ``kinect-eval init`` writes for ``proposed``."""
    q = toml_value
    out = [
        "# Session manifest written by `kinect-eval init`: check every line marked EDIT, then",
        "# run `kinect-eval validate <this folder>`. The schema is in docs/session.md.",
        "# Paths are relative to this folder.",
        f"schema_version = {SCHEMA_VERSION}",
        "",
        "[session]",
        f"name = {q(name, 'name')}",
        f"protocol = {q(protocol, 'protocol')}"
        "   # EDIT: shipped protocol name (protocols/<name>.toml) or a path",
        f"marker_set = {q(marker_set, 'marker_set')}"
        "   # EDIT: shipped marker set (protocols/markersets/<name>.toml) or a path",
        '# subject = "P01"   # EDIT: the C3D subject prefix, when a file holds several subjects',
        "",
        "# [subject_measurements]   # optional, millimetres (Plug-in Gait widths)",
        "# marker_diameter_mm = 14.0",
        "# knee_width_mm = 100.0",
        "# ankle_width_mm = 70.0",
    ]
    for s in proposed.sensors:
        where = f"{s.folder}/" if s.folder not in ("", ".") else "./"
        named = f"'{s.prefix}' and the trial's name" if s.prefix else "the trial's name"
        out += ["", "[[sensors]]", f"# its files: in {where}, named {named}"]
        out.append(f"id = {q(s.id, 'id')}")
        out.append(f"model = {q(s.model, 'model')}   # kinect2 | azure_kinect (from the format)")
        if s.placement_deg is None:
            out.append("placement_deg = 0.0   # EDIT: degrees around the subject: 0 in front, "
                       "-80 subject's left, +80 right")
        else:
            out.append(f"placement_deg = {s.placement_deg!r}   # EDIT: guessed from the name; "
                       "0 in front, -80 subject's left, +80 right")
        if s.model == "azure_kinect":
            out.append('# sdk_version = "0.9.2"   # EDIT if the file cannot tell 26 from 32 joints')
        if s.sync_group:
            out.append(f"sync_group = {q(s.sync_group, 'sync_group')}   # EDIT: proposed: its "
                       "frames coincide with those of the group's other sensors in every trial "
                       "(one clock); remove if not")
        out.append('# units = "m"   # only to override the units the file implies ("m" | "mm")')
    if not proposed.sensors:
        out += ["", "# EDIT: init matched no recording to a trial; describe each camera, and give",
                "# each trial a recording per sensor id in `recordings`:",
                "# [[sensors]]", '# id = "k2_0"', '# model = "kinect2"   # kinect2 | azure_kinect',
                "# placement_deg = 0.0"]
    for t in proposed.trials:
        out += ["", "[[trials]]", f"id = {q(t.id, 'id')}",
                f"task = {q(t.id, 'task')}   # EDIT: the protocol's task name",
                f"c3d = {q(t.c3d, 'c3d')}",
                f"recordings = {q(t.recordings, 'recordings')}",
                "# time_offsets_s = { sensor_id = 0.0 }   # optional: camera clock minus mocap "
                "clock, s"]
    notes = list(extra_notes) + list(proposed.notes)
    if notes:
        out += ["", "# init could not place everything; check:"]
        out += [f"#   {n}" for n in notes]
    return "\n".join(out) + "\n"


def _with_sync_groups(root: Path, proposed: ProposedSession) -> ProposedSession:
    """``proposed`` with the sync groups the recordings' time stamps suggest
    (:func:`kinect_eval.session.propose.propose_sync_groups`); a file that does not load is left
    out
    of the proposal (validate reports it)."""
    import dataclasses

    from kinect_eval.io.detect import load_skeleton
    from kinect_eval.session.propose import propose_sync_groups

    model = {s.id: s.model for s in proposed.sensors}
    stamps: dict[str, dict[str, Any]] = {}
    for t in proposed.trials:
        for sid, rel in t.recordings.items():
            try:
                rec = load_skeleton(root / rel, sensor_model=model.get(sid))
            except KinectEvalError:
                continue
            stamps.setdefault(t.id, {})[sid] = rec.time_s
    groups = propose_sync_groups(stamps)
    if not groups:
        return proposed
    sensors = tuple(dataclasses.replace(s, sync_group=groups.get(s.id))
                    for s in proposed.sensors)
    return dataclasses.replace(proposed, sensors=sensors)


def init_session(folder: str | Path, *, force: bool = False, protocol: str = "colombel2020",
                 marker_set: str = "plugin_gait_medial") -> tuple[Path, ProposedSession,
                                                                  list[str]]:
    """Scan ``folder`` and write ``folder/session.toml`` (``kinect-eval init``).

    Returns the manifest path, the proposal and the notes on files left out. Raises
    :class:`~kinect_eval.errors.OutputError` when a manifest exists and not ``force``, and
    :class:`~kinect_eval.errors.KinectEvalError` when the folder holds no C3D file.
    """
    root = Path(folder)
    if not root.is_dir():
        raise KinectEvalError(f"{root}: not a folder")
    target = root / MANIFEST_NAME
    if target.exists() and not force:
        raise OutputError(f"{target}: already exists (use --force to overwrite it)")
    files, notes = scan_folder(root)
    proposed = propose_session(files)
    if not proposed.trials:
        raise KinectEvalError(f"{root}: no C3D file found (a trial is a C3D file with its "
                              f"recordings); nothing to write")
    proposed = _with_sync_groups(root, proposed)
    name = root.resolve().name
    text = starter_manifest(name, proposed, protocol=protocol, marker_set=marker_set,
                            extra_notes=notes)
    write_manifest(target, text, overwrite=force)
    return target, proposed, notes
