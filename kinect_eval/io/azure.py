"""Azure Kinect body-tracking files: the azure-kinect-mkv-extractor CSV and the SDK sample
``offline_processor`` JSON. Positions in the files are millimetres in the depth camera frame
(X right, Y down, Z forward); they are returned in metres, same axes.

CSV (``;``-separated, CRLF or LF): ``timestamp`` (microseconds), ``body_idx``, then per joint
``NAME (c)`` (confidence 0..3, optional), ``NAME (x)``, ``NAME (y)``, ``NAME (z)`` in mm. 32 joints
give layout ``azure_32`` (SDK >= 0.9.4), 26 joints ``azure_26``; ``SPINE_NAVAL`` and
``SPINE_NAVEL`` are both accepted. A line with ``body_idx = -1`` (no body seen) is dropped and
counted in ``notes``.

JSON (``offline_processor``): ``k4abt_sdk_version``, ``joint_names``, ``frames[]`` with
``timestamp_usec``, ``bodies[]`` with ``body_id`` and ``joint_positions`` (J x 3, mm). It has no
confidence: ``has_state`` is False, ``state`` -1, and ``notes`` says so.

Several bodies: the one present in most frames is kept (ties: lowest id) unless ``body_id``
is given; ``notes`` names the picked and dropped bodies.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval.errors import InputFileError, UnknownFormatError
from kinect_eval.io.atomic import write_text
from kinect_eval.io.kinect2_csv import (
    KNOWN_FORMATS,
    TextTable,
    _as_list,
    check_coordinates,
    check_order,
    check_rate,
    check_skeleton,
    check_time,
    check_time_range,
    clean_positions,
    integer_column,
    numeric_block,
    numeric_column,
    pick_body,
    read_text,
    split_table,
    units_scale,
)
from kinect_eval.io.resources import load_layout
from kinect_eval.joints import JointLayout
from kinect_eval.recordings import SkeletonRecording

__all__ = ["layout_for", "load_azure_csv", "load_azure_json", "write_azure_csv", "write_azure_json"]

_COL = re.compile(r"^(.+?)\s*\(([cxyzw])\)$")
_LAYOUTS = ("azure_26", "azure_32")


def _version_tuple(v: str) -> tuple[int, ...]:
    out: list[int] = []
    for part in re.split(r"[.\-+]", v.strip()):
        if not part.isdigit():
            break
        out.append(int(part))
    return tuple(out)


def layout_for(
    path: Path, joint_names: Sequence[str], sdk_version: str | None
) -> JointLayout:
    """The Azure layout whose joints are ``joint_names`` (aliases accepted); checks that an
    ``sdk_version`` agrees (< 0.9.4: 26 joints, else 32)."""
    names = [n.strip().upper() for n in joint_names]
    found: JointLayout | None = None
    for lname in _LAYOUTS:
        lay = load_layout(lname)
        if len(names) != lay.n_joints:
            continue
        try:
            idx = sorted(lay.index_of(n) for n in names)
        except ValueError:
            continue
        if idx == list(range(lay.n_joints)):
            found = lay
            break
    if found is None:
        raise UnknownFormatError(
            path,
            f"unknown Azure Kinect joint layout: {len(names)} joints "
            f"({', '.join(names[:4])}{', ...' if len(names) > 4 else ''}); known layouts: "
            "azure_26 (SDK 0.9.0-0.9.3, 26 joints), azure_32 (SDK >= 0.9.4, 32 joints)",
        )
    if sdk_version:
        vt = _version_tuple(sdk_version)
        expect = "azure_26" if vt and vt < (0, 9, 4) else "azure_32"
        if vt and expect != found.name:
            raise InputFileError(
                path,
                f"SDK version {sdk_version} means layout {expect}, but the file has "
                f"{found.n_joints} joints ({found.name})",
            )
    return found


def _read_csv_table(p: Path) -> TextTable:
    """The cells of an Azure CSV (``;`` or ``,`` as its first line has more of), its
    header checked to start ``timestamp;body_idx``."""
    text = read_text(p)
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    delim = ";" if first.count(";") >= first.count(",") else ","
    table = split_table(p, text, delim)
    h = table.header
    if len(h) < 2 or h[0].lower() != "timestamp" or h[1].lower() != "body_idx":
        raise UnknownFormatError(
            p,
            "not an Azure Kinect CSV: the header must start 'timestamp;body_idx;' "
            f"(known formats: {', '.join(KNOWN_FORMATS)})",
        )
    return table


def _joint_columns(p: Path, header: Sequence[str]
                   ) -> tuple[list[str], dict[tuple[str, str], int], int]:
    """The joints of the header (file order), ``(joint, "c"|"x"|"y"|"z") -> column``, and
    how many joints have a confidence column (all or none; every joint has x, y, z)."""
    joints: list[str] = []
    cols: dict[tuple[str, str], int] = {}
    for i, name in enumerate(header[2:], start=2):
        m = _COL.match(name)
        if m is None:
            raise InputFileError(p, f"unexpected column {name!r} (expected 'JOINT (x)' etc.)")
        j, a = m.group(1).strip().upper(), m.group(2)
        if a == "w":
            raise UnknownFormatError(
                p, "joint orientations (quaternion 'JOINT (w)' columns), not positions: "
                   "give the positions CSV"
            )
        if j not in joints:
            joints.append(j)
        cols[(j, a)] = i
    missing = [f"{j} ({a})" for j in joints for a in "xyz" if (j, a) not in cols]
    if missing:
        raise InputFileError(p, f"missing columns: {', '.join(missing[:6])}"
                             f"{', ...' if len(missing) > 6 else ''}")
    n_c = sum((j, "c") in cols for j in joints)
    if 0 < n_c < len(joints):
        miss = [f"{j} (c)" for j in joints if (j, "c") not in cols]
        raise InputFileError(p, f"missing columns: {', '.join(miss[:6])} (confidence columns "
                             "are all or none)")
    return joints, cols, n_c


def _lines_with_a_body(p: Path, table: TextTable
                       ) -> tuple[TextTable, np.ndarray, list[str]]:
    """The table without its ``body_idx = -1`` lines (no body seen), the body index of each
    line left, and the note counting the dropped lines (if any)."""
    bodies = integer_column(p, table, 1)
    notes: list[str] = []
    empty = bodies == -1
    if empty.any():
        notes.append(f"{int(empty.sum())} lines with body_idx -1 (no body seen) dropped")
    keep = np.flatnonzero(~empty)
    if keep.size == 0:
        raise InputFileError(p, "no body in any frame (every line has body_idx -1)")
    table = TextTable(table.header, [table.rows[i] for i in keep],
                      [table.lines[i] for i in keep], table.comments)
    return table, bodies[keep], notes


def _confidence_state(p: Path, sub: TextTable, cols: Mapping[tuple[str, str], int],
                      joints: Sequence[str], order: Sequence[int], layout: JointLayout,
                      has_state: bool, notes: list[str]) -> np.ndarray:
    """``(n, J)`` int8 state of the lines ``sub`` in ``layout`` order: the confidence 0..3
    of the ``(c)`` columns, or -1 (noted) without them."""
    state = np.full((len(sub.rows), layout.n_joints), -1, dtype=np.int8)
    if has_state:
        conf = numeric_block(p, sub, [cols[(j, "c")] for j in joints])
        ok = np.isfinite(conf) & np.isin(conf, (0.0, 1.0, 2.0, 3.0))
        if not ok.all():
            r, c = np.argwhere(~ok)[0]
            raise InputFileError(
                p, f"invalid confidence {sub.rows[r][cols[(joints[c], 'c')]]!r} at line "
                   f"{sub.lines[r]}, column '{joints[c]} (c)' (expected 0, 1, 2 or 3)"
            )
        state[:, order] = conf.astype(np.int8)
    else:
        notes.append("no confidence columns: state unknown (-1)")
    return state


def load_azure_csv(
    path: str | Path,
    *,
    sdk_version: str | None = None,
    body_id: int | None = None,
    units: str | None = None,
) -> SkeletonRecording:
    """Read an azure-kinect-mkv-extractor CSV (layout in the module docstring).

    Returns a SkeletonRecording: ``time_s`` ``(N,)`` = timestamp / 1e6 (camera clock),
    ``positions_m`` ``(N, J, 3)`` metres (file mm unless ``units`` overrides), ``state`` the
    confidence 0..3 (-1 without ``(c)`` columns).
    """
    p = Path(path)
    table = _read_csv_table(p)
    joints, cols, n_c = _joint_columns(p, table.header)
    layout = layout_for(p, joints, sdk_version)
    has_state = n_c == len(joints) and layout.state_kind != "none"

    table, bodies, notes = _lines_with_a_body(p, table)
    t_us = numeric_column(p, table, 0)
    t_all = t_us * 1e-6
    check_order(p, t_all, table.lines, "timestamp")
    chosen, bnotes = pick_body(p, bodies, body_id)
    notes += bnotes
    sel = np.flatnonzero(bodies == chosen)
    sub = TextTable(table.header, [table.rows[i] for i in sel],
                    [table.lines[i] for i in sel], table.comments)
    t = t_all[sel]
    check_time(p, t, sub.lines, f"timestamp of body {chosen}")
    unit_name, scale = units_scale(p, units, "mm")
    order = [layout.index_of(j) for j in joints]  # file joint k -> layout index
    xyz_cols = [cols[(j, a)] for j in joints for a in "xyz"]
    block = numeric_block(p, sub, xyz_cols) * scale

    def place(r: int, k: int) -> str:
        return (f"{sub.rows[r][xyz_cols[k]]!r} at line {sub.lines[r]}, column "
                f"{table.header[xyz_cols[k]]!r}")

    check_coordinates(p, block, place, "infinite")
    check_rate(p, t, f"timestamp of body {chosen}", "timestamp must be microseconds")
    xyz = np.full((len(sel), layout.n_joints, 3), np.nan)
    xyz[:, order, :] = block.reshape(len(sel), len(joints), 3)
    xyz = clean_positions(xyz, notes)
    state = _confidence_state(p, sub, cols, joints, order, layout, has_state, notes)
    if units is not None and unit_name != "mm":
        notes.append(f"units {unit_name!r} used instead of the file's mm")
    check_skeleton(p, layout, xyz, unit_name, notes)
    check_coordinates(p, block, place, "far")
    return SkeletonRecording(
        sensor_model="azure_kinect",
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


class _ConstantFound(Exception):
    pass


def _no_constant(name: str) -> float:
    """JSON's non-standard literals: ``NaN`` is a missing value, ``Infinity`` is refused."""
    if name == "NaN":
        return float("nan")
    raise _ConstantFound(name)


def _num(p: Path, v: Any, where: str) -> float:
    if v is None:
        return float("nan")
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputFileError(p, f"non-numeric value {v!r} at {where}")
    return float(v)


def _positions(p: Path, jp: list[Any] | np.ndarray, w: str) -> np.ndarray:
    """``joint_positions`` as a float array; ``null`` -> NaN; a non-number names its place."""
    if isinstance(jp, np.ndarray):  # compacted while parsing (:func:`_compact_frame`)
        return jp
    if all(type(v) in (int, float) for xyz in jp if isinstance(xyz, list) for v in xyz):
        try:
            return np.array(jp, dtype=float)
        except ValueError:
            raise InputFileError(p, f"{w}.joint_positions must be [x, y, z] lists") from None
    try:
        return np.array([[_num(p, v, f"{w}.joint_positions[{k}]") for v in xyz]
                         for k, xyz in enumerate(jp)], dtype=float)
    except (TypeError, ValueError):
        raise InputFileError(p, f"{w}.joint_positions must be [x, y, z] lists") from None


_WS = re.compile(r"[ \t\n\r]*")


def _skip_ws(text: str, i: int) -> int:
    """The index of the first non-whitespace character of ``text`` from ``i`` (JSON's)."""
    m = _WS.match(text, i)
    return m.end() if m else i


def _compact_frame(fr: Any) -> Any:
    """One parsed frame with only what :func:`_json_bodies` reads: ``timestamp_usec`` and each
    body's ``body_id`` and ``joint_positions`` (an all-number ``(J, 3)`` list as a float
    array). Anything else in the frame (orientations, ...) is dropped; a frame or body that
    is not a plain one is kept as parsed, for :func:`_json_bodies` to name its problem."""
    if not isinstance(fr, dict) or not isinstance(fr.get("bodies", []), list):
        return fr
    bodies = []
    for b in fr.get("bodies", []):
        if isinstance(b, dict) and "body_id" in b and "joint_positions" in b:
            jp = b["joint_positions"]
            if isinstance(jp, list) and jp and all(
                    isinstance(xyz, list) and len(xyz) == 3
                    and all(type(v) in (int, float) for v in xyz) for xyz in jp):
                jp = np.array(jp, dtype=float).reshape(len(jp), 3)
            b = {"body_id": b["body_id"], "joint_positions": jp}
        bodies.append(b)
    out = {"bodies": bodies}
    if "timestamp_usec" in fr:
        out["timestamp_usec"] = fr["timestamp_usec"]
    return out


def _parse_frames_one_by_one(text: str) -> dict[str, Any] | None:
    """The top-level object of an offline_processor JSON, each element of ``frames`` parsed
    and compacted (:func:`_compact_frame`) in turn, so that the whole file's Python objects
    never exist at once (json.loads of a 2-minute file held ~50 MB of them). None for
    anything but a plain ``{...}`` document whose ``frames`` is an array, or on any error:
    the caller then parses the whole text, which names the error as before."""
    dec = json.JSONDecoder(parse_constant=_no_constant)
    doc: dict[str, Any] = {}
    try:
        i = _skip_ws(text, 0)
        if text[i:i + 1] != "{":
            return None
        i = _skip_ws(text, i + 1)
        while text[i:i + 1] != "}":
            key, i = dec.raw_decode(text, i)
            if not isinstance(key, str):
                return None
            i = _skip_ws(text, i)
            if text[i:i + 1] != ":":
                return None
            i = _skip_ws(text, i + 1)
            if key == "frames" and text[i:i + 1] == "[":
                frames: list[Any] = []
                i = _skip_ws(text, i + 1)
                if text[i:i + 1] == "]":
                    i += 1
                else:
                    while True:
                        fr, i = dec.raw_decode(text, i)
                        frames.append(_compact_frame(fr))
                        i = _skip_ws(text, i)
                        if text[i:i + 1] == "]":
                            i += 1
                            break
                        if text[i:i + 1] != ",":
                            return None
                        i = _skip_ws(text, i + 1)
                doc[key] = frames
            else:
                doc[key], i = dec.raw_decode(text, i)
            i = _skip_ws(text, i)
            if text[i:i + 1] == ",":
                i = _skip_ws(text, i + 1)
                if text[i:i + 1] == "}":  # a trailing comma: json.loads refuses it
                    return None
            elif text[i:i + 1] != "}":
                return None
        if _skip_ws(text, i + 1) != len(text):  # trailing data: json.loads refuses it
            return None
    except (json.JSONDecodeError, _ConstantFound, RecursionError, ValueError):
        return None
    return doc


def _read_json(p: Path) -> Any:
    """The parsed JSON of ``p``; bad JSON, NaN-like constants and deep nesting are one-line
    errors naming the file. The frames of an offline_processor file are parsed one by one
    and compacted (:func:`_parse_frames_one_by_one`)."""
    text = read_text(p)
    doc = _parse_frames_one_by_one(text)
    if doc is not None:
        return doc
    try:
        return json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise InputFileError(p, f"not valid JSON: {exc.msg} at line {exc.lineno}") from None
    except _ConstantFound as exc:
        raise InputFileError(p, f"non-standard JSON value {exc.args[0]} (a missing coordinate "
                                "is null or NaN)") from None
    except RecursionError:
        raise InputFileError(p, "not usable JSON: arrays or objects nested too deep") from None


def _json_bodies(p: Path, frames: list[Any], n_names: int
                 ) -> tuple[list[float], list[int], list[int], list[str], list[np.ndarray], int]:
    """Every body of every frame, checked: its time (s), body id, frame index, place in the
    file, ``(J_file, 3)`` positions as written; and the number of frames without a body."""
    times: list[float] = []
    bodies: list[int] = []
    where: list[int] = []
    body_at: list[str] = []
    blocks: list[np.ndarray] = []
    n_empty = 0
    for fi, fr in enumerate(frames):
        if not isinstance(fr, dict) or "timestamp_usec" not in fr:
            raise InputFileError(p, f"missing key 'timestamp_usec' in frames[{fi}]")
        ts = _num(p, fr["timestamp_usec"], f"frames[{fi}].timestamp_usec")
        blist = fr.get("bodies", [])
        if not isinstance(blist, list):
            raise InputFileError(p, f"'bodies' of frames[{fi}] must be a list")
        if not blist:
            n_empty += 1
        for bi, b in enumerate(blist):
            w = f"frames[{fi}].bodies[{bi}]"
            if not isinstance(b, dict) or "body_id" not in b or "joint_positions" not in b:
                raise InputFileError(p, f"missing key 'body_id' or 'joint_positions' in {w}")
            jp = b["joint_positions"]
            if not isinstance(jp, (list, np.ndarray)) or len(jp) != n_names:
                raise InputFileError(
                    p, f"{w}.joint_positions has "
                       f"{len(jp) if isinstance(jp, (list, np.ndarray)) else '?'} "
                       f"entries, joint_names has {n_names}"
                )
            arr = _positions(p, jp, w)
            if arr.shape != (n_names, 3):
                raise InputFileError(p, f"{w}.joint_positions must be [x, y, z] lists")
            bid = b["body_id"]
            if isinstance(bid, bool) or not isinstance(bid, int):
                raise InputFileError(p, f"non-integer body_id {bid!r} at {w}")
            times.append(ts * 1e-6)
            bodies.append(bid)
            where.append(fi)
            body_at.append(w)
            blocks.append(arr)
    return times, bodies, where, body_at, blocks, n_empty


def load_azure_json(
    path: str | Path,
    *,
    sdk_version: str | None = None,
    body_id: int | None = None,
    units: str | None = None,
) -> SkeletonRecording:
    """Read an Azure Kinect ``offline_processor`` JSON (layout in the module docstring).

    ``sdk_version`` is used when the file has no ``k4abt_sdk_version``. Returns positions in
    metres ``(N, J, 3)``, ``time_s`` = ``timestamp_usec`` / 1e6, no state (``has_state`` False).
    """
    p = Path(path)
    doc = _read_json(p)
    if not isinstance(doc, dict) or "joint_names" not in doc or "frames" not in doc:
        raise UnknownFormatError(
            p,
            "JSON without 'joint_names' and 'frames': not an Azure Kinect offline_processor "
            f"file (known formats: {', '.join(KNOWN_FORMATS)})",
        )
    names = doc["joint_names"]
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise InputFileError(p, "'joint_names' must be a list of strings")
    file_version = doc.get("k4abt_sdk_version")
    notes: list[str] = []
    version = str(file_version) if file_version else sdk_version
    if file_version and sdk_version and str(file_version) != sdk_version:
        notes.append(f"file says k4abt_sdk_version {file_version}, "
                     f"session says {sdk_version}: file used")
    layout = layout_for(p, names, version)
    order = [layout.index_of(n.strip().upper()) for n in names]
    frames = doc["frames"]
    if not isinstance(frames, list):
        raise InputFileError(p, "'frames' must be a list")
    if not frames:
        raise InputFileError(p, "no frames in 'frames'")
    times, bodies, where, body_at, blocks, n_empty = _json_bodies(p, frames, len(names))
    if n_empty:
        notes.append(f"{n_empty} frames with no body dropped")
    if not blocks:
        raise InputFileError(p, "no body in any frame")
    t_all = np.array(times)
    b_all = np.array(bodies, dtype=np.int64)
    labels = [f"frames[{i}]" for i in where]
    _check_order_labels(p, t_all, labels)
    check_time_range(p, t_all, [f"{lab}.timestamp_usec" for lab in labels], "timestamp")
    chosen, bnotes = pick_body(p, b_all, body_id)
    notes += bnotes
    sel = np.flatnonzero(b_all == chosen)
    t = t_all[sel]
    _check_increasing_labels(p, t, [labels[i] for i in sel], chosen)
    unit_name, scale = units_scale(p, units, "mm")
    stacked = np.stack([blocks[i] for i in sel]) * scale  # (n, J_file, 3)
    block = stacked.reshape(len(sel), -1)
    bwhere = [body_at[i] for i in sel]

    def place(r: int, k: int) -> str:
        return (f"{stacked[r, k // 3, k % 3] / scale:g} at {bwhere[r]}"
                f".joint_positions[{k // 3}][{k % 3}] ({names[k // 3]} {'xyz'[k % 3]})")

    check_coordinates(p, block, place, "infinite")
    check_rate(p, t, f"timestamp_usec of body {chosen}", "timestamp_usec must be microseconds")
    xyz = np.full((len(sel), layout.n_joints, 3), np.nan)
    xyz[:, order, :] = stacked
    xyz = clean_positions(xyz, notes)
    notes.append("offline_processor JSON carries no confidence: state unknown (-1)")
    check_skeleton(p, layout, xyz, unit_name, notes)
    check_coordinates(p, block, place, "far")
    return SkeletonRecording(
        sensor_model="azure_kinect",
        layout=layout,
        time_s=t,
        positions_m=xyz,
        state=np.full((len(sel), layout.n_joints), -1, dtype=np.int8),
        body_id=chosen,
        sdk_version=version,
        source=p,
        has_state=False,
        notes=tuple(notes),
    )


def _check_order_labels(p: Path, t: np.ndarray, labels: list[str]) -> None:
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputFileError(p, f"non-finite timestamp_usec at {labels[bad[0]]}")
    d = np.flatnonzero(np.diff(t) < 0)
    if d.size:
        k = int(d[0])
        raise InputFileError(
            p, f"non-increasing timestamps: {labels[k + 1]} has {t[k + 1] * 1e6:.0f} us after "
               f"{t[k] * 1e6:.0f} us at {labels[k]}"
        )


def _check_increasing_labels(p: Path, t: np.ndarray, labels: list[str], body: int) -> None:
    d = np.flatnonzero(np.diff(t) <= 0)
    if d.size:
        k = int(d[0])
        raise InputFileError(
            p, f"non-increasing timestamps of body {body}: {labels[k + 1]} has "
               f"{t[k + 1] * 1e6:.0f} us after {t[k] * 1e6:.0f} us at {labels[k]}"
        )


def _check_azure(recs: list[SkeletonRecording]) -> JointLayout:
    lay = recs[0].layout
    for r in recs:
        if r.sensor_model != "azure_kinect" or r.layout.joints != lay.joints:
            raise ValueError("all recordings must be Azure Kinect of one layout")
    return lay


def write_azure_csv(
    path: str | Path,
    recordings: SkeletonRecording | Sequence[SkeletonRecording],
    *,
    empty_frames_us: Sequence[int] = (),
) -> None:
    """Write Azure recordings (one per body) in the azure-kinect-mkv-extractor CSV layout.

    ``;``-separated, ``timestamp`` integer microseconds, mm with 6 decimals, ``(c)`` columns
    when every recording has a state; ``empty_frames_us`` adds ``body_idx = -1`` lines (frames
    where no body was seen). Rows sorted by time then body; NaN written as an empty cell.
    """
    recs = _as_list(recordings)
    lay = _check_azure(recs)
    with_c = all(r.has_state for r in recs)
    header = ["timestamp", "body_idx"]
    for j in lay.joints:
        header += ([f"{j} (c)"] if with_c else []) + [f"{j} (x)", f"{j} (y)", f"{j} (z)"]
    rows: list[tuple[int, int, str]] = []
    n_rest = len(header) - 2
    for ts in empty_frames_us:
        rows.append((int(ts), -1, f"{int(ts)};-1" + ";" * n_rest))
    for r in recs:
        us = np.round(np.asarray(r.time_s) * 1e6).astype(np.int64)
        mm = r.positions_m * 1000.0
        for i in range(r.n_frames):
            cells = [str(int(us[i])), str(int(r.body_id))]
            for k in range(lay.n_joints):
                if with_c:
                    cells.append(str(int(r.state[i, k])))
                cells += ["" if not np.isfinite(v) else f"{v:.6f}" for v in mm[i, k]]
            rows.append((int(us[i]), int(r.body_id), ";".join(cells)))
    rows.sort(key=lambda x: (x[0], x[1]))
    write_text(path, ";".join(header) + "\n" + "\n".join(x[2] for x in rows) + "\n")


def write_azure_json(
    path: str | Path,
    recordings: SkeletonRecording | Sequence[SkeletonRecording],
    *,
    sdk_version: str,
) -> None:
    """Write Azure recordings (one per body) as an ``offline_processor`` JSON, atomically.

    Frames are the union of the recordings' time stamps (integer microseconds); a body appears
    in a frame when it has a sample then; mm; NaN written as ``null``; orientations identity.
    """
    recs = _as_list(recordings)
    lay = _check_azure(recs)
    layout_for(Path(str(path)), lay.joints, sdk_version)  # raises if inconsistent
    per_ts: dict[int, list[dict[str, Any]]] = {}
    for r in recs:
        us = np.round(np.asarray(r.time_s) * 1e6).astype(np.int64)
        mm = r.positions_m * 1000.0
        rounded = np.round(mm, 6)
        orient = [[1.0, 0.0, 0.0, 0.0]] * lay.n_joints
        for i in range(r.n_frames):
            if np.isfinite(rounded[i]).all():
                jp: list[list[float | None]] = rounded[i].tolist()
            else:
                jp = [[None if not np.isfinite(v) else float(v) for v in row]
                      for row in rounded[i]]
            per_ts.setdefault(int(us[i]), []).append({
                "body_id": int(r.body_id),
                "joint_orientations": orient,
                "joint_positions": jp,
            })
    frames = []
    for k, ts in enumerate(sorted(per_ts)):
        bodies = sorted(per_ts[ts], key=lambda b: b["body_id"])
        frames.append({"bodies": bodies, "frame_id": k, "num_bodies": len(bodies),
                       "timestamp_usec": ts})
    doc = {
        "k4abt_sdk_version": sdk_version,
        "source_file": "kinect-eval",
        "joint_names": list(lay.joints),
        "frames": frames,
    }
    # keys sorted as nlohmann::json writes them (so "joint_names" follows "frames")
    # compact separators: the C encoder (indent= runs the pure-Python one, 3x slower)
    write_text(path, json.dumps(doc, separators=(",", ":"), sort_keys=True) + "\n")
