"""Kinect 2 skeleton CSV (the project's own layout, see ``docs/formats.md``), and the
checks and body choice shared by every skeleton loader.

Layout: comma-separated, UTF-8; optional leading comment lines starting with ``#``
(``# kinect-eval kinect2 csv v1``, ``# sdk_version=2.0``); a header
``time_s,body_id,SpineBase_x,SpineBase_y,SpineBase_z,SpineBase_state,SpineMid_x,...`` for the
25 joints in JointType order; one row per frame and body; ``time_s`` seconds; x, y, z metres in
Kinect camera space (X to the sensor's left, Y up, Z out of the sensor); state ``0/1/2`` or
``NotTracked/Inferred/Tracked``. An empty cell (or ``nan``) is a missing coordinate. The
``_state`` columns may be left out altogether (then ``has_state`` is False).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinect_eval.errors import InputFileError, UnknownFormatError
from kinect_eval.io.atomic import write_text
from kinect_eval.io.files import decode_text, read_input_bytes, sniff_text_encoding
from kinect_eval.io.resources import load_layout
from kinect_eval.joints import JointLayout
from kinect_eval.recordings import SkeletonRecording

__all__ = ["CAMERA_RATE_HZ", "KNOWN_FORMATS", "MAGIC", "MAX_COORDINATE_M", "MAX_TIME_S",
    "NEVER_MEASURED_NOTE", "TextTable", "UNIT_SCALE_TO_M", "check_coordinates", "check_order",
    "check_rate",
    "check_skeleton", "check_time", "check_time_range", "clean_positions", "integer_column",
    "load_kinect2_csv", "numeric_block", "numeric_column", "pick_body", "read_text",
    "split_table", "units_scale", "write_kinect2_csv"]

MAGIC = "# kinect-eval kinect2 csv v1"
KNOWN_FORMATS = ("c3d", "trc", "vicon_csv", "marker_csv", "kinect2_csv", "azure_csv", "azure_json")
UNIT_SCALE_TO_M: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_STATE_NAMES = {"nottracked": 0, "inferred": 1, "tracked": 2}

#: A depth camera measures a few metres: a coordinate farther than this from its origin is
#: corruption, not a measurement (rejected with its value and place).
MAX_COORDINATE_M = 100.0
#: Time stamps beyond this many seconds (year 2286 as Unix time) cannot be a clock reading.
MAX_TIME_S = 1e10
#: Frame rates (median time step) a depth camera can have.
CAMERA_RATE_HZ = (1.0, 1000.0)


# --------------------------------------------------------------------------- text tables
@dataclass(frozen=True)
class TextTable:
    """A delimited text file split into cells: ``header`` names, ``rows`` of strings, and the
    1-based file line number of each row (``lines``); ``comments`` are the leading ``#`` lines
    without the ``#``."""

    header: list[str]
    rows: list[list[str]]
    lines: list[int]
    comments: list[str]


def read_text(path: Path) -> str:
    """The whole file as text; InputFileError when missing, not a regular file, unreadable,
    empty or binary. UTF-8 (BOM optional) and UTF-16 (BOM optional) are read."""
    raw = read_input_bytes(path)
    if not raw.strip():
        raise InputFileError(path, "empty file")
    if sniff_text_encoding(raw[:4096]) is None and b"\x00" in raw[:4096]:
        raise UnknownFormatError(
            path, f"binary content, not a text table (known formats: {', '.join(KNOWN_FORMATS)})"
        )
    return decode_text(path, raw)


def split_table(path: Path, text: str, delimiter: str) -> TextTable:
    """Split ``text`` into header and rows; a row with a wrong cell count is an error."""
    comments: list[str] = []
    header: list[str] | None = None
    rows: list[list[str]] = []
    lines: list[int] = []
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if header is None and s.startswith("#"):
            comments.append(s[1:].strip())
            continue
        cells = [c.strip() for c in line.split(delimiter)]
        if header is None:
            header = cells
            continue
        if len(cells) != len(header):
            # trailing empty delimiter tolerated
            if len(cells) == len(header) + 1 and cells[-1] == "":
                cells = cells[:-1]
            else:
                raise InputFileError(
                    path, f"line {i} has {len(cells)} fields, the header has {len(header)}"
                )
        rows.append(cells)
        lines.append(i)
    if header is None:
        raise InputFileError(path, "empty file (no header line)")
    if not rows:
        raise InputFileError(path, "no data rows after the header")
    return TextTable(header=header, rows=rows, lines=lines, comments=comments)


def numeric_column(path: Path, table: TextTable, col: int) -> np.ndarray:
    """Column ``col`` as float64 (empty / ``nan`` -> NaN); a non-number names row and column."""
    cells = [r[col] for r in table.rows]
    try:
        return np.array([c if c else "nan" for c in cells], dtype=float)
    except ValueError:
        for k, c in enumerate(cells):
            try:
                float(c or "nan")
            except ValueError:
                raise InputFileError(
                    path,
                    f"non-numeric value {c!r} at line {table.lines[k]}, "
                    f"column {table.header[col]!r}",
                ) from None
        raise


def numeric_block(path: Path, table: TextTable, cols: Sequence[int]) -> np.ndarray:
    """Columns ``cols`` as a ``(rows, len(cols))`` float64 array (see :func:`numeric_column`)."""
    sub = [[r[c] or "nan" for c in cols] for r in table.rows]
    try:
        return np.array(sub, dtype=float).reshape(len(table.rows), len(cols))
    except ValueError:
        for c in cols:
            numeric_column(path, table, c)
        raise


def integer_column(path: Path, table: TextTable, col: int) -> np.ndarray:
    """Column ``col`` as int64, exactly (Kinect 2 tracking ids are 64-bit: no float detour)."""
    out = np.empty(len(table.rows), dtype=np.int64)
    for k, r in enumerate(table.rows):
        c = r[col]
        try:
            out[k] = int(c)
        except ValueError:
            try:
                f = float(c)
            except ValueError:
                f = float("nan")
            if not (np.isfinite(f) and f == int(f)):
                raise InputFileError(
                    path, f"invalid {table.header[col]} {c!r} at line {table.lines[k]} "
                          "(expected an integer)"
                ) from None
            out[k] = int(f)
        except OverflowError:
            raise InputFileError(
                path, f"{table.header[col]} {c!r} out of range at line {table.lines[k]}"
            ) from None
    return out


# --------------------------------------------------------------------------- shared checks
def pick_body(
    path: Path, body_ids: np.ndarray, body_id: int | None
) -> tuple[int, list[str]]:
    """The body to keep: ``body_id`` if given, else the one present in most frames (ties: the
    lowest id). Returns it and notes naming the picked and the dropped bodies."""
    ids, counts = np.unique(body_ids, return_counts=True)
    present = ", ".join(f"{int(i)} ({int(n)} frames)" for i, n in zip(ids, counts, strict=True))
    if body_id is not None:
        if body_id not in ids:
            raise InputFileError(path, f"body {body_id} not in the file (bodies: {present})")
        chosen = int(body_id)
        how = "as requested"
    else:
        order = sorted(zip(ids.tolist(), counts.tolist(), strict=True), key=lambda t: (-t[1], t[0]))
        chosen = int(order[0][0])
        how = "present in most frames" if len(ids) > 1 else "the only body"
    notes = [f"body {chosen} picked ({how}); bodies in file: {present}"]
    dropped = [int(i) for i in ids if int(i) != chosen]
    if dropped:
        notes.append(f"bodies dropped: {', '.join(str(d) for d in dropped)}")
    return chosen, notes


def check_time(path: Path, time_s: np.ndarray, lines: Sequence[int], what: str) -> None:
    """Time stamps must be finite, within :data:`MAX_TIME_S` and strictly increasing; say
    where they are not."""
    bad = np.flatnonzero(~np.isfinite(time_s))
    if bad.size:
        raise InputFileError(path, f"missing or non-finite {what} at line {lines[bad[0]]}")
    check_time_range(path, time_s, [f"line {n}" for n in lines], what)
    d = np.diff(time_s)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        k = int(bad[0])
        raise InputFileError(
            path,
            f"non-increasing {what}: line {lines[k + 1]} has {time_s[k + 1]:.6g} s after "
            f"{time_s[k]:.6g} s at line {lines[k]}",
        )


def check_time_range(path: Path, time_s: np.ndarray, places: Sequence[str], what: str) -> None:
    """Reject a time stamp whose magnitude exceeds :data:`MAX_TIME_S` (1e10 s)."""
    big = np.flatnonzero(np.abs(time_s) > MAX_TIME_S)
    if big.size:
        k = int(big[0])
        raise InputFileError(
            path, f"{what} {time_s[k]:.6g} s at {places[k]} cannot be a clock reading "
                  f"(more than {MAX_TIME_S:g} s)")


def check_rate(path: Path, time_s: np.ndarray, what: str, unit_hint: str) -> None:
    """The median time step must give a depth camera's rate (:data:`CAMERA_RATE_HZ`)."""
    if time_s.size < 2:
        return
    step = float(np.median(np.diff(time_s)))
    lo, hi = CAMERA_RATE_HZ
    if step > 0 and not lo <= 1.0 / step <= hi:
        raise InputFileError(
            path, f"{what}: median time step {step:.3g} s is {1.0 / step:.3g} Hz, not a depth "
                  f"camera's rate ({lo:g}-{hi:g} Hz); {unit_hint}")


def check_coordinates(path: Path, values_m: np.ndarray, place: Callable[[int, int], str],
                      stage: str) -> None:
    """Reject coordinates that cannot be measurements; ``values_m`` is ``(rows, K)`` in metres
    in the file's column order, ``place(row, k)`` names the value and where it is.

    ``stage="infinite"``: ``inf``/``-inf`` (also a number too large for a float, ``1e400``):
    only an empty cell or ``nan`` means missing. ``stage="far"``: a finite coordinate farther
    than :data:`MAX_COORDINATE_M` from the camera.
    """
    with np.errstate(invalid="ignore"):
        bad = np.isinf(values_m) if stage == "infinite" else (
            np.isfinite(values_m) & (np.abs(values_m) > MAX_COORDINATE_M))
    if not bad.any():
        return
    r, k = (int(v) for v in np.argwhere(bad)[0])
    if stage == "infinite":
        raise InputFileError(path, f"non-finite coordinate {place(r, k)} (only an empty cell or "
                                   "nan means a missing coordinate)")
    raise InputFileError(
        path, f"coordinate {place(r, k)} is {abs(values_m[r, k]):.3g} m from the camera: not a "
              f"depth-camera measurement (limit {MAX_COORDINATE_M:g} m)")


#: how a loader's note on mapped joints that are NaN in every frame begins
NEVER_MEASURED_NOTE = "joints never measured (NaN in every frame)"


def check_skeleton(
    path: Path, layout: JointLayout, positions_m: np.ndarray, units: str,
    notes: list[str] | None = None, absent: Collection[str] = (),
) -> None:
    """Note the joints never measured and reject impossible units.

    A joint NaN in every frame is not an error here: a recording may lack joints (a Kinect 2
    export without hand joints) that nothing downstream needs. Every such joint, but those
    of ``absent`` (joints the file's own layout does not have, already noted), is listed in
    ``notes``: a mapped one with its canonical name, so that a session's validation
    (:mod:`kinect_eval.session.validate`) can tell whether an evaluated quantity needs it
    and stop there, naming it.

    Standing height: per frame the distance from the head joint to the mean of the feet
    (ankles when feet are missing); its 95th percentile over frames must be 1-2.5 m (the head
    joint sits below the crown and the foot joints above the floor, so an adult is in range
    while a factor-10 unit error is not). Skipped when no frame has head and feet.
    """
    finite = np.isfinite(positions_m).all(axis=2)
    sdk_to_canonical = {v: k for k, v in layout.canonical.items()}
    never = [layout.joints[j] for j in range(layout.n_joints) if not finite[:, j].any()]
    never = [n for n in never if n not in absent]
    mapped = [f"{n} ({sdk_to_canonical[n]})" for n in never if n in sdk_to_canonical]
    unmapped = [n for n in never if n not in sdk_to_canonical]
    if mapped and notes is not None:
        notes.append(f"{NEVER_MEASURED_NOTE}: {', '.join(mapped)}")
    if unmapped and notes is not None:
        notes.append(f"joints never measured (not used downstream): {', '.join(unmapped)}")
    head = layout.canonical_index("head")
    if head is None:
        return
    feet = [layout.canonical_index(n) for n in ("foot_l", "foot_r")]
    if any(f is None for f in feet):
        feet = [layout.canonical_index(n) for n in ("ankle_l", "ankle_r")]
    if any(f is None for f in feet):
        return
    fi = [int(f) for f in feet if f is not None]
    pts = positions_m[:, [head] + fi, :]
    with np.errstate(invalid="ignore", over="ignore"):
        near = ~(np.abs(pts) > MAX_COORDINATE_M).any(axis=(1, 2))
        if near.any():  # a few absurd samples are reported later; all absurd: units
            pts = pts[near]
        h = np.linalg.norm(pts[:, 0, :] - pts[:, 1:, :].mean(axis=1), axis=1)
    h = h[np.isfinite(h)]
    if h.size == 0:
        return
    tall = float(np.percentile(h, 95))
    if not 1.0 <= tall <= 2.5:
        raise InputFileError(
            path,
            f"units cannot be right: read as {units!r} the subject is {tall:.3g} m from head "
            "to feet (expected 1-2.5 m for a standing adult); pass units to override",
        )


def clean_positions(xyz: np.ndarray, notes: list[str]) -> np.ndarray:
    """NaN for any joint sample with a non-finite coordinate or exactly at ``(0, 0, 0)`` (the
    camera's own origin: no measurement); the count of the latter goes to ``notes``."""
    out = np.array(xyz, dtype=float)
    zero = np.all(out == 0.0, axis=2)
    out[~np.isfinite(out).all(axis=2) | zero] = np.nan
    if zero.any():
        notes.append(f"{int(zero.sum())} joint samples at exactly (0, 0, 0) read as missing")
    return out


def units_scale(path: Path, units: str | None, default: str) -> tuple[str, float]:
    u = (units or default).strip().lower()
    if u not in UNIT_SCALE_TO_M:
        raise InputFileError(path, f"unknown units {u!r} (known: {', '.join(UNIT_SCALE_TO_M)})")
    return u, UNIT_SCALE_TO_M[u]


# --------------------------------------------------------------------------- Kinect 2
def _parse_state(path: Path, table: TextTable, col: int) -> np.ndarray:
    out = np.empty(len(table.rows), dtype=np.int8)
    for k, r in enumerate(table.rows):
        c = r[col]
        v: int | None
        if c in ("0", "1", "2", "-1"):
            v = int(c)
        elif c == "":
            v = 0
        else:
            v = _STATE_NAMES.get(c.lower())
            if v is None:
                try:
                    f = float(c)
                    v = int(f) if f in (0.0, 1.0, 2.0) else None
                except ValueError:
                    v = None
        if v is None:
            raise InputFileError(
                path,
                f"invalid tracking state {c!r} at line {table.lines[k]}, column "
                f"{table.header[col]!r} (expected 0/1/2, NotTracked/Inferred/Tracked, "
                "or -1 unknown)",
            )
        out[k] = v
    return out


def load_kinect2_csv(
    path: str | Path, *, body_id: int | None = None, units: str | None = None
) -> SkeletonRecording:
    """Read a Kinect 2 skeleton CSV (layout in the module docstring).

    ``body_id`` selects a body (default: the one present in most frames, ties lowest id);
    ``units`` (``"m"`` or ``"mm"``) overrides the file's metres. Returns a SkeletonRecording of
    layout ``kinect2_25``: ``positions_m`` ``(N, 25, 3)`` metres in the camera frame, ``state``
    ``(N, 25)`` TrackingState 0/1/2 (-1 when the file has no state columns).
    """
    p = Path(path)
    text = read_text(p)
    table = split_table(p, text, ",")
    layout = load_layout("kinect2_25")
    h = table.header
    if not h or h[0] != "time_s" or "body_id" not in h:
        raise UnknownFormatError(
            p,
            "not a Kinect 2 CSV: the header must start 'time_s,body_id,SpineBase_x,...' "
            f"(known formats: {', '.join(KNOWN_FORMATS)}; known layouts: kinect2_25, azure_26, "
            "azure_32)",
        )
    index = {name: i for i, name in enumerate(h)}
    missing = [f"{j}_{a}" for j in layout.joints for a in "xyz" if f"{j}_{a}" not in index]
    if missing:
        shown = ", ".join(missing[:6]) + (", ..." if len(missing) > 6 else "")
        raise InputFileError(p, f"missing columns: {shown} ({len(missing)} in all)")
    state_cols = [f"{j}_state" for j in layout.joints]
    n_state = sum(c in index for c in state_cols)
    if 0 < n_state < len(state_cols):
        miss = [c for c in state_cols if c not in index]
        raise InputFileError(p, f"missing columns: {', '.join(miss[:6])}"
                             f"{', ...' if len(miss) > 6 else ''} (state columns are all or none)")
    has_state = n_state == len(state_cols)

    sdk_version: str | None = None
    for c in table.comments:
        if c.replace(" ", "").startswith("sdk_version="):
            sdk_version = c.split("=", 1)[1].strip() or None
    unit_name, scale = units_scale(p, units, "m")

    time_all = numeric_column(p, table, index["time_s"])
    bodies = integer_column(p, table, index["body_id"])
    check_order(p, time_all, table.lines, "time_s")
    chosen, notes = pick_body(p, bodies, body_id)
    sel = np.flatnonzero(bodies == chosen)
    sub = TextTable(table.header, [table.rows[i] for i in sel],
                    [table.lines[i] for i in sel], table.comments)
    t = time_all[sel]
    check_time(p, t, sub.lines, f"time_s of body {chosen}")
    cols = [index[f"{j}_{a}"] for j in layout.joints for a in "xyz"]
    block = numeric_block(p, sub, cols) * scale

    def place(r: int, k: int) -> str:
        return (f"{sub.rows[r][cols[k]]!r} at line {sub.lines[r]}, column "
                f"{table.header[cols[k]]!r}")

    check_coordinates(p, block, place, "infinite")
    check_rate(p, t, f"time_s of body {chosen}", "time_s must be seconds")
    xyz = clean_positions(block.reshape(len(sel), layout.n_joints, 3), notes)
    if has_state:
        state = np.stack([_parse_state(p, sub, index[c]) for c in state_cols], axis=1)
    else:
        state = np.full((len(sel), layout.n_joints), -1, dtype=np.int8)
        notes.append("no _state columns: tracking state unknown (-1)")
    if units is not None and unit_name != "m":
        notes.append(f"units {unit_name!r} used instead of the layout's metres")
    check_skeleton(p, layout, xyz, unit_name, notes)
    check_coordinates(p, block, place, "far")
    return SkeletonRecording(
        sensor_model="kinect2",
        layout=layout,
        time_s=t,
        positions_m=xyz,
        state=state,
        body_id=chosen,
        sdk_version=sdk_version,
        source=p,
        has_state=has_state,
        notes=tuple(notes),
    )


def check_order(path: Path, time_all: np.ndarray, lines: Sequence[int],
                what: str = "time stamp") -> None:
    """Every row needs a finite time stamp. Order is checked per body (:func:`check_time`):
    rows of several bodies may share a time stamp or come grouped body by body."""
    bad = np.flatnonzero(~np.isfinite(time_all))
    if bad.size:
        raise InputFileError(path, f"missing or non-finite time stamp at line {lines[bad[0]]}")
    check_time_range(path, time_all, [f"line {n}" for n in lines], what)


def _as_list(
    recordings: SkeletonRecording | Sequence[SkeletonRecording],
) -> list[SkeletonRecording]:
    recs = [recordings] if isinstance(recordings, SkeletonRecording) else list(recordings)
    if not recs:
        raise ValueError("no recordings to write")
    ids = [r.body_id for r in recs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"body ids must be unique, got {ids}")
    return recs


def _fmt(v: float, digits: int = 9) -> str:
    return "" if not np.isfinite(v) else f"{v:.{digits}f}"


def write_kinect2_csv(
    path: str | Path, recordings: SkeletonRecording | Sequence[SkeletonRecording]
) -> None:
    """Write one or several Kinect 2 recordings (one per body) as a Kinect 2 CSV, atomically.

    Rows sorted by time then body id; metres with 9 decimals; NaN as an empty cell; state
    columns written when every recording has a state.
    """
    recs = _as_list(recordings)
    layout = load_layout("kinect2_25")
    for r in recs:
        if r.layout.joints != layout.joints:
            raise ValueError(f"recording of layout {r.layout.name} is not kinect2_25")
    with_state = all(r.has_state for r in recs)
    header = ["time_s", "body_id"]
    for j in layout.joints:
        header += [f"{j}_x", f"{j}_y", f"{j}_z"] + ([f"{j}_state"] if with_state else [])
    sdk = next((r.sdk_version for r in recs if r.sdk_version), None)
    out = [MAGIC] + ([f"# sdk_version={sdk}"] if sdk else []) + [",".join(header)]
    rows: list[tuple[float, int, str]] = []
    # one %-template per row ("%.9f" is what f"{v:.9f}" prints); a row with a NaN position
    # is formatted cell by cell (NaN as an empty cell)
    cell = "%.9f,%.9f,%.9f" + (",%d" if with_state else "")
    template = "%.9f,%d," + ",".join([cell] * layout.n_joints)
    for r in recs:
        pos = np.asarray(r.positions_m, dtype=float)
        finite = np.isfinite(pos).reshape(r.n_frames, -1).all(axis=1)
        if with_state:
            vals = np.concatenate([pos, np.asarray(r.state, dtype=float)[:, :, None]], axis=2)
        else:
            vals = pos
        flat = vals.reshape(r.n_frames, -1).tolist()
        body = int(r.body_id)
        for i, t in enumerate(r.time_s.tolist()):
            if finite[i]:
                line = template % (t, body, *flat[i])
            else:
                cells = [f"{t:.9f}", str(body)]
                for k in range(layout.n_joints):
                    cells += [_fmt(v) for v in r.positions_m[i, k]]
                    if with_state:
                        cells.append(str(int(r.state[i, k])))
                line = ",".join(cells)
            rows.append((float(t), body, line))
    rows.sort(key=lambda t: (t[0], t[1]))
    out += [t[2] for t in rows]
    write_text(path, "\n".join(out) + "\n")
