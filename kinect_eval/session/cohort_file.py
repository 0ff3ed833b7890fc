"""``cohort.toml``: which sessions make a cohort, and the subjects' covariates (docs/cohort.md).

::

    schema_version = 1
    name = "simulated-12"
    glob = "S*"                 # optional: every folder matching it (relative to this file)
                                # that holds a session.toml; its subject id is the folder name

    [statistics]                # optional
    seed = 0                    # of the bootstrap (every CI is reproducible)
    bootstrap = 2000            # resamples
    confidence = 0.95

    [[subjects]]                # optional, one per subject (with glob: adds covariates)
    id = "S01"
    session = "S01"             # folder, relative to this file (default: the id)
    height_m = 1.72             # optional covariates: height_m, sex, age_years, group
    sex = "F"

Problems are collected and raised together as one :class:`~kinect_eval.errors.CohortError`,
each naming the file and the key, as the session manifest's are.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from kinect_eval.errors import CohortError, KinectEvalError
from kinect_eval.io.resources import read_toml
from kinect_eval.session.cohort import COVARIATES, Cohort, CohortSession
from kinect_eval.session.manifest_file import _Checker, _join, _tname, dump_manifest

__all__ = ["COHORT_NAME", "SCHEMA_VERSION", "cohort_path_of", "dump_cohort", "load_cohort"]

COHORT_NAME = "cohort.toml"
SCHEMA_VERSION = 1
_TOP = ("schema_version", "name", "glob", "statistics", "subjects")
_STATS = ("seed", "bootstrap", "confidence")
_SUBJECT = ("id", "session", *COVARIATES)


def cohort_path_of(path: str | Path) -> Path:
    """The cohort file: ``path`` itself, or ``path/cohort.toml`` for a folder."""
    p = Path(path)
    return p / COHORT_NAME if p.is_dir() else p


def _covariate(ck: _Checker, value: Any, key: str, where: str) -> Any:
    kind = COVARIATES[key]
    path = _join(where, key)
    if kind is float:
        v = ck.number_value(value, path)
        if v is not None and v <= 0:
            ck.add(path, f"must be positive, got {v}")
            return None
        return v
    if not isinstance(value, str) or not value.strip():
        ck.add(path, f"must be a non-empty string, not {_tname(value)}")
        return None
    return value


def _subject_id(ck: _Checker, v: Any, path: str) -> str | None:
    if not isinstance(v, str) or not v.strip():
        ck.add(path, f"must be a non-empty string, not {_tname(v)}")
        return None
    if "/" in v or "\\" in v or v in (".", ".."):
        ck.add(path, f"{v!r} cannot name a folder (no '/', '\\\\', '.' or '..')")
        return None
    return v


def _read_cohort_file(path: str | Path) -> tuple[Path, dict[str, Any]]:
    """The resolved manifest path (``path`` or its ``cohort.toml``) and its parsed table."""
    given = Path(path)
    mpath = cohort_path_of(given)
    if not mpath.exists():
        raise CohortError(f"{given}: no such cohort file"
                          + (f" (no {COHORT_NAME} in this folder)" if given.is_dir() else ""))
    try:
        data = read_toml(mpath)
    except KinectEvalError as exc:
        raise CohortError(str(exc)) from None
    return mpath.resolve(), data


def _statistics(ck: _Checker, data: Mapping[str, Any]) -> tuple[int, int, float]:
    """``[statistics]``: the bootstrap seed, its number of resamples and the confidence
    level (defaults 0, 2000, 0.95; a bad value is a problem and keeps the default)."""
    seed, n_boot, conf = 0, 2000, 0.95
    st = ck.table(data, "statistics", "", required=False)
    if st is not None:
        ck.unknown_keys(st, _STATS, "statistics")
        if "seed" in st:
            if isinstance(st["seed"], bool) or not isinstance(st["seed"], int) \
                    or st["seed"] < 0:
                ck.add("statistics.seed", f"must be a non-negative integer, not "
                                          f"{_tname(st['seed'])}")
            else:
                seed = int(st["seed"])
        if "bootstrap" in st:
            b = st["bootstrap"]
            if isinstance(b, bool) or not isinstance(b, int) or b < 100:
                ck.add("statistics.bootstrap", f"must be an integer of at least 100 "
                                               f"resamples, not {_tname(b)}")
            else:
                n_boot = int(b)
        if "confidence" in st:
            c = ck.number_value(st["confidence"], "statistics.confidence")
            if c is not None and not 0.5 <= c < 1.0:
                ck.add("statistics.confidence", f"must be in [0.5, 1), got {c}")
            elif c is not None:
                conf = float(c)
    return seed, n_boot, conf


def _glob_sessions(ck: _Checker, data: Mapping[str, Any], root: Path) -> dict[str, Path]:
    """``glob``: subject id (folder name) -> resolved session folder, for each folder under
    ``root`` matching it that holds a ``session.toml`` (none without ``glob``)."""
    found: dict[str, Path] = {}
    glob = ck.string(data, "glob", "", required=False)
    if glob is not None:
        matches = sorted(p for p in root.glob(glob) if (p / "session.toml").is_file())
        if not matches:
            ck.add("glob", f"{glob!r} matches no folder holding a session.toml under {root}")
        for p in matches:
            found[p.name] = p.resolve()
    return found


def _listed_subjects(ck: _Checker, data: Mapping[str, Any], root: Path,
                     found: Mapping[str, Path]) -> dict[str, tuple[Path, dict[str, Any]]]:
    """``[[subjects]]``: subject id -> (session folder, covariates) for each good table (a
    session given relative to ``root``, else the folder ``glob`` found, else ``root/<id>``);
    a bad one is a problem and left out."""
    listed: dict[str, tuple[Path, dict[str, Any]]] = {}
    subjects = data.get("subjects", [])
    if not isinstance(subjects, list) or not all(isinstance(s, dict) for s in subjects):
        ck.add("subjects", "must be an array of tables ([[subjects]])")
        subjects = []
    for i, tab in enumerate(subjects):
        where = f"subjects[{i}]"
        ck.unknown_keys(tab, _SUBJECT, where)
        if "id" not in tab:
            ck.add(_join(where, "id"), "missing (required)")
            continue
        sid = _subject_id(ck, tab["id"], _join(where, "id"))
        if sid is None:
            continue
        if sid in listed:
            ck.add(_join(where, "id"), f"subject {sid!r} is listed twice")
            continue
        if "session" in tab:
            rel = ck.string(tab, "session", where, required=True)
            if rel is None:
                continue
            folder = (root / rel).resolve()
        else:
            folder = found.get(sid, (root / sid).resolve())
        if not (folder / "session.toml").is_file():
            ck.add(_join(where, "session") if "session" in tab else _join(where, "id"),
                   f"{folder}: no session.toml there (not a session folder)")
            continue
        cov = {k: _covariate(ck, tab[k], k, where) for k in COVARIATES if k in tab}
        listed[sid] = (folder, {k: v for k, v in cov.items() if v is not None})
    return listed


def _cohort_sessions(ck: _Checker, found: Mapping[str, Path],
                     listed: Mapping[str, tuple[Path, dict[str, Any]]]
                     ) -> dict[str, CohortSession]:
    """The sessions ``glob`` found and those ``[[subjects]]`` lists (a listed subject's
    covariates); a listed session other than the one the glob found, or two subjects with
    one session, is a problem."""
    sessions: dict[str, CohortSession] = {}
    for sid, p in found.items():
        sessions[sid] = CohortSession(sid, p, {})
    for sid, (p, cov) in listed.items():
        if sid in found and found[sid] != p:
            ck.add("subjects", f"subject {sid!r}: its session {p} is not the folder {sid} the "
                               "glob found")
        sessions[sid] = CohortSession(sid, p, cov)
    by_path: dict[Path, str] = {}
    for sid, s in sorted(sessions.items()):
        if s.path in by_path:
            ck.add("subjects", f"subjects {by_path[s.path]!r} and {sid!r} name the same "
                               f"session {s.path}")
        by_path[s.path] = sid
    return sessions


def load_cohort(path: str | Path) -> Cohort:
    """Parse and check a cohort manifest (a ``cohort.toml`` or the folder holding one).

    Session folders are resolved relative to the manifest's folder and must hold a
    ``session.toml``; subjects are sorted by id; duplicate ids and sessions are refused."""
    mpath, data = _read_cohort_file(path)
    root = mpath.parent
    ck = _Checker(str(mpath))
    ck.unknown_keys(data, _TOP, "")
    if "schema_version" not in data:
        ck.add("schema_version", f"missing (required; this version reads {SCHEMA_VERSION})")
    elif data["schema_version"] != SCHEMA_VERSION:
        ck.add("schema_version", f"this version reads {SCHEMA_VERSION}, not "
                                 f"{data['schema_version']!r}")
    name = ck.string(data, "name", "", required=False) or root.name
    seed, n_boot, conf = _statistics(ck, data)
    found = _glob_sessions(ck, data, root)
    listed = _listed_subjects(ck, data, root, found)
    sessions = _cohort_sessions(ck, found, listed)
    if not sessions and not ck.problems:
        ck.add("", "lists no session (give glob = \"S*\" or [[subjects]] tables)")
    if ck.problems:
        raise CohortError(f"{len(ck.problems)} problem(s):\n" + "\n".join(ck.problems))
    return Cohort(name=name, path=mpath,
                  sessions=tuple(sessions[k] for k in sorted(sessions)),
                  seed=seed, n_bootstrap=n_boot, confidence=conf)


def dump_cohort(name: str, subjects: Sequence[Mapping[str, Any]], *, glob: str | None = None,
                seed: int = 0, bootstrap: int = 2000, confidence: float = 0.95) -> str:
    """The TOML text of a cohort manifest (``subjects``: tables with ``id`` and optionally
    ``session`` and covariates); :func:`load_cohort` reads it back."""
    head = ("# A cohort of kinect-eval sessions (docs/cohort.md): kinect-eval cohort "
            f"{COHORT_NAME} --out DIR\n")
    body = dump_manifest({
        "schema_version": SCHEMA_VERSION, "name": name, "glob": glob,
        "statistics": {"seed": seed, "bootstrap": bootstrap, "confidence": confidence},
        "subjects": [dict(s) for s in subjects],
    })
    return head + body
