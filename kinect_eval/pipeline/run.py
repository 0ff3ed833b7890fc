"""The Python API behind ``kinect-eval run``: everything the CLI does, a notebook can do.

>>> from kinect_eval.pipeline.run import RunOptions, run_session       # doctest: +SKIP
>>> result = run_session("my_session", "results", RunOptions(frame="body", jobs=2))
>>> result.table2.head()                                            # doctest: +SKIP

Stages, per trial (trials run in parallel processes with ``jobs > 1``; each trial's work is
deterministic, so the tables are identical to ``jobs = 1``):

1. reference joint centres from the C3D markers (:mod:`kinect_eval.reference.centres`);
2. the camera-to-mocap time offset of each camera: from the manifest, else estimated by
   cross-correlation (:mod:`kinect_eval.alignment.timealign`);
3. every raw camera evaluated against the reference resampled onto its time stamps;
4. per sensor model, the fused cameras (protocol ``[fusion].placements_deg``, the paper's side
   cameras −80° and +80° by default) calibrated onto the first of them by weighted Procrustes
   (:mod:`kinect_eval.alignment.calibration`), then fused by each variant
   (:mod:`kinect_eval.fusion.engine`)
   and evaluated the same way.

Evaluation frame ``body`` (default, the paper's): each skeleton in its own body frame; ``world``:
each camera registered to the mocap frame by Procrustes, out of sample (with two trials or
more, a first pass registers every camera on each trial, and each trial is scored with the mean
of the other trials' registrations; both frames' errors are kept, ``joint_err_by_frame``).
The tables are then aggregated over all frames of all trials
(:mod:`kinect_eval.evaluation.evaluate`).

This module orchestrates: it validates the session, spreads the trials' stages
(:mod:`kinect_eval.pipeline.trial`) over processes, builds the tables
(:func:`kinect_eval.evaluation.evaluate.build_tables`) and has
:mod:`kinect_eval.report.run_outputs` write
them into a staged folder; what ``run.json`` records is assembled by
:mod:`kinect_eval.report.provenance`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_info, threadpool_limits

from kinect_eval.alignment.clocks import (
    ON_UNTRUSTED,
)
from kinect_eval.errors import (
    KinectEvalError,
    ResourceError,
    ValidationFailed,
)
from kinect_eval.evaluation.consistency import consistency_summary
from kinect_eval.evaluation.evaluate import (
    build_tables,
    improvements_table,
    joint_table,
)
from kinect_eval.fusion.engine import FusionConfig, parse_variant
from kinect_eval.io.atomic import prepare_output_dir, staged_folder
from kinect_eval.io.detect import loaded_once
from kinect_eval.io.machine import available_memory_mb, return_freed_memory, trim_freed_memory
from kinect_eval.joints import SENSOR_MODELS
from kinect_eval.pipeline.trial import (
    FirstPass,
    RunContext,
    TrialPrep,
    assemble_trial,
    chosen_sensors,
    fuse_group,
    fused_placements,
    fusion_jobs,
    in_run_order,
    out_of_sample_registrations,
    pooled_calibrations,
    prepare_trial,
    register_trial,
    run_offset_estimates,
    run_variants,
    score_fused_world,
    session_noises,
)
from kinect_eval.report.provenance import (
    clock_summary,
    jsonable,
    run_summary,
)
from kinect_eval.report.run_outputs import write_run_outputs
from kinect_eval.results import (
    CALIBRATIONS,
    CameraEval,
    FusedEval,
    Progress,
    RunOptions,
    RunResult,
    TrialResult,
)
from kinect_eval.session.manifest import Session
from kinect_eval.session.manifest_file import load_session
from kinect_eval.session.protocol import Protocol
from kinect_eval.session.validate import ValidationReport, validate_session

__all__ = [
    "BLAS_ENV_VARS", "MEMORY_BASE_MB", "MEMORY_MB_PER_RECORDED_S", "CameraEval", "FusedEval",
    "Progress", "RunOptions", "RunResult", "TrialResult", "blas_threads", "check_session",
    "default_jobs", "estimate_memory_mb", "run_session", "worker_init",
]

# --------------------------------------------------------------------------- loading


def _load_session(session_dir: str | Path) -> Session:

    return load_session(session_dir)


def check_session(session_dir: str | Path, *, with_report: bool = False) -> Any:
    """Load and validate a session; raise :class:`ValidationFailed` listing every problem.

    Returns the session, or ``(session, validation report)`` with ``with_report``."""

    session = _load_session(session_dir)
    report = validate_session(session)
    if report.problems:
        raise ValidationFailed(list(report.problems))
    return (session, report) if with_report else session


def _on_untrusted(protocol: Protocol, opts: RunOptions) -> str:
    """What the run does with an untrustworthy clock offset: the option, else the protocol's
    ``[alignment].on_untrusted`` (:mod:`kinect_eval.alignment.clocks`)."""
    if opts.on_untrusted is None:
        return protocol.on_untrusted
    if opts.on_untrusted not in ON_UNTRUSTED:
        raise KinectEvalError(f"on_untrusted must be one of {', '.join(ON_UNTRUSTED)}, not "
                              f"{opts.on_untrusted!r}")
    return str(opts.on_untrusted)


# --------------------------------------------------------------------------- one trial


# --------------------------------------------------------------------------- processes

#: environment variables that cap the BLAS / OpenMP thread pools of spawned workers
BLAS_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

_WORKER_LIMITS: Any = None


def default_jobs() -> int:
    """The cores this process may run on (``os.sched_getaffinity``), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def worker_init() -> None:
    """Worker processes: one BLAS thread (the filter's matrices gain nothing from more, and
    threads of several processes fight for the cores)."""
    global _WORKER_LIMITS

    for var in BLAS_ENV_VARS:
        os.environ[var] = "1"
    _WORKER_LIMITS = threadpool_limits(limits=1)
    return_freed_memory()


def blas_threads() -> dict[str, Any]:
    """This process's BLAS / OpenMP thread pools (threadpoolctl) and their environment."""

    return {"threads": [int(p["num_threads"]) for p in threadpool_info()],
            "env": {v: os.environ.get(v) for v in BLAS_ENV_VARS}}


@contextlib.contextmanager
def _one_blas_thread_env() -> Iterator[None]:
    """``*_NUM_THREADS=1`` in the environment while worker processes are started."""
    saved = {v: os.environ.get(v) for v in BLAS_ENV_VARS}
    try:
        for v in BLAS_ENV_VARS:
            os.environ[v] = "1"
        yield
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old


class _Tracker:
    """Counts fused frames and finished trials for the progress callback."""

    def __init__(self, progress: Progress | None, n_trials: int, frames_total: int) -> None:
        self.progress = progress
        self.n_trials = n_trials
        self.frames_total = frames_total
        self.frames_done = 0
        self.trials_done = 0
        if progress:
            progress("fusion", 0, frames_total, "")

    def fused(self, n_frames: int) -> None:
        self.frames_done += n_frames
        if self.progress:
            self.progress("fusion", min(self.frames_done, self.frames_total),
                          self.frames_total, "")

    def trial(self, t: TrialResult) -> None:
        self.trials_done += 1
        if self.progress:
            self.progress("trial", self.trials_done, self.n_trials,
                          f"{t.trial_id} {sum(t.timings_s.values()):.1f} s")


def _after_first_pass(ctx: RunContext, first: list[FirstPass]) -> RunContext:
    """The context of the second pass: out-of-sample world registrations and the cameras'
    calibrations pooled over the trials."""
    own = {fp.trial_id: fp.own_registration for fp in first}
    return dataclasses.replace(ctx, world_registration=out_of_sample_registrations(own),
                               camera_calibration=pooled_calibrations(first),
                               first_pass={fp.trial_id: dataclasses.replace(fp, pairs={})
                                           for fp in first})


def _evaluate_all(ctx: RunContext, n: int, jobs: int, tracker: _Tracker
                  ) -> tuple[list[TrialResult], RunContext]:
    """Every trial: in this process with ``jobs == 1``, else spread over ``jobs`` worker
    processes at the grain of one fusion variant of one sensor model of one trial (so two
    cores stay busy even with fewer trials than cores). Results are assembled in session
    order, so the tables do not depend on ``jobs``.

    With two trials or more, a first pass registers every camera to the mocap on each trial
    (:func:`register_trial`); each trial is then scored in the world frame (and its fused
    skeleton written) with the other trials' registrations pooled
    (:func:`out_of_sample_registrations`). Returns the trials and the context they were
    evaluated with (its ``world_registration``)."""

    if jobs == 1:
        out = []
        with threadpool_limits(limits=1):
            if n > 1:
                ctx = _after_first_pass(ctx, [register_trial(ctx, i) for i in range(n)])
            prepared = [prepare_trial(ctx, i) for i in range(n)]
            ctx = dataclasses.replace(ctx, session_noise=session_noises(ctx, prepared))
            for prep in prepared:
                fused = []
                for fi, vs in fusion_jobs(ctx, prep):
                    fused += fuse_group(ctx, prep.trial_id, prep.reference, fi, vs)
                    trim_freed_memory()
                    tracker.fused(fi.n_frames * len(vs))
                fused = in_run_order(ctx, prep, fused)
                del prep.fusion[:]
                tr = assemble_trial(prep, fused)
                out.append(tr)
                tracker.trial(tr)
            del prepared
        return _scored(ctx, out), ctx

    preps: dict[int, TrialPrep] = {}
    fused_of: dict[int, list[list[tuple[FusedEval, dict[str, float]]] | None]] = {}
    results: dict[int, TrialResult] = {}
    with _one_blas_thread_env(), ProcessPoolExecutor(max_workers=jobs,
                                                     initializer=worker_init) as pool:
        if n > 1:
            ctx = _after_first_pass(ctx, list(pool.map(register_trial, [ctx] * n, range(n))))
        # every trial prepared first: the cameras' noise is estimated from all of them
        pending: dict[Future[Any], tuple[str, int, int]] = {
            pool.submit(prepare_trial, ctx, i): ("prep", i, -1) for i in range(n)}
        _drain(pool, pending, lambda kind, i, k, fut: preps.__setitem__(i, fut.result()))
        ctx = dataclasses.replace(ctx, session_noise=session_noises(
            ctx, [preps[i] for i in range(n)]))
        for i in range(n):
            jobs_i = fusion_jobs(ctx, preps[i])
            fused_of[i] = [None] * len(jobs_i)
            for kk, (fi, vs) in enumerate(jobs_i):
                pending[pool.submit(fuse_group, ctx, preps[i].trial_id, preps[i].reference,
                                    fi, vs)] = ("fuse", i, kk)

        def fused_done(kind: str, i: int, k: int, fut: Future[Any]) -> None:
            fused_of[i][k] = fut.result()
            fi, vs = fusion_jobs(ctx, preps[i])[k]
            tracker.fused(fi.n_frames * len(vs))
            if all(x is not None for x in fused_of[i]):
                prep = preps.pop(i)
                done_i = [fe_t for x in fused_of.pop(i) if x is not None for fe_t in x]
                tr = assemble_trial(prep, in_run_order(ctx, prep, done_i))
                results[i] = tr
                tracker.trial(tr)

        _drain(pool, pending, fused_done)
    return _scored(ctx, [results[i] for i in range(n)]), ctx


def _drain(pool: ProcessPoolExecutor, pending: dict[Future[Any], tuple[str, int, int]],
           on_done: Callable[[str, int, int, Future[Any]], None]) -> None:
    """Wait for every pending future, handing each to ``on_done`` as it completes; at the
    first error drop the queued work and raise it."""
    while pending:
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        failed = [f for f in done if f.exception() is not None]
        if failed:
            pool.shutdown(wait=True, cancel_futures=True)
            raise failed[0].exception()  # type: ignore[misc]
        for fut in done:
            kind, i, k = pending.pop(fut)
            on_done(kind, i, k, fut)


def _scored(ctx: RunContext, trials: list[TrialResult]) -> list[TrialResult]:
    """With several trials, the fused skeletons' world frame (it needs every trial's own
    registration of them: :func:`score_fused_world`); a one-trial run scored it already."""
    if ctx.world_registration is not None:
        score_fused_world(ctx, trials)
    return trials


# --------------------------------------------------------------------------- tables


# --------------------------------------------------------------------------- run


def run_session(
    session_dir: str | Path,
    out_dir: str | Path | None = None,
    options: RunOptions | None = None,
    *,
    force: bool = False,
    progress: Progress | None = None,
    memory_limit_mb: float | None = None,
    force_memory: bool = False,
) -> RunResult:
    """Validate, evaluate and fuse a session; write the results to ``out_dir`` when given.

    Any bad input stops the run with the validate command's messages before long work starts.
    So does a session whose estimated peak memory (:func:`estimate_memory_mb`) exceeds the
    memory this machine can give (``memory_limit_mb``; default
    :func:`kinect_eval.io.machine.available_memory_mb`), unless ``force_memory``.
    Outputs are staged in a temporary folder and moved into ``out_dir`` only when complete.
    Every stage is timed (``run.json`` ``timings_s``). All work runs with one BLAS thread.
    Each input file is read once (:func:`kinect_eval.io.detect.loaded_once`), unless the
    session's recordings are too large to be held.
    """
    with loaded_once():
        return _run_session(session_dir, out_dir, options, force=force, progress=progress,
                            memory_limit_mb=memory_limit_mb, force_memory=force_memory)


def _run_session(session_dir: str | Path, out_dir: str | Path | None,
                 options: RunOptions | None, *, force: bool, progress: Progress | None,
                 memory_limit_mb: float | None, force_memory: bool) -> RunResult:

    opts = options or RunOptions()
    return_freed_memory()  # long recordings: freed arrays leave the resident memory
    if opts.frame not in ("body", "world"):
        raise KinectEvalError(f"--frame must be 'body' or 'world', not {opts.frame!r}")
    jobs = default_jobs() if opts.jobs is None else int(opts.jobs)
    if jobs < 1:
        raise KinectEvalError(f"--jobs must be at least 1, not {opts.jobs}")
    session_dir = Path(session_dir)
    if out_dir is not None:
        # a link to an empty folder: fill its target; writable, before the long work
        out_dir = prepare_output_dir(out_dir, force=force, inputs=[session_dir])
    timings: dict[str, Any] = {}
    t_start = t0 = time.perf_counter()
    if opts.calibration not in CALIBRATIONS:
        raise KinectEvalError(f"calibration must be one of {', '.join(CALIBRATIONS)}, not "
                              f"{opts.calibration!r}")
    # the protocol is read and checked once, by validation (bad [fusion] keys fail here)
    session, report = check_session(session_dir, with_report=True)
    trim_freed_memory()  # validation parsed every file: its garbage leaves the resident memory
    protocol = report.protocol
    assert protocol is not None  # validation reports an unreadable protocol as a problem
    max_off = protocol.max_offset_s if opts.max_offset_s is None else float(opts.max_offset_s)
    on_untrusted = _on_untrusted(protocol, opts)
    config = protocol.fusion
    ctx = RunContext(session_dir=str(session_dir), options=opts, protocol=protocol,
                   max_offset_s=max_off, on_untrusted=on_untrusted,
                   run_estimates=run_offset_estimates(session, opts, max_off))
    variants = run_variants(ctx)

    for v in variants:
        parse_variant(v)
    n = len(session.trials)
    jobs = max(1, min(jobs, n * max(1, len(variants))))
    frames = _fusion_frames(session, report, fused_placements(ctx), len(variants))
    _check_memory(session, report, jobs, memory_limit_mb, force_memory)
    timings["validate"] = time.perf_counter() - t0

    def evaluate(ctx: RunContext) -> RunResult:
        t1 = time.perf_counter()
        trials, ctx = _evaluate_all(ctx, n, jobs, _Tracker(progress, n, frames))
        timings["evaluation"] = time.perf_counter() - t1
        t2 = time.perf_counter()
        result = _result(ctx, session, trials, config, max_off, jobs, variants)
        timings["tables"] = time.perf_counter() - t2
        return result

    if out_dir is None:
        return evaluate(ctx)
    out = Path(out_dir)
    with staged_folder(out) as stage:  # the folder appears whole, or not at all
        (stage / "fused").mkdir()
        result = evaluate(dataclasses.replace(ctx, fused_dir=str(stage / "fused")))
        write_run_outputs(result, session, stage, timings, t_start, progress)
    result.out_dir = out
    return result


def _result(ctx: RunContext, session: Session, trials: list[TrialResult], config: FusionConfig,
            max_off: float, jobs: int, variants: Sequence[str]) -> RunResult:
    """The run's tables, summary and parameters from its evaluated trials."""
    opts = ctx.options
    tables = build_tables(trials)
    summary = run_summary(session, trials, opts, variants)
    for entry, t in zip(summary["per_trial"], trials, strict=True):
        # a camera's limb error told apart from the body frame's lever (docs/reference.md)
        entry["trunk_direction_difference_deg"] = jsonable(
            {c.sensor_id: c.trunk_direction_deg for c in t.cameras})
    summary["clock_offsets"] = jsonable(clock_summary(trials, ctx.on_untrusted))
    summary["consistency"] = jsonable(consistency_summary(trials))
    parameters = {
        "options": {**asdict(opts), "jobs": jobs, "variants": list(variants),
                    "max_offset_s": max_off},
        "fusion": jsonable(asdict(config)),
        # the cameras' noise behind R, per fused group (``[fusion] noise = "session"``)
        "noise": jsonable({f"{m}: {', '.join(ids)}": est.as_dict()
                           for (m, ids), est in (ctx.session_noise or {}).items()}),
        "protocol": str(ctx.protocol.path),
        "world_registration": (
            "out of sample: each trial is scored in the world frame (and its fused "
            "skeleton written) with the mean of the other trials' camera-to-mocap "
            "registrations" if ctx.world_registration is not None else
            "in sample: the session has one trial, registered to the mocap on itself"),
        "marker_set": str(session.marker_set),
        "subject": session.subject,
    }
    # Table 2 in both frames whatever --frame says (the body frame magnifies a trunk
    # direction difference at the distal joints: docs/reference.md)
    by_frame = {f: tables["table2"] if f == opts.frame else joint_table(trials, f)
                for f in ("body", "world")}
    return RunResult(
        table2=tables["table2"], table3=tables["table3"],
        improvements=tables["improvements"], table2_by_trial=tables["table2_by_trial"],
        table3_by_trial=tables["table3_by_trial"], lengths=tables["lengths"],
        trials=trials, summary=summary, parameters=parameters,
        table4=tables["table4"], table4_by_trial=tables["table4_by_trial"],
        table2_by_frame=by_frame,
        improvements_world=(tables["improvements"] if opts.frame == "world"
                            else improvements_table(trials, by_frame["world"])),
    )


def _frames_of(report: ValidationReport) -> dict[tuple[str, str], int]:
    return {(r.trial, r.source): int(r.frames or 0) for r in report.rows}


def _fusion_frames(session: Session, report: ValidationReport, placements: Sequence[float],
                   n_variants: int) -> int:
    """Frames the filter will fuse: the anchor camera's frames per trial, sensor model and
    variant (the fused timeline is the anchor's)."""
    frames = _frames_of(report)
    total = 0
    for trial in session.trials:
        for sensor_model in SENSOR_MODELS:
            chosen = chosen_sensors(session.sensors, sensor_model, placements)
            if chosen:
                total += frames.get((trial.id, chosen[0].id), 0) * n_variants
    return total


#: memory model of a run (fitted by ``make bench-scaling``, see docs/run.md): a process
#: needs MEMORY_BASE_MB plus MEMORY_MB_PER_RECORDED_S per second of its longest trial
#: (with the numba kernels: 392 MB + 0.375 MB/s measured, 2026-12-22, the kernels loaded from
#: numba's cache; a first run compiles them, about 95 MB more)
MEMORY_BASE_MB = 500.0
MEMORY_MB_PER_RECORDED_S = 0.6  # measured 0.36-0.56 (make bench-scaling, 2026-12-22)


def estimate_memory_mb(longest_trial_s: float, jobs: int) -> float:
    """Estimated peak memory (MB, all processes) of a run whose longest trial lasts
    ``longest_trial_s`` seconds, with ``jobs`` worker processes beside the main one."""
    per_process = MEMORY_BASE_MB + MEMORY_MB_PER_RECORDED_S * max(0.0, longest_trial_s)
    return per_process * (1 + (jobs if jobs > 1 else 0))


def _longest_trial_s(report: ValidationReport) -> float:
    spans = [float(r.span_s) for r in report.rows if r.span_s is not None]
    return max(spans) if spans else 0.0


def _check_memory(session: Session, report: ValidationReport, jobs: int, limit_mb: float | None,
                  force_memory: bool) -> None:

    longest = _longest_trial_s(report)
    need = estimate_memory_mb(longest, jobs)
    have = available_memory_mb() if limit_mb is None else float(limit_mb)
    if have is not None and need > have and not force_memory:
        raise ResourceError(
            f"{session.manifest_path}: this session needs about {need:,.0f} MB of memory "
            f"(longest trial {longest:,.0f} s, {jobs} worker process(es); "
            f"{MEMORY_BASE_MB:.0f} MB + {MEMORY_MB_PER_RECORDED_S:g} MB per recorded second "
            f"each) but only {have:,.0f} MB are available; use fewer --jobs, split the "
            "trials, or --force-memory to try anyway"
        )


