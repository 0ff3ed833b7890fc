"""``simulate_session``: a complete session folder of a protocol, with ground truth."""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kinect_eval.simulate.protocol import load_simulation_protocol
from kinect_eval.simulate.recordings import simulate_arrays
from kinect_eval.simulate.writer import prepare_output, write_session

__all__ = ["MAX_COHORT_SUBJECTS", "STATURE_BY_SEX_M", "SimulatedCohort", "SimulatedSession",
           "cohort_subject", "simulate_cohort", "simulate_session", "temporary_session"]


@dataclass(frozen=True)
class SimulatedSession:
    """What :func:`simulate_session` wrote.

    ``root`` the session folder, ``manifest_path`` its ``session.toml``, ``trials`` and
    ``sensors`` the ids, ``time_offsets_s[trial][sensor]`` the true clock offsets (also in
    ``truth/cameras.json``), ``n_mocap_frames[trial]``, ``stature_m`` of the subject,
    ``elapsed_s`` the wall time of the simulation and of the writing.
    """

    root: Path
    manifest_path: Path
    protocol: str
    seed: int
    trials: tuple[str, ...]
    sensors: tuple[str, ...]
    time_offsets_s: dict[str, dict[str, float]]
    n_mocap_frames: dict[str, int]
    mocap_rate_hz: float
    stature_m: float
    elapsed_s: float
    profile: str | None = None


def simulate_session(
    out_dir: str | Path,
    protocol: str | Path = "colombel2020",
    seed: int = 0,
    tasks: list[str] | None = None,
    repetitions: int | None = None,
    duration_s: float | None = None,
    mocap_rate_hz: float | None = None,
    *,
    force: bool = False,
    name: str = "S01",
    profile: str | Path | None = None,
    true_offsets: bool = False,
    stature_m: float | None = None,
) -> SimulatedSession:
    """Simulate ``protocol`` with ``seed`` and write the session folder ``out_dir``.

    ``tasks`` (default: all of the protocol's), ``repetitions`` per task, ``duration_s`` (cap
    of each trial's length) make small sessions; ``mocap_rate_hz`` overrides the protocol's
    capture rate; ``profile`` merges a stress profile (``protocols/stress/<name>.toml``) into
    the protocol; ``true_offsets`` writes the true clock offsets into the manifest (the
    pipeline then uses them instead of estimating them); ``stature_m`` fixes the subject's
    stature (else drawn from the protocol's ``[subject]``). Refuses a non-empty ``out_dir``
    unless ``force``; writes all or nothing.
    """
    t0 = time.perf_counter()
    prepare_output(Path(out_dir), force)          # refuse early, before any long work
    proto = load_simulation_protocol(protocol, profile)
    arrays = simulate_arrays(proto, seed, tasks=tasks, repetitions=repetitions,
                             duration_s=duration_s, mocap_rate_hz=mocap_rate_hz,
                             stature_m=stature_m)
    root = write_session(arrays, out_dir, name=name, force=force, true_offsets=true_offsets)
    return SimulatedSession(
        root=root, manifest_path=root / "session.toml", protocol=proto.name, seed=seed,
        trials=tuple(t.id for t in arrays.trials), sensors=tuple(s.id for s in proto.sensors),
        time_offsets_s={t.id: {k: c.offset_s for k, c in t.cameras.items()}
                        for t in arrays.trials},
        n_mocap_frames={t.id: int(t.mocap_time_s.size) for t in arrays.trials},
        mocap_rate_hz=arrays.mocap_rate_hz, stature_m=arrays.subject.stature_m,
        elapsed_s=time.perf_counter() - t0, profile=proto.profile,
    )


@contextlib.contextmanager
def temporary_session(
    protocol: str | Path = "colombel2020",
    profile: str | Path | None = None,
    seed: int = 0,
    *,
    tasks: list[str] | None = None,
    repetitions: int | None = None,
    duration_s: float | None = None,
    true_offsets: bool = False,
    dir: str | Path | None = None,
) -> Iterator[SimulatedSession]:
    """A simulated session of (``protocol``, ``profile``, ``seed``) in a temporary folder,
    removed on exit::

        with temporary_session("colombel2020", "swaps", seed=1000, repetitions=3) as s:
            result = run_session(s.root, None, RunOptions(...))
    """
    with tempfile.TemporaryDirectory(prefix="kinect-eval-sim-", dir=dir) as tmp:
        yield simulate_session(Path(tmp) / "session", protocol=protocol, seed=seed,
                               tasks=tasks, repetitions=repetitions, duration_s=duration_s,
                               profile=profile, true_offsets=true_offsets)


#: Stature (m) by sex, mean and SD: the 2012 US Army anthropometric survey ANSUR II (Gordon
#: C.C. et al. 2014, *2012 Anthropometric Survey of U.S. Army Personnel: Methods and Summary
#: Statistics*, NATICK/TR-15/007; men n = 4082, women n = 1986). The segment proportions are
#: Winter's (Drillis & Contini 1966, :mod:`kinect_eval.simulate.anthropometry`).
STATURE_BY_SEX_M: dict[str, tuple[float, float]] = {"M": (1.756, 0.069), "F": (1.629, 0.064)}

#: how many subjects a simulated cohort may have (subject seeds are ``seed * 1000 + k``)
MAX_COHORT_SUBJECTS = 999


@dataclass(frozen=True)
class SimulatedCohort:
    """What :func:`simulate_cohort` wrote: ``root``, its ``cohort.toml`` and the sessions."""

    root: Path
    manifest_path: Path
    seed: int
    sessions: tuple[SimulatedSession, ...]
    sexes: tuple[str, ...]
    elapsed_s: float


def cohort_subject(seed: int, k: int) -> tuple[int, str, float]:
    """Subject ``k`` (1-based) of the cohort of ``seed``: its session seed ``seed * 1000 + k``,
    its sex (``"F"``/``"M"``, even odds) and its stature (normal, ANSUR II's mean and SD of
    that sex, clipped to ±2.5 SD), from a generator seeded with ``(seed, k)``."""
    rng = np.random.default_rng([int(seed), int(k), 14])
    sex = "F" if rng.random() < 0.5 else "M"
    mean, sd = STATURE_BY_SEX_M[sex]
    z = float(np.clip(rng.standard_normal(), -2.5, 2.5))
    return int(seed) * 1000 + int(k), sex, round(mean + sd * z, 4)


def simulate_cohort(
    out_dir: str | Path,
    n_subjects: int,
    protocol: str | Path = "colombel2020",
    seed: int = 0,
    tasks: list[str] | None = None,
    repetitions: int | None = None,
    duration_s: float | None = None,
    mocap_rate_hz: float | None = None,
    *,
    force: bool = False,
    profile: str | Path | None = None,
    true_offsets: bool = False,
) -> SimulatedCohort:
    """``n_subjects`` sessions ``out_dir/S01 ...`` (subject ``k``: :func:`cohort_subject`) and
    ``out_dir/cohort.toml`` listing them with their sex and height. Written whole or not at
    all; a non-empty ``out_dir`` is refused unless ``force``."""
    from kinect_eval.errors import KinectEvalError
    from kinect_eval.io.atomic import staged_folder, write_text
    from kinect_eval.session.cohort_file import COHORT_NAME, dump_cohort

    if not 1 <= n_subjects <= MAX_COHORT_SUBJECTS:
        raise KinectEvalError(f"--subjects must be between 1 and {MAX_COHORT_SUBJECTS}, "
                              f"got {n_subjects}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    prepare_output(out, force)
    width = max(2, len(str(n_subjects)))
    with staged_folder(out) as stage:  # the cohort folder appears whole, or not at all
        sims, sexes, rows = [], [], []
        for k in range(1, n_subjects + 1):
            sid = f"S{k:0{width}d}"
            s_seed, sex, stature = cohort_subject(seed, k)
            sims.append(simulate_session(
                stage / sid, protocol=protocol, seed=s_seed, tasks=tasks,
                repetitions=repetitions, duration_s=duration_s, mocap_rate_hz=mocap_rate_hz,
                name=sid, profile=profile, true_offsets=true_offsets, stature_m=stature))
            sexes.append(sex)
            rows.append({"id": sid, "session": sid, "height_m": stature, "sex": sex})
        write_text(stage / COHORT_NAME, dump_cohort(f"simulated-{n_subjects}-seed{seed}", rows,
                                                    seed=seed))
    sims = [dataclasses.replace(s, root=out / s.root.name,
                                manifest_path=out / s.root.name / "session.toml")
            for s in sims]
    return SimulatedCohort(root=out, manifest_path=out / COHORT_NAME, seed=seed,
                           sessions=tuple(sims), sexes=tuple(sexes),
                           elapsed_s=time.perf_counter() - t0)
