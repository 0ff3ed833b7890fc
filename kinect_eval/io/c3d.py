"""C3D motion-capture files (through ezc3d): markers of one subject, in metres.

Reading (:func:`load_c3d`)
--------------------------
* Units from ``POINT:UNITS`` (``mm``, ``cm`` or ``m``), converted to metres; a ``units``
  argument overrides the file. A file without ``POINT:UNITS`` is read as millimetres (noted).
* Labels ``LABELS``, ``LABELS2``, ``LABELS3`` ... are concatenated (files with > 255 points).
* Subject prefixes (``Derrick:LASI``) are stripped. With several subjects, ``subject=`` picks
  one; without it the file is ambiguous and :class:`InputFileError` lists the subjects.
* Only markers are kept: points listed in the ``POINT`` groups ``ANGLES``, ``FORCES``,
  ``MOMENTS``, ``POWERS``, ``SCALARS``, ``REACTIONS``, ``MODELED_MARKERS`` (and any group
  named by ``POINT:TYPE_GROUPS``) are model outputs, and so are, by name, unlabeled points
  (``*115``), Plug-in Gait virtual segment points (``PELO``, ``LFEA``, ``HEDP`` ...), names
  ending in ``Angle(s)``, ``Force``, ``GRF``, ``Moment``, ``Power`` and ``CentreOfMass...``.
* Invalid samples (negative residual, non-finite, or exactly ``(0, 0, 0)``) are NaN with
  ``valid == False``.
* Duplicate labels (after prefix stripping): the first is kept, the others dropped (noted).
* Time: ``time_s = (first_frame - 1 + arange(N)) / rate_hz`` where ``first_frame`` is the
  header's 1-based first frame number as written by the capture system (so a file whose
  first frame is 1 starts at 0 s). ezc3d itself reports this number 0-based (one less).
* A file that cannot be read (not a C3D, truncated, corrupt) raises :class:`InputFileError`.

Writing (:func:`write_c3d`) uses ezc3d: floating-point C3D, ``POINT:UNITS`` ``mm`` (default)
or ``m``, NaN samples written as ``(0, 0, 0)`` with residual -1 (invalid), written atomically.
"""

from __future__ import annotations

import os
import pickle
import re
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval.errors import InputFileError
from kinect_eval.io.atomic import atomic_path
from kinect_eval.io.files import read_input_bytes
from kinect_eval.io.machine import trim_freed_memory
from kinect_eval.recordings import MarkerRecording

__all__ = ["C3DRaw", "MOCAP_RATE_HZ", "MODEL_OUTPUT_GROUPS", "PROCESSORS", "UNIT_SCALE_TO_M",
    "c3d_subjects", "check_header_against_parameters", "dec_float", "is_model_output_name",
    "in_child_process", "load_c3d", "read_c3d_raw", "write_c3d"]

UNIT_SCALE_TO_M: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}

#: ``POINT`` parameters that list points which are model outputs, not markers.
MODEL_OUTPUT_GROUPS: tuple[str, ...] = (
    "ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS", "MODELED_MARKERS",
)

_UNLABELED = re.compile(r"^\*\d+$|^$")
# Plug-in Gait virtual segment points: segment code + Origin/Anterior/Lateral/Proximal.
_VIRTUAL = re.compile(r"^(PEL|HED|TRX|[LR](FE|TI|FO|TO|CL|HU|RA|HN))[OALP]$")
_MODEL_SUFFIX = re.compile(r"(Angles?|Forces?|GRF|Moments?|Powers?|Scalars?)$")
_MODEL_PREFIX = re.compile(r"^(Centre|Center)OfMass", re.IGNORECASE)

#: Markers used for the standing-height sanity check when present.
_HEAD_MARKERS = ("LFHD", "RFHD", "LBHD", "RBHD", "C7")
_FOOT_MARKERS = ("LTOE", "RTOE", "LHEE", "RHEE", "LANK", "RANK")


def is_model_output_name(label: str) -> bool:
    """True when a (prefix-stripped) point label names a model output, not a marker."""
    return bool(
        _UNLABELED.match(label)
        or _VIRTUAL.match(label)
        or _MODEL_SUFFIX.search(label)
        or _MODEL_PREFIX.match(label)
    )


def _param_list(group: dict[str, Any], name: str) -> list[str]:
    """A string parameter and its continuations (``NAME``, ``NAME2``, ``NAME3`` ...)."""
    out: list[str] = []
    keys = [name] + [f"{name}{i}" for i in range(2, 100)]
    for k in keys:
        if k not in group:
            if k != name:
                break
            continue
        val = group[k].get("value", [])
        if isinstance(val, str):
            val = [val]
        out.extend(str(v).strip() for v in val)
    return out


def _split_subject(label: str) -> tuple[str | None, str]:
    if ":" in label:
        subj, name = label.split(":", 1)
        return subj.strip(), name.strip()
    return None, label.strip()


#: Processor types of the C3D parameter section (byte 4): 84 Intel, 85 DEC (VAX), 86 MIPS/SGI.
PROCESSORS: dict[int, str] = {84: "Intel", 85: "DEC", 86: "MIPS"}
#: Point rates a motion-capture file can have.
MOCAP_RATE_HZ = (1.0, 100000.0)


def dec_float(b: bytes) -> float:
    """A DEC (VAX F_floating) 4-byte float: the 16-bit words swapped, read as IEEE, / 4."""
    return float(struct.unpack("<f", bytes((b[2], b[3], b[0], b[1])))[0]) / 4.0


@dataclass(frozen=True)
class C3DRaw:
    """The raw 512-byte header and the parameter section of a C3D file, read without ezc3d.

    Header words (16-bit, 1-based as in the C3D specification): 1 parameter block and key
    0x50, 2 number of 3D points, 3 analog measurements per 3D frame, 4 first frame, 5 last
    frame, 6 maximum interpolation gap, 7-8 scale factor (float; negative = float data), 9 data
    start block, 10 analog samples per 3D frame, 11-12 frame rate (float). ``params`` maps
    ``(GROUP, NAME)`` to ``(type, dims, value bytes)`` (type -1 char, 1 byte, 2 int16, 4 float).
    """

    processor: int
    n_param_blocks: int
    param_block: int
    n_points: int
    n_analog: int
    first_frame: int
    last_frame: int
    scale: float
    data_start: int
    analog_per_frame: int
    rate_hz: float
    params: dict[tuple[str, str], tuple[int, tuple[int, ...], bytes]]

    @property
    def endian(self) -> str:
        return ">" if self.processor == 86 else "<"

    def float_at(self, b: bytes) -> float:
        if self.processor == 85:
            return dec_float(b)
        return float(struct.unpack(self.endian + "f", b)[0])

    def number(self, group: str, name: str) -> float | None:
        """The first value of a numeric parameter (int16 read unsigned), None when absent."""
        got = self.params.get((group, name))
        if got is None:
            return None
        kind, _, data = got
        if kind == 2 and len(data) >= 2:
            return float(struct.unpack(self.endian + "H", data[:2])[0])
        if kind == 4 and len(data) >= 4:
            return self.float_at(data[:4])
        if kind == 1 and len(data) >= 1:
            return float(data[0])
        return None


def read_c3d_raw(path: Path, data: bytes) -> C3DRaw:
    """Parse the header and the parameter section; InputFileError when they are unreadable."""
    pb = data[0]
    base = 512 * (pb - 1)
    proc = data[base + 3]
    if proc not in PROCESSORS:
        raise InputFileError(
            path, f"unknown processor type {proc} in the C3D parameter section (readable: "
                  "84 Intel, 85 DEC, 86 MIPS)")
    n_blocks = data[base + 2]
    e = ">" if proc == 86 else "<"
    n_points, n_analog, first, last, _gap = struct.unpack(e + "HHHHH", data[2:12])
    data_start, analog_per_frame = struct.unpack(e + "HH", data[16:20])

    def flt(b: bytes) -> float:
        return dec_float(b) if proc == 85 else float(struct.unpack(e + "f", b)[0])

    scale, rate = flt(data[12:16]), flt(data[20:24])
    end = min(len(data), base + 512 * max(n_blocks, 1))
    groups: dict[int, str] = {}
    raw_params: list[tuple[int, str, int, tuple[int, ...], bytes]] = []
    p = base + 4
    while p + 2 <= end:
        nlen = struct.unpack("b", data[p : p + 1])[0]
        gid = struct.unpack("b", data[p + 1 : p + 2])[0]
        if nlen == 0 or gid == 0:
            break
        nlen = abs(nlen)
        name = data[p + 2 : p + 2 + nlen].decode("latin-1").strip().upper()
        q = p + 2 + nlen
        if q + 2 > end:
            break
        (off,) = struct.unpack(e + "h", data[q : q + 2])
        if gid < 0:
            groups[-gid] = name
        elif q + 4 <= end:
            kind = struct.unpack("b", data[q + 2 : q + 3])[0]
            nd = data[q + 3]
            dims = tuple(data[q + 4 : q + 4 + nd])
            size = abs(kind) * int(np.prod(dims, dtype=np.int64)) if nd else abs(kind)
            v0 = q + 4 + nd
            raw_params.append((gid, name, kind, dims, bytes(data[v0 : v0 + size])))
        if off <= 0:
            break
        p = q + off
    params = {(groups.get(g, f"#{g}"), n): (k, d, v) for g, n, k, d, v in raw_params}
    return C3DRaw(processor=proc, n_param_blocks=n_blocks, param_block=pb, n_points=n_points,
                  n_analog=n_analog, first_frame=first, last_frame=last, scale=scale,
                  data_start=data_start, analog_per_frame=analog_per_frame, rate_hz=rate,
                  params=params)


def check_header_against_parameters(path: Path, raw: C3DRaw) -> None:
    """Refuse a header that contradicts itself or the POINT parameters, naming the fields."""
    first, last = raw.first_frame, raw.last_frame
    if first < 1:
        raise InputFileError(path, f"corrupt C3D: header first frame (word 4) is {first}; "
                                   "frame numbers start at 1")
    if last < first:
        raise InputFileError(path, f"corrupt C3D: header first frame (word 4) {first} is after "
                                   f"its last frame (word 5) {last}")
    used = raw.number("POINT", "USED")
    if used is not None and int(used) != raw.n_points:
        raise InputFileError(path, f"corrupt C3D: POINT:USED = {int(used)} but the header "
                                   f"(word 2) says {raw.n_points} points")
    frames = raw.number("POINT", "FRAMES")
    n_header = last - first + 1
    if frames is not None and int(frames) != n_header and not (
            last == 65535 and frames > n_header):  # a 16-bit header cannot count further
        raise InputFileError(path, f"corrupt C3D: POINT:FRAMES = {frames:g} but the header "
                                   f"frames {first}..{last} (words 4-5) are {n_header}")
    start = raw.number("POINT", "DATA_START")
    if start is not None and int(start) != raw.data_start:
        raise InputFileError(path, f"corrupt C3D: POINT:DATA_START = {int(start)} but the "
                                   f"header data start (word 9) is block {raw.data_start}")
    params_end = raw.param_block + max(raw.n_param_blocks, 1) - 1
    if raw.data_start <= params_end:
        raise InputFileError(path, f"corrupt C3D: header data start (word 9) is block "
                                   f"{raw.data_start}, inside the header and parameter "
                                   f"section (blocks 1-{params_end})")
    rate = raw.number("POINT", "RATE")
    if rate is not None and raw.rate_hz > 0 and np.isfinite(raw.rate_hz) and not np.isclose(
            rate, raw.rate_hz, rtol=1e-3, atol=0.0):
        raise InputFileError(path, f"corrupt C3D: POINT:RATE = {rate:g} Hz but the header rate "
                                   f"(words 11-12) is {raw.rate_hz:g} Hz")
    scale = raw.number("POINT", "SCALE")
    if scale is not None and scale != 0 and raw.scale != 0 and (scale < 0) != (raw.scale < 0):
        raise InputFileError(path, f"corrupt C3D: POINT:SCALE = {scale:g} but the header scale "
                                   f"(words 7-8) is {raw.scale:g}: float and integer data "
                                   "disagree")


def _precheck_header(path: Path, data: bytes) -> None:
    """Reject files that are obviously not C3D, truncated, or whose header contradicts the
    parameters, before handing them to ezc3d."""
    if len(data) == 0:
        raise InputFileError(path, "empty file")
    if len(data) < 512:
        raise InputFileError(path, f"not a C3D file: only {len(data)} bytes (a header is 512)")
    if data[1] != 0x50:
        raise InputFileError(
            path, f"not a C3D file: byte 2 is 0x{data[1]:02x}, a C3D header has 0x50 there"
        )
    param_block = data[0]
    if param_block < 1 or len(data) < 512 * param_block:
        raise InputFileError(path, "truncated or corrupt C3D: parameter section missing")
    raw = read_c3d_raw(path, data)
    check_header_against_parameters(path, raw)
    n_points, n_analog = raw.n_points, raw.n_analog
    data_start = raw.data_start
    width = 4 if raw.scale < 0 else 2  # negative scale factor = float data, 4 bytes a value
    n_frames = int(raw.last_frame) - int(raw.first_frame) + 1
    if n_frames > 0 and data_start >= 1:
        need = (data_start - 1) * 512 + n_frames * (4 * n_points + n_analog) * width
        if len(data) < need:
            raise InputFileError(
                path,
                f"truncated C3D: header announces {n_frames} frames of {n_points} points, "
                f"the file holds {len(data)} bytes of the {need} needed",
            )


def _read_ezc3d(path: Path) -> Any:
    import ezc3d

    try:
        c = ezc3d.c3d(str(path), extract_forceplat_data=False)
    except Exception as exc:  # ezc3d raises RuntimeError/OSError/ValueError on bad files
        text = str(exc).strip()
        msg = text.splitlines()[0].split(". ")[0].rstrip(".") if text else type(exc).__name__
        raise InputFileError(path, f"corrupt or unreadable C3D ({msg})") from None
    # The header, parameters and data are now numpy and Python objects; ezc3d's C++ copy of
    # the file (~160 bytes per point and frame: 100 MB for 45 markers over 8 minutes) goes.
    c.c3d_swig = None
    trim_freed_memory()
    return c


def _standing_height_check(
    path: Path, labels: Sequence[str], pos: np.ndarray, units: str, subject: str | None
) -> None:
    """Reject impossible units: the subject's vertical marker extent must be 1-2.5 m.

    Per frame with at least 8 valid markers, the extent of the markers along each axis; the
    vertical axis is the one with the largest median extent, and the height is the 95th
    percentile over frames of the extent along it (robust to squats and to a few bad frames).
    The strict 1-2.5 m range applies when head and foot markers are present; otherwise only a
    loose 0.3-4 m range (which still catches factor-10 unit errors).
    """
    ok = np.isfinite(pos).all(axis=2)
    frames = ok.sum(axis=1) >= 8
    if frames.sum() == 0:
        return
    p = pos[frames]
    ext = np.nanmax(p, axis=1) - np.nanmin(p, axis=1)  # (n, 3)
    axis = int(np.argmax(np.median(ext, axis=0)))
    h = float(np.percentile(ext[:, axis], 95))
    has_head = any(m in labels for m in _HEAD_MARKERS)
    has_foot = any(m in labels for m in _FOOT_MARKERS)
    lo, hi = (1.0, 2.5) if has_head and has_foot else (0.3, 4.0)
    if not (lo <= h <= hi):
        who = f"subject {subject!r}" if subject else "the subject"
        raise InputFileError(
            path,
            f"units cannot be right: read as {units!r}, {who} is {h:.3g} m tall "
            f"(markers' vertical extent; expected {lo:g}-{hi:g} m); "
            "pass the correct units to override",
        )


def load_c3d(
    path: str | Path, subject: str | None = None, *, units: str | None = None
) -> MarkerRecording:
    """Read the markers of one subject from a C3D file.

    Parameters
    ----------
    path : the C3D file.
    subject : subject prefix to select (``"Derrick"`` for ``Derrick:LASI``); needed when the
        file holds several subjects.
    units : ``"mm"``, ``"cm"`` or ``"m"`` to override ``POINT:UNITS``.

    Returns
    -------
    MarkerRecording with ``positions_m`` ``(N, M, 3)`` metres (NaN where invalid), ``valid``
    ``(N, M)``, ``time_s`` ``(N,)`` = ``(first_frame - 1 + arange(N)) / rate_hz`` seconds.
    """
    p = Path(path)
    raw = read_input_bytes(p)
    _precheck_header(p, raw)
    del raw
    c = _read_ezc3d(p)
    try:
        return _from_ezc3d(p, c, subject, units)
    except InputFileError:
        raise
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise InputFileError(p, f"corrupt C3D: {type(exc).__name__}: {exc}") from None


def _point_units(p: Path, point: dict[str, Any], units: str | None,
                 notes: list[str]) -> tuple[str, str, float]:
    """POINT:UNITS (or the override): ``(file's units, units used, scale to metres)``."""
    file_units_l = _param_list(point, "UNITS") if "UNITS" in point else []
    file_units = file_units_l[0].lower() if file_units_l and file_units_l[0] else ""
    if not file_units:
        notes.append("POINT:UNITS absent: read as mm")
        file_units = "mm"
    use_units = units.lower().strip() if units is not None else file_units
    if use_units not in UNIT_SCALE_TO_M:
        src = "units override" if units is not None else "POINT:UNITS"
        raise InputFileError(
            p, f"unknown {src} {use_units!r} (known: {', '.join(UNIT_SCALE_TO_M)})"
        )
    if units is not None and use_units != file_units:
        notes.append(f"units {use_units!r} used instead of the file's {file_units!r}")
    scale = UNIT_SCALE_TO_M[use_units]

    return file_units, use_units, scale


def _choose_subject(p: Path, params: Mapping[str, Any],
                    split: list[tuple[str | None, str]], subject: str | None,
                    notes: list[str]) -> tuple[list[str], str | None]:
    """The subjects the labels' prefixes name, and the one chosen (``subject`` or the only
    one); several subjects without a choice is an error listing them."""
    subjects: list[str] = []
    for s, _ in split:
        if s is not None and s not in subjects:
            subjects.append(s)
    chosen: str | None
    if len(subjects) > 1:
        if subject is None:
            raise InputFileError(
                p,
                f"several subjects in the file ({', '.join(subjects)}): choose one "
                "(--subject / session subject)",
            )
        if subject not in subjects:
            raise InputFileError(
                p, f"subject {subject!r} not in the file (subjects: {', '.join(subjects)})"
            )
        chosen = subject
    elif len(subjects) == 1:
        if subject is not None and subject != subjects[0]:
            raise InputFileError(
                p, f"subject {subject!r} not in the file (subjects: {subjects[0]})"
            )
        chosen = subjects[0]
    else:
        chosen = subject
        if subject is not None:
            names = _param_list(params.get("SUBJECTS", {}), "NAMES")
            notes.append(
                f"labels carry no subject prefix; subject {subject!r} taken as the only one"
                + (f" (SUBJECTS:NAMES {', '.join(names)})" if names else "")
            )

    return subjects, chosen


def _marker_points(p: Path, split: list[tuple[str | None, str]], subjects: list[str],
                   chosen: str | None, outputs: set[str],
                   notes: list[str]) -> tuple[list[int], list[str]]:
    """The point indices and labels that are markers of the chosen subject (model outputs,
    virtual and unlabeled points, other subjects and repeated labels left out, noted)."""
    keep: list[int] = []
    keep_labels: list[str] = []
    excluded: list[str] = []
    dropped_dupes: list[str] = []
    other_subject = 0
    for i, (s, name) in enumerate(split):
        if len(subjects) > 1 and s != chosen:
            other_subject += s is not None
            continue
        if name in outputs or is_model_output_name(name):
            excluded.append(name or "<empty>")
            continue
        if name in keep_labels:
            dropped_dupes.append(name)
            continue
        keep.append(i)
        keep_labels.append(name)
    if excluded:
        shown = ", ".join(excluded[:6]) + (", ..." if len(excluded) > 6 else "")
        notes.append(f"{len(excluded)} non-marker points excluded (model outputs, virtual or "
                     f"unlabeled: {shown})")
    if dropped_dupes:
        notes.append(f"duplicate labels, first kept: {', '.join(sorted(set(dropped_dupes)))}")
    if other_subject:
        notes.append(f"subject {chosen!r} chosen; {other_subject} points of other subjects "
                     f"({', '.join(s for s in subjects if s != chosen)}) dropped")
    if not keep:
        raise InputFileError(p, "no marker points in the C3D (only model outputs)")

    return keep, keep_labels


def _from_ezc3d(p: Path, c: Any, subject: str | None, units: str | None) -> MarkerRecording:
    notes: list[str] = []
    params = c["parameters"]
    point = params.get("POINT", {})
    header = c["header"]["points"]
    pts = np.asarray(c["data"]["points"], dtype=float)  # (4, M, N)
    if pts.ndim != 3 or pts.shape[1] == 0:
        raise InputFileError(p, "the C3D file holds no 3-D points")
    n_pts, n_frames = pts.shape[1], pts.shape[2]
    if n_frames == 0:
        raise InputFileError(p, "the C3D file holds no frames")
    expected = int(header["last_frame"]) - int(header["first_frame"]) + 1
    if 0 < n_frames < expected:
        raise InputFileError(
            p, f"truncated C3D: header announces {expected} frames, the file holds {n_frames}"
        )

    labels_all = _param_list(point, "LABELS")
    if len(labels_all) < n_pts:
        notes.append(f"{n_pts - len(labels_all)} points have no label: ignored")
        n_pts = len(labels_all)
    labels_all = labels_all[:n_pts]

    rate = float(header.get("frame_rate", 0.0) or 0.0)
    if "RATE" in point and np.size(point["RATE"]["value"]) > 0:
        rate = float(np.ravel(point["RATE"]["value"])[0])
    lo, hi = MOCAP_RATE_HZ
    if not np.isfinite(rate) or not lo <= rate <= hi:
        raise InputFileError(p, f"invalid point rate {rate:g} Hz in the C3D (POINT:RATE; a "
                                f"motion-capture rate is {lo:g}-{hi:g} Hz)")

    file_units, use_units, scale = _point_units(p, point, units, notes)

    # model outputs
    outputs: set[str] = set()
    groups = list(MODEL_OUTPUT_GROUPS) + [
        g for g in _param_list(point, "TYPE_GROUPS") if g and g.upper() in point
    ]
    for g in groups:
        if g in point:
            outputs.update(_split_subject(x)[1] for x in _param_list(point, g))

    split = [_split_subject(lab) for lab in labels_all]
    subjects, chosen = _choose_subject(p, params, split, subject, notes)

    keep, keep_labels = _marker_points(p, split, subjects, chosen, outputs, notes)

    xyz = np.transpose(pts[:3, keep, :], (2, 1, 0))  # (N, M, 3): a copy (fancy index)
    del pts
    xyz *= scale  # in place: a long recording's copies are tens of MB
    resid = c["data"].get("meta_points", {}).get("residuals")
    valid = np.isfinite(xyz).all(axis=2) & ~np.all(xyz == 0.0, axis=2)
    if resid is not None and np.size(resid) > 0:
        r = np.asarray(resid, dtype=float)[0][keep, :].T  # (N, M)
        valid &= r >= 0
    xyz[~valid] = np.nan

    all_nan = [keep_labels[j] for j in range(len(keep)) if not valid[:, j].any()]
    if all_nan:
        notes.append(f"markers never visible: {', '.join(all_nan)}")
    if not valid.any():
        raise InputFileError(p, "every marker sample in the C3D is invalid")
    _standing_height_check(p, keep_labels, xyz, use_units, chosen)

    first_frame = int(header["first_frame"]) + 1  # ezc3d is 0-based; the file is 1-based
    time_s = (first_frame - 1 + np.arange(n_frames)) / rate
    return MarkerRecording(
        labels=tuple(keep_labels),
        rate_hz=rate,
        time_s=time_s,
        positions_m=xyz,
        valid=valid,
        first_frame=first_frame,
        subject=chosen,
        units_in_file=file_units,
        source=p,
        notes=tuple(notes),
    )


def c3d_subjects(path: str | Path) -> list[str]:
    """Subject prefixes found in a C3D's point labels (empty when labels carry none)."""
    p = Path(path)
    raw = read_input_bytes(p)
    _precheck_header(p, raw)
    c = _read_ezc3d(p)
    out: list[str] = []
    for lab in _param_list(c["parameters"].get("POINT", {}), "LABELS"):
        s, _ = _split_subject(lab)
        if s is not None and s not in out:
            out.append(s)
    return out


def write_c3d(
    path: str | Path,
    labels: Sequence[str],
    positions_m: np.ndarray,
    rate_hz: float,
    *,
    first_frame: int = 1,
    units: str = "mm",
) -> None:
    """Write markers to a C3D file with ezc3d (float format), atomically.

    ``labels`` (M,), ``positions_m`` ``(N, M, 3)`` metres (NaN = missing, written as invalid
    with residual -1), ``rate_hz`` frames per second, ``first_frame`` the 1-based header first
    frame (so :func:`load_c3d` gives ``time_s[0] = (first_frame - 1) / rate_hz``), ``units``
    ``"mm"`` or ``"m"`` (``POINT:UNITS``). More than 255 labels go to ``LABELS2`` ...
    Written by ezc3d in a child process (:func:`in_child_process`: ezc3d leaks the data it
    writes).
    """
    pos = np.asarray(positions_m, dtype=float)
    labels = [str(x) for x in labels]
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(labels):
        raise ValueError(f"positions_m must be (N, {len(labels)}, 3), got {pos.shape}")
    if units not in UNIT_SCALE_TO_M:
        raise ValueError(f"units must be one of {', '.join(UNIT_SCALE_TO_M)}, got {units!r}")
    if first_frame < 1:
        raise ValueError("first_frame is 1-based (>= 1)")
    if not rate_hz > 0:
        raise ValueError("rate_hz must be > 0")
    with atomic_path(path) as tmp:
        out = tmp.with_name(tmp.name + ".c3d")
        try:
            in_child_process(_ezc3d_write, str(out), labels, pos, float(rate_hz),
                             int(first_frame), units)
            os.replace(out, tmp)
        finally:
            if out.exists():
                out.unlink()


def _ezc3d_write(out: str, labels: list[str], pos: np.ndarray, rate_hz: float,
                 first_frame: int, units: str) -> None:
    """ezc3d's writer proper: ``pos`` ``(N, M, 3)`` metres (NaN: invalid) into ``out``."""
    import ezc3d

    n, m, _ = pos.shape
    invalid = ~np.isfinite(pos).all(axis=2)  # (N, M)
    data = np.ones((4, m, n))
    vals = np.where(invalid[:, :, None], 0.0, pos / UNIT_SCALE_TO_M[units])
    data[:3] = np.transpose(vals, (2, 1, 0))
    resid = np.where(invalid.T, -1.0, 0.0)[None, :, :]

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate_hz]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c["data"]["points"] = data
    c["data"]["meta_points"] = {
        "residuals": resid,
        "camera_masks": np.zeros((7, m, n), dtype=bool),
    }
    c["header"]["points"]["first_frame"] = first_frame - 1  # ezc3d counts from 0
    c.write(out)


def in_child_process(fn: Callable[..., None], *args: Any) -> None:
    """``fn(*args)`` in a forked child process, its exception re-raised here.

    ezc3d 1.7.2's ``import_numpy_data`` (behind ``c3d.write``) never frees a copy of the
    data it writes: 3.4 MB per 18 points x 3,600 frames, measured, i.e. 34 MB for the ten
    fused skeletons of a 2-minute trial, kept until the process ends. A child process takes
    the leak with it when it exits. Where ``os.fork`` is missing, ``fn`` runs here.
    """
    if not hasattr(os, "fork"):  # pragma: no cover - not on POSIX
        fn(*args)
        return
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        code = 0
        try:
            os.close(read_fd)
            try:
                fn(*args)
            except BaseException as exc:  # noqa: BLE001 - sent whole to the parent
                code = 1
                try:
                    msg = pickle.dumps(exc)
                except Exception:  # noqa: BLE001 - an exception that cannot be pickled
                    msg = pickle.dumps(RuntimeError(f"{type(exc).__name__}: {exc}"))
                with os.fdopen(write_fd, "wb") as fh:
                    fh.write(msg)
        finally:
            os._exit(code)
    os.close(write_fd)
    with os.fdopen(read_fd, "rb") as fh:
        msg = fh.read()
    _, status = os.waitpid(pid, 0)
    if msg:
        raise pickle.loads(msg)
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise OSError(f"the C3D writer process failed (exit status {code})")
