"""Check a whole session before any long work: every file loads, fits the others and the marker set.

:func:`validate_session` loads every C3D and skeleton recording a
:class:`~kinect_eval.session.manifest.Session` names, catching each file's
:class:`~kinect_eval.errors.KinectEvalError` so that ALL problems are listed, not only the
first, and returns a :class:`ValidationReport`: one row per trial and source (the C3D, then
each sensor), the problems (which make the session unusable) and warnings (worth reading, not
blocking). ``report.raise_if_problems()`` raises :class:`~kinect_eval.errors.ValidationFailed`.

Per row: frames, rate, span (last minus first time stamp, s), overlap in time with the trial's
C3D (camera time mapped to mocap time as ``t_cam - offset`` with the manifest's offset, clock
``offset``; without one the raw clocks are compared, clock ``raw``), the markers the marker set
needs that the C3D lacks (or never has a valid sample of), and the share of the study's 15
retained joints' samples by tracking state (Kinect 2), by confidence (Azure >= 0.9.4), or
``no state``.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval.errors import KinectEvalError, ValidationFailed
from kinect_eval.fusion.engine import FUSED_JOINTS, check_length_settings
from kinect_eval.io.detect import load_markers, load_skeleton
from kinect_eval.io.files import input_problem
from kinect_eval.io.kinect2_csv import NEVER_MEASURED_NOTE
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS
from kinect_eval.recordings import MarkerRecording, SkeletonRecording
from kinect_eval.reference.markersets import load_marker_set
from kinect_eval.session.manifest import SensorSpec, Session, TrialSpec
from kinect_eval.session.protocol import Protocol
from kinect_eval.session.protocol_file import load_protocol

__all__ = ["ValidationReport", "ValidationRow", "format_table", "joint_uses",
           "never_measured", "state_shares", "validate_session"]


@dataclass(frozen=True)
class ValidationRow:
    """One trial x source line of the validation table.

    ``source`` is ``"c3d"`` or a sensor id; ``kind`` ``"c3d"``, ``"kinect2"`` or
    ``"azure_kinect"``; ``status`` ``"ok"``, ``"missing"`` (no such file) or ``"error"`` (it
    did not load). Time figures are seconds; ``overlap_s`` is None for the C3D row and when
    either side did not load. ``state_shares`` is ``((level name, share 0..1), ...)``, empty
    with ``state_kind == "none"``.
    """

    trial: str
    source: str
    kind: str
    path: Path
    status: str
    frames: int | None = None
    rate_hz: float | None = None
    span_s: float | None = None
    start_s: float | None = None
    overlap_s: float | None = None
    clock: str = ""
    offset_s: float | None = None
    missing_markers: tuple[str, ...] = ()
    state_kind: str = ""
    state_shares: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class ValidationReport:
    """The outcome of :func:`validate_session`.

    ``recordings`` maps ``(trial id, source)`` to the loaded recording when asked for with
    ``keep_recordings=True``, else it is empty. (A run does not use it: it reads each file
    once through :func:`kinect_eval.io.detect.loaded_once`, which its worker processes
    inherit.)
    ``warnings`` are worth a look but do not stop a run; ``notes`` are what the loaders
    reported doing (body picked, lines dropped), each prefixed with its file.
    """

    session: Session
    rows: tuple[ValidationRow, ...]
    problems: tuple[str, ...]
    warnings: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    required_markers: tuple[str, ...] = ()
    recordings: dict[tuple[str, str], MarkerRecording | SkeletonRecording] = field(
        default_factory=dict)
    #: the session's protocol, read once (None when it could not be read: see ``problems``)
    protocol: Protocol | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def row(self, trial: str, source: str) -> ValidationRow:
        """The row of ``trial`` and ``source`` (``"c3d"`` or a sensor id); KeyError if none."""
        for r in self.rows:
            if r.trial == trial and r.source == source:
                return r
        raise KeyError((trial, source))

    def table(self) -> str:
        return format_table(self.rows)

    def raise_if_problems(self) -> None:
        """Raise :class:`ValidationFailed` listing every problem, when there is any."""
        if self.problems:
            raise ValidationFailed(list(self.problems))


def state_shares(rec: SkeletonRecording,
                 joints: Sequence[str] = RETAINED_JOINTS) -> tuple[str, tuple[tuple[str, float],
                                                                           ...]]:
    """``(state_kind, ((level, share), ...))`` over the samples of ``joints`` the layout maps.

    Levels are the layout's names in value order (Kinect 2 NotTracked/Inferred/Tracked, Azure
    NONE/LOW/MEDIUM/HIGH), then ``NaN``: the share whose position is missing whatever its
    state, when there is any. Without a state in the file: ``("none", ())`` (plus NaN share).
    """
    mapped = [j for j in joints if rec.layout.canonical_index(j) is not None]
    idx = [rec.layout.canonical_index(j) for j in mapped]
    cols = [i for i in idx if i is not None]
    pos = rec.positions_m[:, cols, :]
    total = pos.shape[0] * pos.shape[1]
    shares: list[tuple[str, float]] = []
    if total == 0:
        return ("none" if not rec.has_state else rec.layout.state_kind), ()
    finite = np.isfinite(pos).all(axis=2)
    kind = rec.layout.state_kind if rec.has_state else "none"
    if kind != "none" and rec.layout.state_levels:
        st = rec.state[:, cols]
        for value, level in enumerate(rec.layout.state_levels):
            shares.append((level, float(np.count_nonzero(finite & (st == value))) / total))
    n_nan = int(np.count_nonzero(~finite))
    if n_nan:
        shares.append(("NaN", n_nan / total))
    return kind, tuple(shares)


def joint_uses(joint: str) -> list[str]:
    """What of a run needs the canonical ``joint``: ``Table 2`` (the 15 retained joints),
    ``the body frame`` (spine base, hips, neck), ``Table 3 (<segments>)`` and ``the fusion``
    (its 18 joints, :data:`kinect_eval.fusion.engine.FUSED_JOINTS`); empty when nothing
    does (hands, clavicles, spine chest: a recording may lack them)."""
    from kinect_eval.reference.bodyframe import BODY_FRAME_JOINTS

    uses = []
    if joint in RETAINED_JOINTS:
        uses.append("Table 2")
    if joint in BODY_FRAME_JOINTS:
        uses.append("the body frame")
    segs = [name for name, ends in SEGMENTS.items() if joint in ends]
    if segs:
        uses.append(f"Table 3 ({', '.join(segs)})")
    if joint in FUSED_JOINTS:
        uses.append("the fusion")
    return uses


def never_measured(rec: SkeletonRecording) -> dict[str, str]:
    """Canonical joint -> SDK name of the joints ``rec``'s layout maps that are NaN in every
    frame (layout order)."""
    out = {}
    for sdk_index, sdk in enumerate(rec.layout.joints):
        canonical = next((c for c, s in rec.layout.canonical.items() if s == sdk), None)
        if canonical is not None and not np.isfinite(rec.positions_m[:, sdk_index]).all(
                axis=-1).any():
            out[canonical] = sdk
    return out


def _check_joints(found: _Findings, path: Path, rec: SkeletonRecording) -> None:
    """A joint never measured: a problem naming it when a table, the body frame or the
    fusion needs it, else a note (the run goes on without it)."""
    missing = never_measured(rec)
    needed = {c: sdk for c, sdk in missing.items() if joint_uses(c)}
    for c, sdk in needed.items():
        uses = joint_uses(c)
        what = uses[0] if len(uses) == 1 else ", ".join(uses[:-1]) + " and " + uses[-1]
        found.problems.append(f"{path}: joint {sdk} ({c}) is missing (NaN) in every frame; "
                              f"{what} need{'s' if len(uses) == 1 else ''} it")
    spare = [f"{sdk} ({c})" for c, sdk in missing.items() if c not in needed]
    if spare:
        found.notes.append(f"{path}: {NEVER_MEASURED_NOTE}: {', '.join(spare)}; no table, "
                           "figure or fusion uses them: the run goes on without them")


def _span(time_s: np.ndarray) -> tuple[float, float]:
    return float(time_s[0]), float(time_s[-1])


@dataclass
class _Findings:
    """What validation collects while it walks a session (assembled into the report)."""

    fname: str
    keep_recordings: bool
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    rows: list[ValidationRow] = field(default_factory=list)
    kept: dict[tuple[str, str], MarkerRecording | SkeletonRecording] = field(
        default_factory=dict)


def validate_session(session: Session, *, keep_recordings: bool = False,
                     protocol: Protocol | None = None) -> ValidationReport:
    """Load and cross-check every file of ``session``; never raises for a bad file.

    Problems name the file (and the manifest key for a missing one). Use
    ``report.raise_if_problems()`` to stop on them. The session's protocol file is read once
    (:func:`kinect_eval.session.protocol_file.load_protocol`, unless ``protocol`` is given) and
    kept in
    ``report.protocol`` for the run.
    """
    found = _Findings(fname=session.manifest_path.name, keep_recordings=keep_recordings)
    if protocol is None:
        try:
            protocol = load_protocol(session.protocol_path)
        except KinectEvalError as exc:
            found.problems.append(f"{found.fname}: session.protocol: {exc}")
    if protocol is not None:
        try:  # the [fusion] lengths against the human model, before any long work
            check_length_settings(protocol.fusion)
        except KinectEvalError as exc:
            found.problems.append(f"{session.protocol_path.name}: {exc}")
    required: tuple[str, ...] = ()
    try:
        required = tuple(load_marker_set(session.marker_set).required_labels())
    except KinectEvalError as exc:
        found.problems.append(f"{found.fname}: session.marker_set: {exc}")

    for ti, trial in enumerate(session.trials):
        where = f"trials[{ti}]"
        if protocol is not None:
            _check_task(found, session, trial, where, protocol.tasks)
        markers = _check_mocap(found, session, trial, where, required)
        seen_paths: dict[Path, str] = {}
        for sensor in session.sensors:
            _check_recording(found, trial, sensor, where, markers, seen_paths)

    return ValidationReport(session=session, rows=tuple(found.rows),
                            problems=tuple(found.problems), warnings=tuple(found.warnings),
                            notes=tuple(found.notes), required_markers=required,
                            recordings=found.kept, protocol=protocol)


def _check_task(found: _Findings, session: Session, trial: TrialSpec, where: str,
                tasks: Sequence[str]) -> None:
    """A trial's task must be one of the protocol's (with a close match suggested)."""
    if trial.task in tasks:
        return
    hint = difflib.get_close_matches(trial.task, tasks, n=1, cutoff=0.5)
    did = f"; did you mean {hint[0]!r}?" if hint else ""
    found.problems.append(f"{found.fname}: {where}.task: {trial.task!r} is not a task of the "
                          f"protocol {session.protocol_path.name} (tasks: "
                          f"{', '.join(tasks)}){did}")


def _check_mocap(found: _Findings, session: Session, trial: TrialSpec, where: str,
                 required: Sequence[str]) -> MarkerRecording | None:
    """Load a trial's marker file; its row, and problems for markers the set needs."""
    row: dict[str, Any] = {"trial": trial.id, "source": "c3d", "kind": "c3d", "path": trial.c3d}
    problem = input_problem(trial.c3d)
    if problem is not None:
        found.problems.append(_not_a_file(found.fname, f"{where}.c3d", trial.c3d, problem))
        found.rows.append(ValidationRow(status="missing", **row))
        return None
    try:
        markers = load_markers(trial.c3d, subject=session.subject)
    except KinectEvalError as exc:
        found.problems.append(str(exc))
        found.rows.append(ValidationRow(status="error", **row))
        return None
    if found.keep_recordings:
        found.kept[(trial.id, "c3d")] = markers
    missing = tuple(lab for lab in required if lab not in markers.labels)
    never = tuple(lab for lab in required if lab in markers.labels
                  and not bool(markers.valid[:, markers.labels.index(lab)].any()))
    if missing:
        found.problems.append(
            f"{trial.c3d}: lacks {len(missing)} marker(s) the marker set "
            f"{session.marker_set!r} needs: {', '.join(missing)}")
    if never:
        found.problems.append(
            f"{trial.c3d}: marker(s) the marker set {session.marker_set!r} needs have "
            f"no valid sample: {', '.join(never)}")
    found.notes.extend(f"{trial.c3d}: {note}" for note in markers.notes)
    if markers.n_frames < 2:
        found.problems.append(f"{trial.c3d}: only {markers.n_frames} frame(s)")
    t0, t1 = _span(markers.time_s) if markers.n_frames else (np.nan, np.nan)
    found.rows.append(ValidationRow(
        status="ok", frames=markers.n_frames, rate_hz=float(markers.rate_hz),
        span_s=t1 - t0, start_s=t0, missing_markers=missing + never, **row))
    return markers


def _check_recording(found: _Findings, trial: TrialSpec, sensor: SensorSpec, where: str,
                     markers: MarkerRecording | None, seen_paths: dict[Path, str]) -> None:
    """Load one sensor's recording of a trial; its row, and its overlap with the mocap."""
    path = trial.recordings.get(sensor.id)
    if path is None:  # cannot happen for a loaded Session; keep the table whole
        return
    rwhere = f"{where}.recordings.{sensor.id}"
    base: dict[str, Any] = {"trial": trial.id, "source": sensor.id, "kind": sensor.model,
                            "path": path}
    if path in seen_paths:
        found.problems.append(f"{found.fname}: {rwhere}: same file as sensor "
                              f"{seen_paths[path]!r} of this trial: {path}")
    seen_paths.setdefault(path, sensor.id)
    problem = input_problem(path)
    if problem is not None:
        found.problems.append(_not_a_file(found.fname, rwhere, path, problem))
        found.rows.append(ValidationRow(status="missing", **base))
        return
    try:
        rec = load_skeleton(path, sensor_model=sensor.model, sdk_version=sensor.sdk_version,
                            units=sensor.units)
    except KinectEvalError as exc:
        found.problems.append(str(exc))
        found.rows.append(ValidationRow(status="error", **base))
        return
    if found.keep_recordings:
        found.kept[(trial.id, sensor.id)] = rec
    if rec.sensor_model != sensor.model:
        found.problems.append(f"{path}: holds a {rec.sensor_model} recording but sensor "
                              f"{sensor.id!r} is a {sensor.model} (sensors[].model)")
    # the loader lists the joints never measured; whether that matters is said here
    found.notes.extend(f"{path}: {note}" for note in rec.notes
                       if not note.startswith(NEVER_MEASURED_NOTE))
    _check_joints(found, path, rec)
    n = rec.n_frames
    if n < 2:
        found.problems.append(f"{path}: only {n} frame(s)")
    k0, k1 = _span(rec.time_s) if n else (np.nan, np.nan)
    offset = trial.time_offset(sensor.id)
    shift = 0.0 if offset is None else offset
    overlap: float | None = None
    if markers is not None and markers.n_frames and n:
        c0, c1 = _span(markers.time_s)
        m0, m1 = k0 - shift, k1 - shift
        overlap = max(0.0, min(c1, m1) - max(c0, m0))
        if overlap <= 0.0:
            msg = (f"{path}: no overlap in time with {trial.c3d.name} "
                   f"(camera {m0:.3f}..{m1:.3f} s on the mocap clock, mocap "
                   f"{c0:.3f}..{c1:.3f} s)")
            if offset is None:
                found.warnings.append(msg + " on raw clocks; no time_offsets_s."
                                      f"{sensor.id} in the manifest, so it will be estimated")
            else:
                found.problems.append(msg + f" with time_offsets_s.{sensor.id} = {offset} s")
    kind, shares = state_shares(rec)
    found.rows.append(ValidationRow(
        status="ok", frames=n, rate_hz=rec.rate_hz, span_s=k1 - k0, start_s=k0 - shift,
        overlap_s=overlap, clock="raw" if offset is None else "offset", offset_s=offset,
        state_kind=kind, state_shares=shares, **base))


def _not_a_file(fname: str, key: str, path: Path, problem: str) -> str:
    """``session.toml: KEY: file not found: PATH`` or ``session.toml: KEY: PATH is a FIFO...``"""
    if problem == "file not found":
        return f"{fname}: {key}: file not found: {path}"
    return f"{fname}: {key}: {path} {problem}"


def _fmt(x: float | None, spec: str) -> str:
    if x is None or not np.isfinite(x):
        return "-"
    return format(x, spec)


def _states_text(r: ValidationRow) -> str:
    if r.kind == "c3d":
        return ""
    if r.status != "ok":
        return ""
    parts = [f"{lvl} {100.0 * s:.0f}%" for lvl, s in r.state_shares]
    if r.state_kind == "none":
        return "no state" + (f" ({', '.join(parts)})" if parts else "")
    return ", ".join(parts)


def format_table(rows: Sequence[ValidationRow]) -> str:
    """The validation table as aligned text, one line per row, with a header."""
    header = ("trial", "source", "status", "frames", "rate_hz", "span_s", "overlap_s",
              "missing_markers", "states (15 retained joints)")
    lines: list[tuple[str, ...]] = [header]
    for r in rows:
        overlap = ""
        if r.kind != "c3d":
            overlap = _fmt(r.overlap_s, ".2f")
            if r.clock:
                overlap += f" ({r.clock})"
        missing = ""
        if r.kind == "c3d" and r.status == "ok":
            missing = ", ".join(r.missing_markers) if r.missing_markers else "none"
        lines.append((
            r.trial, r.source if r.kind == "c3d" else f"{r.source} ({r.kind})", r.status,
            "-" if r.frames is None else str(r.frames), _fmt(r.rate_hz, ".2f"),
            _fmt(r.span_s, ".2f"), overlap, missing, _states_text(r),
        ))
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    out = []
    for line in lines:
        out.append("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())
    return "\n".join(out)
