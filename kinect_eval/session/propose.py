"""``kinect-eval init``'s guesses: trials, sensors and sync groups from file names and stamps.

Pure (no file access): :func:`kinect_eval.session.manifest_file.init_session` scans the folder and
writes the manifest; the rules that group files by their names are here.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import Any

import numpy as np

from kinect_eval.session.manifest import FORMAT_MODEL, MAX_ID_LENGTH, MOCAP_FORMATS, sanitize_id

__all__ = [
    "ProposedSensor",
    "ProposedSession",
    "ProposedTrial",
    "guess_placement_deg",
    "propose_session",
    "propose_sync_groups",
    "split_tokens",
]


def split_tokens(stem: str) -> list[str]:
    """A file stem's lower-case tokens, split on ``_ - . `` and spaces (``K2_m80-Squat`` ->
    ``["k2", "m80", "squat"]``)."""
    return [t for t in re.split(r"[_\-. ]+", stem.lower()) if t]


_PLACEMENT_RES = (
    (re.compile(r"^(?:m|minus|neg|n)(\d{1,3})$"), -1.0),
    (re.compile(r"^(?:p|plus|pos)(\d{1,3})$"), 1.0),
)


def guess_placement_deg(tokens: Iterable[str]) -> float | None:
    """A placement angle spelled in name tokens (``m80`` -> -80, ``p80`` -> +80, ``0``/``front``
    -> 0), or None when the name does not say."""
    for tok in tokens:
        for rx, sign in _PLACEMENT_RES:
            m = rx.match(tok)
            if m and float(m.group(1)) <= 180.0:
                return sign * float(m.group(1))
        if tok in ("0", "000", "front", "center", "centre", "middle"):
            return 0.0
    return None


# --------------------------------------------------------------------------------------------
# init's guesses: trials and sensors from relative file names (pure).
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProposedSensor:
    """A sensor ``init`` proposes: the folder/prefix its files share, its model guessed from the
    file format, and a placement angle guessed from its name (None when the name says none)."""

    id: str
    model: str
    folder: str
    prefix: str
    placement_deg: float | None
    sync_group: str | None = None


@dataclass(frozen=True)
class ProposedTrial:
    """A trial ``init`` proposes: its C3D (relative POSIX path) and sensor id -> recording."""

    id: str
    c3d: str
    recordings: dict[str, str]


@dataclass(frozen=True)
class ProposedSession:
    """What ``init`` found: sensors, trials, and notes on files it could not place."""

    sensors: tuple[ProposedSensor, ...]
    trials: tuple[ProposedTrial, ...]
    notes: tuple[str, ...]


def _find_run(tokens: Sequence[str], run: Sequence[str]) -> int:
    """Index of ``run`` as a contiguous sub-sequence of ``tokens``, or -1."""
    n = len(run)
    if n == 0:
        return -1
    for i in range(len(tokens) - n + 1):
        if list(tokens[i : i + n]) == list(run):
            return i
    return -1


def propose_session(files: Sequence[tuple[str, str]]) -> ProposedSession:
    """Group files into trials and sensors by their names (the rule ``kinect-eval init`` uses).

    ``files`` are ``(relative POSIX path, format)`` pairs, format as from ``detect_format``
    (``"c3d"``, ``"kinect2_csv"``, ``"azure_csv"``, ``"azure_json"``).

    Rule (documented in ``docs/session.md``):

    1. Each C3D file is a trial. Its id is the C3D's file stem; when two C3D files share a stem
       (``squat/mocap.c3d``, ``walk/mocap.c3d``) the id is the C3D's folder name instead.
    2. A recording belongs to the trial whose id appears in its file stem as a run of whole
       tokens (tokens split on ``_ - .`` and spaces, case ignored; the longest id wins). The
       tokens left once the trial id is removed, with the file's folder, name its sensor
       (``kinect2/k2_m80_squat.csv`` -> trial ``squat``, sensor ``k2_m80`` in ``kinect2/``).
    3. Otherwise, a recording in the same folder as exactly one C3D belongs to that trial, and
       its whole stem names the sensor (``squat/kinect_left.csv`` -> sensor ``kinect_left``).
       A folder named like the trial is the trial's, not the sensor's: ``squat/kinect_left.csv``
       and ``wave/kinect_left.csv`` are one sensor.
    4. Otherwise, when there is a single trial, the recording belongs to it (sensor: its stem).
    5. Anything else is left out, with a note. One sensor = one distinct (folder, prefix); its
       id is the prefix, or the folder name when the prefix is empty, made unique with the
       folder name when two folders share a prefix.
    """
    notes: list[str] = []
    c3ds = sorted(p for p, f in files if f in MOCAP_FORMATS)
    recs = sorted((p, f) for p, f in files if f in FORMAT_MODEL)
    for p, f in files:
        if f not in MOCAP_FORMATS and f not in FORMAT_MODEL:
            notes.append(f"{p}: format {f!r} is not a recording init knows; left out")
    trial_of_c3d = _trial_ids(c3ds)
    assigned = _assign_recordings(recs, trial_of_c3d, notes)

    # Sensors: one per distinct (folder, prefix).
    keys: list[tuple[str, str]] = []
    model_of: dict[tuple[str, str], str] = {}
    for _tid, folder, prefix, p, fmt in assigned:
        key = (folder, prefix)
        if key not in model_of:
            keys.append(key)
            model_of[key] = FORMAT_MODEL[fmt]
        elif model_of[key] != FORMAT_MODEL[fmt]:
            notes.append(f"{p}: a {FORMAT_MODEL[fmt]} file among {model_of[key]} files of the "
                         f"same sensor; check its sensor")
    sensor_id = _sensor_ids(keys)
    sensors = tuple(
        ProposedSensor(
            id=sensor_id[key],
            model=model_of[key],
            folder=key[0],
            prefix=key[1],
            placement_deg=guess_placement_deg(split_tokens(key[1] or PurePosixPath(key[0]).name)),
        )
        for key in keys
    )

    rec_of: dict[str, dict[str, str]] = {tid: {} for tid in trial_of_c3d.values()}
    for tid, folder, prefix, p, _fmt in assigned:
        sid = sensor_id[(folder, prefix)]
        if sid in rec_of[tid]:
            notes.append(f"{p}: trial {tid!r} already has {rec_of[tid][sid]} for sensor "
                         f"{sid!r}; left out")
            continue
        rec_of[tid][sid] = p
    trials = tuple(
        ProposedTrial(id=tid, c3d=p, recordings=dict(rec_of[tid]))
        for p, tid in trial_of_c3d.items()
    )
    for t in trials:
        for s in sensors:
            if s.id not in t.recordings:
                notes.append(f"trial {t.id!r} has no recording of sensor {s.id!r}; add one "
                             f"or remove the sensor")
    return ProposedSession(sensors=sensors, trials=trials, notes=tuple(notes))


def _unique_id(base: str, taken: set[str]) -> str:
    """``base``, or ``base_2``, ``base_3``, ... (within :data:`MAX_ID_LENGTH`) if taken; the
    id returned is added to ``taken``."""
    cand, k = base, 2
    while cand in taken:
        cand = f"{base[:MAX_ID_LENGTH - 1 - len(str(k))]}_{k}"
        k += 1
    taken.add(cand)
    return cand


def _trial_ids(c3ds: Sequence[str]) -> dict[str, str]:
    """Rule 1: marker file -> trial id (its stem; its folder name when stems repeat)."""
    stems = [PurePosixPath(p).stem for p in c3ds]
    trial_of_c3d: dict[str, str] = {}
    used: set[str] = set()
    for p, stem in zip(c3ds, stems, strict=True):
        base = stem
        if stems.count(stem) > 1:
            base = PurePosixPath(p).parent.name or stem
        trial_of_c3d[p] = _unique_id(sanitize_id(base, "trial"), used)
    return trial_of_c3d


def _assign_recordings(recs: Sequence[tuple[str, str]], trial_of_c3d: Mapping[str, str],
                       notes: list[str]) -> list[tuple[str, str, str, str, str]]:
    """Rules 2-4: each recording's ``(trial, sensor folder, prefix, path, format)``; the
    recordings no rule places are noted and left out."""
    trial_tokens = {tid: split_tokens(tid) for tid in trial_of_c3d.values()}
    c3d_folder_trials: dict[str, list[str]] = {}
    for p, tid in trial_of_c3d.items():
        c3d_folder_trials.setdefault(str(PurePosixPath(p).parent), []).append(tid)
    assigned: list[tuple[str, str, str, str, str]] = []
    for p, fmt in recs:
        pp = PurePosixPath(p)
        folder = str(pp.parent)
        toks = split_tokens(pp.stem)
        best: tuple[int, str, int] | None = None
        for tid, ttoks in trial_tokens.items():
            i = _find_run(toks, ttoks)
            if i >= 0 and (best is None or len(ttoks) > best[0]):
                best = (len(ttoks), tid, i)
        if best is not None:
            n, tid, i = best
            prefix = "_".join(toks[:i] + toks[i + n :])
        elif len(c3d_folder_trials.get(folder, [])) == 1:
            tid = c3d_folder_trials[folder][0]
            prefix = "_".join(toks)
        elif len(trial_of_c3d) == 1:
            tid = next(iter(trial_of_c3d.values()))
            prefix = "_".join(toks)
        else:
            notes.append(f"{p}: no trial's name in the file name; left out")
            continue
        # the trial's own folder (``squat/``) is not part of the sensor's identity
        sensor_folder = str(PurePosixPath(*[c for c in pp.parent.parts
                                            if split_tokens(c) != trial_tokens[tid]]))
        assigned.append((tid, sensor_folder, prefix, p, fmt))
    return assigned


def _sensor_ids(keys: Sequence[tuple[str, str]]) -> dict[tuple[str, str], str]:
    """Rule 5: a sensor id per distinct (folder, prefix): the prefix, or the folder name when
    the prefix is empty, with the folder name added when two folders share a prefix."""
    prefix_count: dict[str, int] = {}
    for _folder, prefix in keys:
        prefix_count[prefix] = prefix_count.get(prefix, 0) + 1
    sensor_id: dict[tuple[str, str], str] = {}
    taken: set[str] = set()
    for n_sensor, (folder, prefix) in enumerate(keys, start=1):
        folder_name = PurePosixPath(folder).name
        if not prefix:
            base = folder_name or f"sensor{n_sensor}"
        elif prefix_count[prefix] > 1 and folder_name:
            base = f"{folder_name}_{prefix}"
        else:
            base = prefix
        sensor_id[(folder, prefix)] = _unique_id(sanitize_id(base, f"sensor{n_sensor}"), taken)
    return sensor_id


def _stamps_coincide(a: Any, b: Any, tol_s: float, share: float) -> bool:
    """True when the frames of ``b`` fall within ``tol_s`` of a frame of ``a`` for at least
    ``share`` of ``b``'s frames inside their overlap (and the overlap has 10 frames)."""
    ta = np.asarray(a, dtype=float)
    tb = np.asarray(b, dtype=float)
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    inside = tb[(tb >= lo) & (tb <= hi)]
    if inside.size < 10:
        return False
    i = np.clip(np.searchsorted(ta, inside), 1, ta.size - 1)
    d = np.minimum(np.abs(ta[i] - inside), np.abs(ta[i - 1] - inside))
    return bool(np.mean(d <= tol_s) >= share)


def propose_sync_groups(stamps: Mapping[str, Mapping[str, Any]], *, tol_s: float = 0.002,
                        share: float = 0.9) -> dict[str, str]:
    """Sync groups ``init`` proposes from the recordings' time stamps.

    ``stamps[trial][sensor]`` is a recording's ``(N,)`` time stamps (s). Two sensors are on one
    clock when, in every trial holding both, their frames coincide (within ``tol_s`` for
    ``share`` of the frames of their overlap, :func:`_stamps_coincide`) — frames captured
    together on one clock, as a daisy-chained Azure master and its subordinates are. Groups are
    the connected sets of two sensors or more, named ``sync1``, ``sync2``, ... in order of
    their first sensor. Returns sensor id -> group id.
    """
    sensors: list[str] = []
    for per in stamps.values():
        for sid in per:
            if sid not in sensors:
                sensors.append(sid)
    parent = {s: s for s in sensors}

    def find(x: str) -> str:
        while parent[x] != x:
            x = parent[x]
        return x

    for i, a in enumerate(sensors):
        for b in sensors[i + 1:]:
            shared = [per for per in stamps.values() if a in per and b in per]
            if shared and all(_stamps_coincide(per[a], per[b], tol_s, share)
                              and _stamps_coincide(per[b], per[a], tol_s, share)
                              for per in shared):
                parent[find(b)] = find(a)
    members: dict[str, list[str]] = {}
    for s in sensors:
        members.setdefault(find(s), []).append(s)
    out: dict[str, str] = {}
    k = 0
    for s in sensors:
        group = members.get(find(s), [])
        if len(group) < 2 or s in out:
            continue
        k += 1
        for m in group:
            out[m] = f"sync{k}"
    return out
