"""Tell a recording's format from its extension and content, and load it.

Rules (the content decides, not the name): a file whose second byte is 0x50 (the C3D header
key) and which is at least one 512-byte block long is C3D (a ``.c3d`` name without it is
rejected); JSON with ``joint_names`` and ``frames`` anywhere in it (whatever the name) is Azure
``offline_processor``; a text table whose header starts
``timestamp;body_idx`` is the Azure mkv-extractor CSV; one whose header starts
``time_s,body_id`` (optionally after ``#`` comment lines) is the Kinect 2 CSV; text starting
``PathFileType`` is TRC, a ``Trajectories`` block is Vicon Nexus CSV, a ``LABEL (x)`` header
is a plain marker table (``marker_csv``). Anything else
raises :class:`UnknownFormatError` listing the known formats.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from kinect_eval.errors import InputFileError, UnknownFormatError
from kinect_eval.io.files import decode_text, read_input_bytes, sniff_text_encoding
from kinect_eval.io.kinect2_csv import KNOWN_FORMATS
from kinect_eval.recordings import MarkerRecording, SkeletonRecording

__all__ = ["MARKER_FORMATS", "SENSOR_OF_FORMAT", "detect_format", "load_any", "load_markers",
    "load_skeleton", "loaded_once", "marker_text_format"]

#: Formats that hold optical markers (read by :func:`load_markers`).
MARKER_FORMATS = ("c3d", "trc", "vicon_csv", "marker_csv")

SENSOR_OF_FORMAT = {"kinect2_csv": "kinect2", "azure_csv": "azure_kinect",
                    "azure_json": "azure_kinect"}


def _unknown(p: Path, what: str) -> UnknownFormatError:
    return UnknownFormatError(p, f"unknown format: {what} (known formats: "
                                 f"{', '.join(KNOWN_FORMATS)})")


def _contains_all(p: Path, needles: tuple[bytes, ...], chunk: int = 1 << 20) -> bool:
    """Whether every one of ``needles`` occurs somewhere in the (regular) file ``p``."""
    left = set(needles)
    keep = max(len(n) for n in needles) - 1
    prev = b""
    try:
        with p.open("rb") as fh:
            while left:
                block = fh.read(chunk)
                if not block:
                    break
                window = prev + block
                left = {n for n in left if n not in window}
                prev = window[-keep:] if keep else b""
    except OSError as exc:
        raise InputFileError(p, f"cannot read: {exc.strerror}") from None
    return not left


def detect_format(path: str | Path) -> str:
    """``"c3d"``, ``"kinect2_csv"``, ``"azure_csv"`` or ``"azure_json"``; raises
    :class:`InputFileError` (missing, not a regular file, empty) or :class:`UnknownFormatError`.

    The content decides; the extension only matters for C3D (a ``.c3d`` name without the C3D
    key byte is refused). Text may be UTF-8 (BOM optional) or UTF-16 (BOM optional).
    """
    p = Path(path)
    head = read_input_bytes(p, 65536)
    if not head.strip():
        raise InputFileError(p, "empty file")
    ext = p.suffix.lower()
    if len(head) >= 2 and head[1] == 0x50 and (
        ext == ".c3d" or (len(head) >= 512 and 1 <= head[0] < 32)
    ):
        return "c3d"
    if ext == ".c3d":
        if len(head) < 512:
            raise InputFileError(p, f"not a C3D file: only {len(head)} bytes (a header is 512)")
        raise InputFileError(
            p, f"not a C3D file: byte 2 is 0x{head[1]:02x}, a C3D header has 0x50 there"
        )
    enc = sniff_text_encoding(head[:4096])
    if enc is None and b"\x00" in head[:4096]:
        raise _unknown(p, "binary content that is not C3D")
    if enc is not None:
        text = head.decode(enc, errors="ignore").lstrip("\ufeff")
    else:
        try:
            text = head.decode("utf-8")
        except UnicodeDecodeError as exc:
            if exc.start < len(head) - 4:  # not only a multi-byte char cut at the read limit
                raise _unknown(p, "neither C3D nor UTF-8/UTF-16 text") from None
            text = head[: exc.start].decode("utf-8")
    s = text.lstrip()
    if s.startswith("{"):
        if enc is None:
            found = _contains_all(p, (b'"joint_names"', b'"frames"'))
        else:
            whole = decode_text(p, read_input_bytes(p))
            found = '"joint_names"' in whole and '"frames"' in whole
        if found:
            return "azure_json"
        raise _unknown(p, "JSON without 'joint_names' and 'frames' (not offline_processor)")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    comments = [ln for ln in lines if ln.startswith("#")]
    body = [ln for ln in lines if not ln.startswith("#")]
    first = body[0] if body else ""
    low = first.lower().replace(" ", "")
    if low.startswith("timestamp;body_idx") or low.startswith("timestamp,body_idx"):
        return "azure_csv"
    if low.startswith("time_s,body_id") or any("kinect-eval kinect2 csv" in c for c in comments):
        return "kinect2_csv"
    marker_fmt = marker_text_format(text, first)
    if marker_fmt is not None:
        return marker_fmt
    return _unknown_raise(p, first)


def marker_text_format(text: str, first: str) -> str | None:
    """``"trc"`` (starts ``PathFileType``), ``"vicon_csv"`` (a Nexus ``Trajectories`` block),
    ``"marker_csv"`` (a ``LABEL (x);LABEL (y);LABEL (z)`` header) or None."""
    from kinect_eval.io.trc import is_trc_text
    from kinect_eval.io.vicon_csv import is_marker_table_header, is_nexus_csv_text

    if is_trc_text(text):
        return "trc"
    if is_nexus_csv_text(text):
        return "vicon_csv"
    if is_marker_table_header(first):
        return "marker_csv"
    return None


# ------------------------------------------------------------------ loaded once per run

_R = TypeVar("_R", MarkerRecording, SkeletonRecording)


class _Loaded:
    """The recordings loaded inside one :func:`loaded_once` block, within a size budget."""

    def __init__(self, budget_mb: float) -> None:
        self.budget_bytes = budget_mb * 1e6
        self.used_bytes = 0
        self.items: dict[tuple[Any, ...], Any] = {}
        self.hits = 0


_LOADED: _Loaded | None = None


@contextmanager
def loaded_once(budget_mb: float = 32.0) -> Iterator[None]:
    """Within the block, :func:`load_markers` and :func:`load_skeleton` load a file once: a
    second call with the same file (same resolved path, size and modification time) and the
    same arguments returns the recording the first call made. A run loads each recording
    three times otherwise (validation, then both passes over the trials); worker processes
    forked inside the block start with what was loaded before them.

    The kept recordings' arrays are made read-only (they are shared); recordings are kept
    only while their arrays total at most ``budget_mb`` (a lab's session of short trials
    fits; a long recording is loaded again rather than held). Errors are not kept: a bad
    file raises again. Blocks do not nest (the inner one is the outer one)."""
    global _LOADED
    if _LOADED is not None:
        yield
        return
    _LOADED = _Loaded(budget_mb)
    try:
        yield
    finally:
        _LOADED = None


def _once(kind: str, p: Path, args: tuple[Any, ...], load: Callable[[], _R]) -> _R:
    cache = _LOADED
    if cache is None:
        return load()
    try:
        st = p.stat()
        key: tuple[Any, ...] = (kind, str(p.resolve()), st.st_size, st.st_mtime_ns, args)
    except OSError:
        return load()  # the loader names the problem
    hit = cache.items.get(key)
    if hit is not None:
        cache.hits += 1
        return hit
    rec = load()
    arrays = [v for f in dataclasses.fields(rec)
              if isinstance(v := getattr(rec, f.name), np.ndarray)]
    size = sum(a.nbytes for a in arrays)
    if cache.used_bytes + size <= cache.budget_bytes:
        for a in arrays:
            a.flags.writeable = False
        cache.items[key] = rec
        cache.used_bytes += size
    return rec


def load_markers(
    path: str | Path,
    *,
    subject: str | None = None,
    units: str | None = None,
    rate_hz: float | None = None,
) -> MarkerRecording:
    """Load a marker file of any supported format: C3D, TRC, Vicon Nexus CSV or a plain
    ``LABEL (x)`` marker table (which needs ``rate_hz``). Inside :func:`loaded_once`, a file
    already loaded with the same arguments is not read again."""
    p = Path(path)
    return _once("markers", p, (subject, units, rate_hz),
                 lambda: _load_markers(p, subject, units, rate_hz))


def _load_markers(p: Path, subject: str | None, units: str | None,
                  rate_hz: float | None) -> MarkerRecording:
    fmt = detect_format(p)
    if fmt == "c3d":
        from kinect_eval.io.c3d import load_c3d

        return load_c3d(p, subject=subject, units=units)
    if fmt == "trc":
        from kinect_eval.io.trc import load_trc

        return load_trc(p, subject=subject, units=units)
    if fmt in ("vicon_csv", "marker_csv"):
        from kinect_eval.io.vicon_csv import load_vicon_csv

        return load_vicon_csv(p, subject=subject, units=units, rate_hz=rate_hz)
    raise InputFileError(p, f"a depth-camera skeleton ({fmt}), not a motion-capture marker file")


def _unknown_raise(p: Path, first: str) -> str:
    shown = first[:60] + ("..." if len(first) > 60 else "")
    raise _unknown(p, f"unrecognised header {shown!r}")


def load_skeleton(
    path: str | Path,
    *,
    sensor_model: str | None = None,
    sdk_version: str | None = None,
    units: str | None = None,
    body_id: int | None = None,
) -> SkeletonRecording:
    """Load a Kinect 2 or Azure Kinect skeleton file of any supported format.

    ``sensor_model`` (``"kinect2"`` / ``"azure_kinect"``), when given, must agree with the file.
    Inside :func:`loaded_once`, a file already loaded with the same arguments is not read
    again.
    """
    p = Path(path)
    return _once("skeleton", p, (sensor_model, sdk_version, units, body_id),
                 lambda: _load_skeleton(p, sensor_model, sdk_version, units, body_id))


def _load_skeleton(p: Path, sensor_model: str | None, sdk_version: str | None,
                   units: str | None, body_id: int | None) -> SkeletonRecording:
    fmt = detect_format(p)
    if fmt in MARKER_FORMATS:
        raise InputFileError(p, f"a motion-capture marker file ({fmt}), not a depth-camera "
                                "skeleton")
    file_model = SENSOR_OF_FORMAT[fmt]
    if sensor_model is not None and sensor_model != file_model:
        raise InputFileError(
            p, f"sensor model {sensor_model!r} expected, but the file is {fmt} ({file_model})"
        )
    if fmt == "kinect2_csv":
        from kinect_eval.io.kinect2_csv import load_kinect2_csv

        rec = load_kinect2_csv(p, body_id=body_id, units=units)
        if sdk_version and not rec.sdk_version:
            rec = _with_version(rec, sdk_version)
        return rec
    from kinect_eval.io.azure import load_azure_csv, load_azure_json

    if fmt == "azure_csv":
        return load_azure_csv(p, sdk_version=sdk_version, body_id=body_id, units=units)
    return load_azure_json(p, sdk_version=sdk_version, body_id=body_id, units=units)


def _with_version(rec: SkeletonRecording, v: str) -> SkeletonRecording:
    from dataclasses import replace

    return replace(rec, sdk_version=v)


def load_any(path: str | Path, **kw: Any) -> MarkerRecording | SkeletonRecording:
    """Load any supported file: marker files -> MarkerRecording (``subject=``, ``units=``,
    ``rate_hz=`` accepted), skeleton files -> SkeletonRecording (keywords of
    :func:`load_skeleton`)."""
    p = Path(path)
    fmt = detect_format(p)
    if fmt in MARKER_FORMATS:
        return load_markers(p, subject=kw.get("subject"), units=kw.get("units"),
                            rate_hz=kw.get("rate_hz"))
    kw = {k: v for k, v in kw.items() if k in ("sensor_model", "sdk_version", "units", "body_id")}
    return load_skeleton(p, **kw)
