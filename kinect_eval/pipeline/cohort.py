"""Cohorts: every session of many subjects evaluated, then the statistics a validation study
reports, over subjects (docs/cohort.md).

>>> from kinect_eval.pipeline.cohort import CohortOptions, run_cohort     # doctest: +SKIP
>>> result = run_cohort("study/cohort.toml", "results", CohortOptions(jobs=2))
>>> result.table2.head()                                                  # doctest: +SKIP

* A cohort is data: ``cohort.toml`` (:mod:`kinect_eval.session.cohort_file`) lists the
  session folders (or a glob) and optional per-subject covariates.
* Each session is one task, run by :func:`evaluate_session` (the same code as
  ``kinect-eval run``, one process per session, its outputs kept in ``DIR/sessions/<id>``);
  the task returns a small table, one row per subject x series x joint or segment
  (:func:`kinect_eval.evaluation.cohort.subject_summary`): the subject's mean, SD and RMSE
  over its frames.
* Executors: ``local`` (processes on this machine, :class:`ProcessPoolExecutor`) or ``dask``
  (an existing ``dask.distributed`` scheduler, or a ``LocalCluster`` the caller made). The
  tasks are deterministic and the aggregation runs here, in the client, on the tables sorted
  by subject: both executors give byte-identical tables.
* Failures do not sink a cohort: a session with bad input (a :class:`KinectEvalError`) is
  reported at once (it would fail the same way again); any other failure, a crashed worker
  process included, is retried once, and a session failing twice is reported. The others go
  on; ``fail_fast`` stops at the first failure instead.
* The statistics (:func:`kinect_eval.evaluation.cohort.aggregate`) are computed here, in the
  client, once every session is back.
* Written whole or not at all, and resumable: everything goes into the staging folder
  ``.NAME.partial`` beside ``--out`` (:func:`kinect_eval.io.atomic.resumable_stage`), renamed
  onto ``--out`` at the end. A cohort stopped at any point (killed, interrupted) keeps it;
  ``resume=True`` (``--resume``) continues it: a session is reused when its record
  (``sessions/.<id>.resume.json``, written when it completed) holds the same key as now
  (:func:`session_key`: its inputs' hashes, the protocol, the run options, the package
  version), and run again otherwise. ``cohort.json`` lists both (``reused``,
  ``recomputed``); the tables are byte-identical to an uninterrupted run's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import platform
import shutil
import socket
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kinect_eval import __version__
from kinect_eval.errors import Interrupted, KinectEvalError, OutputWriteError
from kinect_eval.evaluation.cohort import (
    CohortResult,
    SessionOutcome,
    aggregate,
    subject_summary,
)
from kinect_eval.report.cohort_outputs import write_json, write_outputs
from kinect_eval.session.cohort import Cohort, CohortSession

__all__ = ["EXECUTORS", "CohortOptions", "evaluate_session", "run_cohort", "session_key"]


EXECUTORS = ("local", "dask")







@dataclass(frozen=True)
class CohortOptions:
    """What ``kinect-eval cohort`` can be asked.

    jobs : sessions run at once by the local executor (one process each);
    executor : ``"local"`` or ``"dask"``;
    scheduler : the dask scheduler address (``tcp://HOST:8786``) for ``executor="dask"``;
        ignored when a ``client`` is given to :func:`run_cohort`;
    fail_fast : stop at the first failed session (the others are reported as not run);
    run : the options every session is run with (its ``jobs`` is forced to 1: the
        parallelism is across sessions).
    """

    jobs: int = 1
    executor: str = "local"
    scheduler: str | None = None
    fail_fast: bool = False
    run: Any = None  # kinect_eval.pipeline.run.RunOptions (None: its defaults)








# --------------------------------------------------------------------------- one session






def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def evaluate_session(session: CohortSession, out_dir: str | None, run_options: Any = None,
                     *, force: bool = False) -> SessionOutcome:
    """The task of one session: ``run_session`` (outputs into ``out_dir`` when given), then
    :func:`subject_summary`. A :class:`KinectEvalError` (bad input: it would fail the same way
    again) comes back as a failed outcome; any other exception is raised, so that the
    executor retries the task. :class:`OutputWriteError` (no room) is raised: it stops the
    cohort."""
    from kinect_eval.pipeline.run import RunOptions, run_session

    t0 = time.perf_counter()
    opts = dataclasses.replace(run_options or RunOptions(), jobs=1)
    try:
        result = run_session(session.path, out_dir, opts, force=force)
    except OutputWriteError:
        raise  # no room for the outputs: the cohort stops (run_cohort)
    except KinectEvalError as exc:
        return SessionOutcome(subject=session.subject, ok=False, error=str(exc),
                              elapsed_s=time.perf_counter() - t0, worker=_worker_name())
    summary = subject_summary(session.subject, result.trials)
    inputs: dict[str, str] = {}
    timings: dict[str, Any] = {}
    if result.out_dir is not None:
        run = json.loads((Path(result.out_dir) / "run.json").read_text(encoding="utf-8"))
        inputs = dict(run.get("inputs", {}))
        t = run.get("timings_s", {})
        timings = {k: v for k, v in t.items() if isinstance(v, int | float)}
    return SessionOutcome(subject=session.subject, ok=True, summary=summary,
                          elapsed_s=time.perf_counter() - t0, worker=_worker_name(),
                          inputs=inputs, session_timings_s=timings)


# --------------------------------------------------------------------------- executors

def _failed(session: CohortSession, error: str, attempts: int) -> SessionOutcome:
    return SessionOutcome(subject=session.subject, ok=False, error=error, attempts=attempts)


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def _local_pass(pending: list[CohortSession], *, pool_size: int,
                task: Callable[..., SessionOutcome],
                out_of: Callable[[CohortSession], str | None], run_options: Any, force: bool,
                done: Callable[[SessionOutcome], None], retry: list[tuple[CohortSession, str]],
                stopped: Callable[[], bool], fail_fast: bool) -> list[CohortSession]:
    """Run ``pending`` in one pool of ``pool_size`` processes, at most ``pool_size`` at a time.
    Failures go to ``retry``; returns the sessions not started when the pool broke (or when
    ``stopped()``: what was running then finishes and is recorded)."""
    from kinect_eval.pipeline.run import worker_init

    pending = list(pending)
    running: dict[Future[SessionOutcome], CohortSession] = {}
    broken = False
    with ProcessPoolExecutor(max_workers=pool_size, initializer=worker_init) as pool:
        while pending or running:
            while pending and len(running) < pool_size and not broken and not stopped():
                s = pending[0]
                try:
                    running[pool.submit(task, s, out_of(s), run_options, force=force)] = s
                except BrokenProcessPool:
                    broken = True
                    break
                pending.pop(0)
            if not running:
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                s = running.pop(fut)
                try:
                    done(fut.result())
                except OutputWriteError:
                    raise
                except BrokenProcessPool as exc:
                    broken = True
                    retry.append((s, f"worker process died ({_describe(exc)})"))
                except Exception as exc:  # noqa: BLE001 - retried, then reported
                    retry.append((s, _describe(exc)))
                    if fail_fast:
                        pending = []
            if stopped():
                pending = []
    return pending


def _run_local(sessions: Sequence[CohortSession], out_of: Callable[[CohortSession], str | None],
               jobs: int, run_options: Any, force: bool, fail_fast: bool,
               on_done: Callable[[SessionOutcome], None],
               task: Callable[..., SessionOutcome] = evaluate_session) -> list[SessionOutcome]:
    """Every session in a pool of ``jobs`` processes (``jobs`` = 1: in this process). A task
    that raises, or whose process dies, is retried once, alone in a fresh one-process pool
    (so that a second failure is its own); failing again, it is reported. With ``fail_fast``
    the first failure is reported at once and nothing new starts."""
    from kinect_eval.pipeline.run import worker_init

    outcomes: dict[str, SessionOutcome] = {}
    retry: list[tuple[CohortSession, str]] = []
    stop = False

    def done(o: SessionOutcome) -> None:
        nonlocal stop
        outcomes[o.subject] = o
        on_done(o)
        if fail_fast and not o.ok:
            stop = True

    if jobs == 1:
        for s in sessions:
            if stop:
                break
            try:
                done(task(s, out_of(s), run_options, force=force))
            except OutputWriteError:
                raise
            except Exception as exc:  # noqa: BLE001 - retried, then reported
                retry.append((s, _describe(exc)))
                if fail_fast:
                    break
    else:
        def is_stopped() -> bool:
            return stop

        pending = list(sessions)
        while pending and not stop:
            # a dead process breaks the whole pool: the sessions that were running are retried
            # alone below; those not started yet go on here in a fresh pool, uncharged
            pending = _local_pass(pending, pool_size=jobs, task=task, out_of=out_of,
                                  run_options=run_options, force=force, done=done,
                                  retry=retry, stopped=is_stopped, fail_fast=fail_fast)
            if fail_fast and any(e for _, e in retry):
                stop = True
    for s, first_error in retry:
        if fail_fast:  # a failure stops the cohort: reported, not retried
            done(_failed(s, first_error, 1))
            continue
        attempts = 2 if first_error else 1
        try:
            with ProcessPoolExecutor(max_workers=1, initializer=worker_init) as pool:
                o = pool.submit(task, s, out_of(s), run_options, force=True).result()
            o.attempts = attempts
            done(o)
        except OutputWriteError:
            raise
        except Exception as exc:  # noqa: BLE001 - a second failure: reported
            why = _describe(exc)
            if isinstance(exc, BrokenProcessPool):
                why = f"worker process died ({why})"
            msg = (f"failed twice: first {first_error}; then {why}" if first_error else why)
            done(_failed(s, msg, attempts))
    return [outcomes[s.subject] if s.subject in outcomes
            else _failed(s, "not run (--fail-fast stopped the cohort)", 0)
            for s in sessions]


def _dask_client(scheduler: str | None) -> Any:
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - depends on the install
        raise KinectEvalError("--executor dask needs the optional dependencies dask and "
                              "distributed: pip install 'kinect-eval[dask]'") from None
    if not scheduler:
        raise KinectEvalError("--executor dask needs --scheduler tcp://HOST:8786 (the address "
                              "of a running dask scheduler)")
    try:
        return Client(scheduler, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise KinectEvalError(f"--scheduler {scheduler}: cannot connect: {exc}") from None


def _run_dask(client: Any, sessions: Sequence[CohortSession],
              out_of: Callable[[CohortSession], str | None], run_options: Any, force: bool,
              fail_fast: bool, on_done: Callable[[SessionOutcome], None],
              task: Callable[..., SessionOutcome] = evaluate_session) -> list[SessionOutcome]:
    """One dask task per session (``retries=1``: a task that raises is run once more; a task
    whose worker dies is rescheduled by the scheduler up to its
    ``distributed.scheduler.allowed-failures``). Results come back as tables."""
    from distributed import as_completed

    futures = {}
    run_id = uuid.uuid4().hex[:8]  # two cohorts on one scheduler never share a task key
    for s in sessions:
        fut = client.submit(task, s, out_of(s), run_options, force=force,
                            retries=1, pure=False, key=f"kinect-eval-{run_id}-{s.subject}")
        futures[fut] = s
    outcomes: dict[str, SessionOutcome] = {}
    for fut in as_completed(list(futures)):
        s = futures[fut]
        try:
            o = fut.result()
        except Exception as exc:  # noqa: BLE001 - failed on every allowed attempt: reported
            o = _failed(s, f"failed twice: {_describe(exc)}", 2)
        outcomes[s.subject] = o
        on_done(o)
        if fail_fast and not o.ok:
            client.cancel([f for f in futures if not f.done()])
            break
    return [outcomes[s.subject] if s.subject in outcomes
            else _failed(s, "not run (--fail-fast stopped the cohort)", 0)
            for s in sessions]


# --------------------------------------------------------------------------- aggregation






















# --------------------------------------------------------------------------- run


def _load(cohort: Cohort | str | Path) -> Cohort:
    if isinstance(cohort, Cohort):
        return cohort
    from kinect_eval.session.cohort_file import load_cohort

    return load_cohort(cohort)


def session_key(s: CohortSession, run_options: Any) -> dict[str, Any] | None:
    """What a session's results depend on, as its resume record keeps it: the sha256 of each
    of its input files (manifest, protocol, C3D, recordings: the ``inputs`` of its
    ``run.json``), the protocol's path, the run options and the package version. ``None``
    when the session cannot be read (it is then run, and fails with its own message)."""
    from kinect_eval.report.provenance import input_files, jsonable, sha256_file
    from kinect_eval.session.manifest_file import load_session

    try:
        session = load_session(s.path)
        inputs = {str(p): sha256_file(Path(p)) for p in input_files(session)}
    except (KinectEvalError, OSError):
        return None
    return {"kinect_eval_version": __version__, "session": str(Path(s.path).resolve()),
            "protocol": str(session.protocol_path), "inputs": inputs,
            "run_options": jsonable(dataclasses.asdict(run_options))}


def _record_path(sessions: Path, subject: str) -> Path:
    return sessions / f".{subject}.resume.json"


def _table_json(df: Any) -> dict[str, Any]:
    """A table as JSON that reads back identical (Python's float repr round-trips)."""
    return {"columns": [str(c) for c in df.columns], "dtypes": [str(t) for t in df.dtypes],
            "data": [df[c].tolist() for c in df.columns]}


def _table_from(d: dict[str, Any]) -> Any:
    import pandas as pd

    return pd.DataFrame({c: pd.Series(v, dtype=t)
                         for c, t, v in zip(d["columns"], d["dtypes"], d["data"], strict=True)})


def _write_record(sessions: Path, o: SessionOutcome, key: dict[str, Any]) -> None:
    """The resume record of a completed session (after its folder is in place)."""
    from kinect_eval.io.atomic import write_text

    rec = {"key": key, "summary": _table_json(o.summary),
           "outcome": {"elapsed_s": o.elapsed_s, "worker": o.worker, "attempts": o.attempts,
                       "inputs": o.inputs, "session_timings_s": o.session_timings_s}}
    write_text(_record_path(sessions, o.subject), json.dumps(rec, sort_keys=True) + "\n")


def _reusable(sessions: Path, s: CohortSession, key: dict[str, Any] | None
              ) -> SessionOutcome | None:
    """The recorded outcome of ``s`` when its folder is complete and its key is ``key``."""
    rec_path = _record_path(sessions, s.subject)
    if key is None or not (sessions / s.subject / "run.json").is_file():
        return None
    try:
        rec = json.loads(rec_path.read_text(encoding="utf-8"))
        if rec.get("key") != key:
            return None
        o = rec["outcome"]
        return SessionOutcome(subject=s.subject, ok=True, summary=_table_from(rec["summary"]),
                              elapsed_s=float(o["elapsed_s"]), worker=str(o["worker"]),
                              attempts=int(o["attempts"]), inputs=dict(o["inputs"]),
                              session_timings_s=dict(o["session_timings_s"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _tidy_sessions(sessions: Path, subjects: Sequence[str]) -> None:
    """In a stopped run's ``sessions/``: what its killed processes left (staging folders,
    temporary files, locks) removed, and what is not one of ``subjects`` (a session dropped
    from the cohort since)."""
    from kinect_eval.io.atomic import output_lock

    known = set(subjects)
    for sid in subjects:
        with output_lock(sessions / sid):  # removes that session's leftovers
            pass
    records = {_record_path(sessions, sid).name for sid in subjects}
    for p in sessions.iterdir():
        if p.name in known or p.name in records:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def _link_tree(src: Path, dst: Path) -> None:
    """``src`` copied to ``dst`` as hard links (outputs are never changed in place)."""
    def link(a: str, b: str) -> None:
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    shutil.copytree(src, dst, copy_function=link, symlinks=True)


def _start_stage(out: Path, co: Cohort, keys: dict[str, dict[str, Any] | None],
                 resume: bool) -> tuple[Path, dict[str, SessionOutcome]]:
    """The staging folder (a stopped run's with ``resume``, else a new one) and the
    sessions it can reuse. Resuming a complete ``--out`` (no stopped run): its sessions
    are linked into a new staging folder."""
    from kinect_eval.io.atomic import resumable_stage

    stage = resumable_stage(out)
    sessions = stage / "sessions"
    if not resume and stage.exists():
        shutil.rmtree(stage)
    if resume and not stage.exists() and (out / "cohort.json").is_file():
        sessions.mkdir(parents=True)
        for s in co.sessions:
            for src in (out / "sessions" / s.subject, _record_path(out / "sessions", s.subject)):
                if src.is_dir():
                    _link_tree(src, sessions / src.name)
                elif src.is_file():
                    os.link(src, sessions / src.name)
    sessions.mkdir(parents=True, exist_ok=True)
    for p in stage.iterdir():  # a stopped run's cohort files: written again at the end
        if p.name != "sessions":
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    _tidy_sessions(sessions, [s.subject for s in co.sessions])
    reused: dict[str, SessionOutcome] = {}
    for s in co.sessions:
        o = _reusable(sessions, s, keys.get(s.subject)) if resume else None
        if o is not None:
            reused[s.subject] = o
            continue
        _record_path(sessions, s.subject).unlink(missing_ok=True)
        if (sessions / s.subject).exists():
            shutil.rmtree(sessions / s.subject)
    return stage, reused


def _prepare_out(out_dir: str | Path, co: Cohort, force: bool, resume: bool) -> Path:
    from kinect_eval.io.atomic import prepare_output_dir, resolve_output_dir

    target = resolve_output_dir(out_dir)
    own = resume and (target / "cohort.json").is_file()  # a cohort's output: resumed
    return prepare_output_dir(out_dir, force=force, replaceable=own,
                              inputs=[s.path for s in co.sessions])


def _fused_placements_of(cohort: Cohort, run_options: Any) -> dict[str, list[float]]:
    """Per sensor model, the placements the fusion fuses (the run option, else the first
    readable session's protocol ``[fusion].placements_deg``)."""
    from kinect_eval.session.manifest_file import load_session
    from kinect_eval.session.protocol_file import load_protocol

    for s in cohort.sessions:
        with contextlib.suppress(KinectEvalError, OSError):
            session = load_session(s.path)
            given = None if run_options is None else run_options.placements_deg
            places = (given if given is not None
                      else load_protocol(session.protocol_path).fusion.placements_deg)
            return {m: [float(p) for p in places] for m in {x.model for x in session.sensors}}
    return {}


def run_cohort(cohort: Cohort | str | Path, out_dir: str | Path | None = None,
               options: CohortOptions | None = None, *, force: bool = False,
               resume: bool = False, client: Any = None,
               progress: Callable[[SessionOutcome, int, int], None] | None = None,
               on_reuse: Callable[[list[str]], None] | None = None,
               _task: Callable[..., SessionOutcome] | None = None) -> CohortResult:
    """Run every session of ``cohort`` and aggregate; write everything to ``out_dir`` when
    given (each session into ``sessions/<subject>``, then the cohort's tables, figures,
    ``cohort_report.pdf`` and ``cohort.json``), staged in ``.NAME.partial`` beside it and
    renamed onto it at the end: written whole or not at all.

    ``resume``: continue a stopped run of the same ``out_dir`` (or a complete one), reusing
    each session whose key (:func:`session_key`) is unchanged; ``on_reuse(subjects)`` is
    called with them before the others start. ``client``: a ``distributed.Client`` to use
    with ``executor="dask"`` (else one is connected to ``options.scheduler``).
    ``progress(outcome, done, total)`` after each session. ``_task`` replaces
    :func:`evaluate_session` (tests: a task that crashes its worker). Failed sessions are in
    ``result.failed``; the run itself raises only for bad requests (a bad ``cohort.toml``, an
    output folder that cannot be written or that another process is writing) and for a
    want of room (:class:`OutputWriteError`: the staging folder is removed).
    """
    from kinect_eval.pipeline.run import RunOptions

    opts = options or CohortOptions()
    if opts.executor not in EXECUTORS:
        raise KinectEvalError(f"--executor must be one of {', '.join(EXECUTORS)}, not "
                              f"{opts.executor!r}")
    if opts.jobs < 1:
        raise KinectEvalError(f"--jobs must be at least 1, not {opts.jobs}")
    co = _load(cohort)
    run_options = dataclasses.replace(opts.run or RunOptions(), jobs=1)
    with contextlib.ExitStack() as stack:
        cl = client
        if opts.executor == "dask" and cl is None:  # connect before any output is made
            cl = _dask_client(opts.scheduler)
            stack.callback(cl.close)
        if out_dir is None:
            return _run_cohort(co, None, opts, run_options, {}, {}, cl, progress, _task)
        return _run_into(out_dir, co, opts, run_options, force, resume, cl, progress,
                         on_reuse, _task)


def _run_into(out_dir: str | Path, co: Cohort, opts: CohortOptions, run_options: Any,
              force: bool, resume: bool, client: Any,
              progress: Callable[[SessionOutcome, int, int], None] | None,
              on_reuse: Callable[[list[str]], None] | None,
              _task: Callable[..., SessionOutcome] | None) -> CohortResult:
    """:func:`run_cohort` with an output folder: staged, resumable, locked."""
    from kinect_eval.io.atomic import commit_stage, is_room_error, output_lock

    out = _prepare_out(out_dir, co, force, resume)
    with output_lock(out):
        keys = {s.subject: session_key(s, run_options) for s in co.sessions}
        stage, reused = _start_stage(out, co, keys, resume)
        if on_reuse is not None:
            on_reuse(list(reused))
        try:
            result = _run_cohort(co, stage, opts, run_options, keys, reused, client,
                                 progress, _task)
            commit_stage(stage, out)
        except Interrupted as exc:
            exc.hint = "the sessions completed so far are kept: give --resume to continue"
            raise
        except OutputWriteError as exc:
            shutil.rmtree(stage, ignore_errors=True)
            raise OutputWriteError(out, exc.reason) from None
        except OSError as exc:
            if not is_room_error(exc):
                raise
            shutil.rmtree(stage, ignore_errors=True)
            raise OutputWriteError(out, exc.strerror or "no room") from None
    result.out_dir = out
    return result


def _run_cohort(co: Cohort, stage: Path | None, opts: CohortOptions,
                run_options: Any, keys: dict[str, dict[str, Any] | None],
                reused: dict[str, SessionOutcome], cl: Any,
                progress: Callable[[SessionOutcome, int, int], None] | None,
                _task: Callable[..., SessionOutcome] | None) -> CohortResult:
    """The sessions not in ``reused`` run, the statistics, the outputs into ``stage``."""
    sessions = stage / "sessions" if stage is not None else None

    def out_of(s: CohortSession) -> str | None:
        return str(sessions / s.subject) if sessions is not None else None

    n_done = len(reused)

    def on_done(o: SessionOutcome) -> None:
        nonlocal n_done
        n_done += 1
        key = keys.get(o.subject)
        if sessions is not None and o.ok and key is not None and o.inputs == key["inputs"]:
            _write_record(sessions, o, key)
        if progress is not None:
            progress(o, n_done, len(co.sessions))

    todo = [s for s in co.sessions if s.subject not in reused]
    task = _task or evaluate_session
    t0 = time.perf_counter()
    if opts.executor == "local":
        ran = _run_local(todo, out_of, opts.jobs, run_options, False, opts.fail_fast,
                         on_done, task) if todo else []
        executor = {"executor": "local", "jobs": opts.jobs}
    else:
        ran = _run_dask(cl, todo, out_of, run_options, False, opts.fail_fast, on_done,
                        task) if todo else []
        info = cl.scheduler_info()
        executor = {"executor": "dask", "scheduler": str(cl.scheduler.address),
                    "workers": len(info.get("workers", {}))}
    by = {**reused, **{o.subject: o for o in ran}}
    outcomes = [by[s.subject] for s in co.sessions]
    t_sessions = time.perf_counter() - t0
    t1 = time.perf_counter()
    tables = aggregate(co, outcomes, _fused_placements_of(co, opts.run) or None)
    t_aggregate = time.perf_counter() - t1
    summary = _summary(co, outcomes, executor, run_options,
                       {"sessions": t_sessions, "aggregate": t_aggregate})
    summary["reused"] = [s.subject for s in co.sessions if s.subject in reused]
    summary["recomputed"] = [s.subject for s in todo]
    result = CohortResult(cohort=co, outcomes=outcomes, tables=tables, summary=summary)
    if stage is not None:
        from kinect_eval.io.atomic import write_text

        t2 = time.perf_counter()
        write_outputs(result, stage)
        result.summary["timings_s"]["outputs"] = time.perf_counter() - t2
        result.summary["timings_s"]["total"] = time.perf_counter() - t0
        write_text(stage / "cohort.json", write_json(result.summary))
    return result


def _summary(co: Cohort, outcomes: Sequence[SessionOutcome], executor: dict[str, Any],
             run_options: Any, timings: dict[str, float]) -> dict[str, Any]:
    from kinect_eval.report.provenance import jsonable as _jsonable
    from kinect_eval.report.provenance import sha256_file as _sha256
    from kinect_eval.report.provenance import versions as _versions

    per = {}
    for o in outcomes:
        s = next(x for x in co.sessions if x.subject == o.subject)
        per[o.subject] = {"session": str(s.path), "ok": o.ok, "error": o.error,
                          "attempts": o.attempts, "elapsed_s": o.elapsed_s,
                          "worker": o.worker, "covariates": s.covariates,
                          "inputs": o.inputs, "run_timings_s": o.session_timings_s}
    failed = [{"subject": o.subject, "error": o.error, "attempts": o.attempts}
              for o in outcomes if not o.ok]
    elapsed = [o.elapsed_s for o in outcomes if o.ok]
    versions = _versions()
    with contextlib.suppress(ImportError):
        from importlib import metadata

        for dist in ("dask", "distributed"):
            with contextlib.suppress(metadata.PackageNotFoundError):
                versions[dist] = metadata.version(dist)
    return _jsonable({
        "kinect_eval_version": __version__,
        "cohort": {"name": co.name, "file": str(co.path),
                   "sha256": _sha256(co.path) if co.path.is_file() else "",
                   "seed": co.seed, "bootstrap_resamples": co.n_bootstrap,
                   "confidence": co.confidence},
        "n_sessions": len(outcomes), "n_ok": sum(o.ok for o in outcomes),
        "failed": failed,
        "executor": executor,
        "run_options": dataclasses.asdict(run_options),
        "versions": versions,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "timings_s": {**timings,
                      "per_session_mean": float(np.mean(elapsed)) if elapsed else None,
                      "per_session_max": float(np.max(elapsed)) if elapsed else None},
        "sessions": per,
    })








