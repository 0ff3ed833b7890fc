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
from kinect_eval.errors import KinectEvalError, OutputError
from kinect_eval.evaluation.cohort import (
    CohortResult,
    SessionOutcome,
    aggregate,
    subject_summary,
)
from kinect_eval.report.cohort_outputs import write_json, write_outputs
from kinect_eval.session.cohort import Cohort, CohortSession

__all__ = ["EXECUTORS", "CohortOptions", "evaluate_session", "run_cohort"]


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
    executor retries the task."""
    from kinect_eval.pipeline.run import RunOptions, run_session

    t0 = time.perf_counter()
    opts = dataclasses.replace(run_options or RunOptions(), jobs=1)
    try:
        result = run_session(session.path, out_dir, opts, force=force)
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


def _check_out(out: Path, cohort: Cohort, force: bool) -> None:
    from kinect_eval.io.atomic import check_output_location

    res = out.resolve()
    for s in cohort.sessions:
        sp = s.path.resolve()
        if res == sp or sp in res.parents or res in sp.parents:
            raise OutputError(f"{out}: the output folder must not contain or be inside the "
                              f"session folder {s.path} (inputs are never touched)")
    if out.exists():
        if not out.is_dir():
            raise OutputError(f"{out}: exists and is not a folder")
        if any(out.iterdir()) and not force:
            raise OutputError(f"{out}: folder exists and is not empty (use --force to replace "
                              "its contents)")
    check_output_location(out)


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
               client: Any = None,
               progress: Callable[[SessionOutcome, int, int], None] | None = None,
               _task: Callable[..., SessionOutcome] | None = None) -> CohortResult:
    """Run every session of ``cohort`` and aggregate; write everything to ``out_dir`` when
    given (each session into ``out_dir/sessions/<subject>``, then the cohort's tables, figures,
    ``cohort_report.pdf`` and ``cohort.json``, each file atomically).

    ``client``: a ``distributed.Client`` to use with ``executor="dask"`` (else one is
    connected to ``options.scheduler``). ``progress(outcome, done, total)`` after each session.
    ``_task`` replaces :func:`evaluate_session` (tests: a task that crashes its worker).
    Failed sessions are in ``result.failed``; the run itself raises only for bad requests
    (a bad ``cohort.toml``, an output folder that cannot be written).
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
    cl = client
    if opts.executor == "dask" and cl is None:  # connect before any output is made
        cl = _dask_client(opts.scheduler)
    with contextlib.ExitStack() as stack:
        if cl is not None and client is None:
            stack.callback(cl.close)
        out = Path(out_dir) if out_dir is not None else None
        if out is not None:
            from kinect_eval.io.atomic import resolve_output_dir

            out = resolve_output_dir(out)
            _check_out(out, co, force)
            if force and out.exists():
                for child in out.iterdir():
                    if child.is_dir() and not child.is_symlink():
                        shutil.rmtree(child)
                    else:
                        child.unlink()
            (out / "sessions").mkdir(parents=True, exist_ok=True)

        def out_of(s: CohortSession) -> str | None:
            return str(out / "sessions" / s.subject) if out is not None else None

        n_done = 0

        def on_done(o: SessionOutcome) -> None:
            nonlocal n_done
            n_done += 1
            if progress is not None:
                progress(o, n_done, len(co.sessions))

        task = _task or evaluate_session
        t0 = time.perf_counter()
        if opts.executor == "local":
            outcomes = _run_local(co.sessions, out_of, opts.jobs, run_options, force,
                                  opts.fail_fast, on_done, task)
            executor = {"executor": "local", "jobs": opts.jobs}
        else:
            outcomes = _run_dask(cl, co.sessions, out_of, run_options, force, opts.fail_fast,
                                 on_done, task)
            info = cl.scheduler_info()
            executor = {"executor": "dask", "scheduler": str(cl.scheduler.address),
                        "workers": len(info.get("workers", {}))}
        t_sessions = time.perf_counter() - t0
        t1 = time.perf_counter()
        tables = aggregate(co, outcomes, _fused_placements_of(co, opts.run) or None)
        t_aggregate = time.perf_counter() - t1
        summary = _summary(co, outcomes, executor, run_options,
                           {"sessions": t_sessions, "aggregate": t_aggregate})
        result = CohortResult(cohort=co, outcomes=outcomes, tables=tables, summary=summary)
        if out is not None:
            t2 = time.perf_counter()
            write_outputs(result, out)
            result.summary["timings_s"]["outputs"] = time.perf_counter() - t2
            result.summary["timings_s"]["total"] = time.perf_counter() - t0
            from kinect_eval.io.atomic import write_text

            write_text(out / "cohort.json", write_json(result.summary))
            result.out_dir = out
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








