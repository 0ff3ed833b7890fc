"""The robustness matrix: the evaluation over stress profiles x seeds (``kinect-eval
robustness``).

For every profile (``baseline`` = the protocol as shipped, then the stress profiles of
``protocols/stress/``) and every seed, a session is simulated in a temporary folder
(:func:`kinect_eval.simulate.temporary_session`, the true clock offsets in the manifest so the
matrix measures the fusion, not the time alignment), run through
:func:`kinect_eval.pipeline.run.run_session` with the chosen variants, and scored in both frames:
``body`` (paper §2.4) and ``world`` (each camera registered to the mocap on the other trials:
out of sample). Per profile, sensor model, variant, side camera and frame the table holds the
raw and fused totals (mean over the seeds) and the improvement ``(raw - fused) / raw x 100``
(mean, min and max over the seeds).

The seeds default to :data:`DEFAULT_SEEDS`, far from any tuning seed; a seed listed in the
protocol's ``[fusion.tuning] seeds`` is refused (a number tuned on a seed is not a test on it).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import pandas as pd

from kinect_eval.errors import KinectEvalError
from kinect_eval.evaluation.robustness import (
    BASELINE,
    DEFAULT_SEEDS,
    PAPER_VARIANTS,
    SEED_COLUMNS,
    RobustnessOptions,
    RobustnessResult,
    baseline_summary,
    multiseed,
    paper_rows,
    rows_from_result,
    summarise,
)

__all__ = ["Progress", "MultiseedRun", "all_profiles", "default_variants", "evaluate_cell",
           "evaluate_paper_seed", "fit_seed", "refuse_tuning_seeds", "run_matrix",
           "run_multiseed", "run_with_baseline", "tuning_record"]


Progress = Callable[[str, int, int], None]






def tuning_record(protocol: str) -> dict[str, Any]:
    """The protocol's ``[fusion.tuning]`` table (empty when it has none)."""
    from kinect_eval.session.protocol_file import load_protocol

    return dict(load_protocol(protocol).tuning)


def refuse_tuning_seeds(protocol: str, seeds: Sequence[int], why: str) -> None:
    """Raise :class:`KinectEvalError` when ``seeds`` include one of the protocol's
    ``[fusion.tuning] seeds`` (``why`` ends the message)."""
    tuned = {int(s) for s in tuning_record(protocol).get("seeds", [])}
    clash = sorted(tuned & {int(s) for s in seeds})
    if clash:
        raise KinectEvalError(f"seed(s) {', '.join(map(str, clash))} were used to tune the "
                              f"fusion settings{why}")


def default_variants(protocol: str) -> tuple[str, ...]:
    best = tuning_record(protocol).get("best_variant")
    out = list(PAPER_VARIANTS)
    if isinstance(best, str) and best not in out:
        out.append(best)
    return tuple(out)


def all_profiles() -> tuple[str, ...]:
    from kinect_eval.session.protocol_file import known_profiles

    return (BASELINE, *known_profiles())




def evaluate_cell(protocol: str, profile: str, seed: int, variants: tuple[str, ...],
                  repetitions: int | None, true_offsets: bool,
                  tasks: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """One (profile, seed): simulate, run, and the per-seed rows (both frames)."""
    from kinect_eval.pipeline.run import RunOptions, run_session
    from kinect_eval.simulate import temporary_session

    prof = None if profile == BASELINE else profile
    with temporary_session(protocol, prof, seed, repetitions=repetitions,
                           tasks=list(tasks) if tasks else None,
                           true_offsets=true_offsets) as sim:
        res = run_session(sim.root, None, RunOptions(jobs=1, variants=variants))
    return rows_from_result(res, profile, seed)




def _cell(args: tuple[str, str, int, tuple[str, ...], int | None, bool,
                      tuple[str, ...] | None]) -> tuple[list[dict[str, Any]], float]:
    t0 = time.perf_counter()
    rows = evaluate_cell(*args)
    return rows, time.perf_counter() - t0




def run_matrix(options: RobustnessOptions | None = None, *,
               progress: Progress | None = None) -> RobustnessResult:
    """Evaluate every (profile, seed) cell; cells run in ``options.jobs`` processes."""
    from kinect_eval.fusion.engine import parse_variant
    from kinect_eval.session.protocol_file import load_profile

    opts = options or RobustnessOptions()
    if opts.jobs < 1:
        raise KinectEvalError(f"--jobs must be at least 1, not {opts.jobs}")
    if not opts.seeds:
        raise KinectEvalError("--seeds: give at least one seed")
    refuse_tuning_seeds(opts.protocol, opts.seeds,
                        f" ([fusion.tuning] seeds of {opts.protocol}): the matrix must use "
                        "other seeds")
    profiles = tuple(opts.profiles) if opts.profiles else all_profiles()
    for p in profiles:
        if p != BASELINE:
            load_profile(p)                    # unknown names fail before any long work
    variants = tuple(opts.variants) if opts.variants else default_variants(opts.protocol)
    for v in variants:
        parse_variant(v)
    cells = [(opts.protocol, p, int(s), variants, opts.repetitions, opts.true_offsets,
              opts.tasks) for p in profiles for s in opts.seeds]
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    secs: dict[str, float] = {}
    if progress:
        progress("cells", 0, len(cells))
    it: Iterator[tuple[list[dict[str, Any]], float]]
    pool: ProcessPoolExecutor | None = None
    if opts.jobs == 1 or len(cells) == 1:
        it = map(_cell, cells)
    else:
        pool = ProcessPoolExecutor(max_workers=min(opts.jobs, len(cells)))
        it = pool.map(_cell, cells)
    try:
        for i, (cell_rows, dt) in enumerate(it):
            rows += cell_rows
            secs[f"{cells[i][1]}/{cells[i][2]}"] = dt
            if progress:
                progress("cells", i + 1, len(cells))
    finally:
        if pool is not None:
            pool.shutdown()
    by_seed = pd.DataFrame(rows, columns=SEED_COLUMNS)
    return RobustnessResult(table=summarise(by_seed), by_seed=by_seed, options=opts,
                            variants=variants, profiles=profiles,
                            elapsed_s=time.perf_counter() - t0, cell_seconds=secs)


def run_with_baseline(options: RobustnessOptions, baseline_seeds: int, *,
                      progress: Progress | None = None) -> RobustnessResult:
    """:func:`run_matrix`, then (``baseline_seeds`` > 0) the shipped protocol alone on the
    first ``baseline_seeds`` matrix seeds (:data:`DEFAULT_SEEDS`, never tuning ones),
    summarised per sensor model, variant, side camera and frame
    (:func:`kinect_eval.evaluation.robustness.baseline_summary`)."""
    result = run_matrix(options, progress=progress)
    if baseline_seeds <= 0:
        return result
    seeds = DEFAULT_SEEDS[:baseline_seeds]
    base = run_matrix(dataclasses.replace(options, profiles=(BASELINE,), seeds=seeds),
                      progress=progress)
    return dataclasses.replace(result, baseline=baseline_summary(base.by_seed),
                               baseline_seeds=tuple(seeds),
                               elapsed_s=result.elapsed_s + base.elapsed_s)














# ----------------------------------------------------------------------------- multi-seed




def evaluate_paper_seed(args: tuple[str, int, tuple[str, ...]]) -> list[dict[str, Any]]:
    """One evaluation seed of the paper's protocol, as ``reproduce-paper`` runs it (offsets
    estimated, full protocol), restricted to ``variants``."""
    from kinect_eval.pipeline.run import RunOptions, run_session
    from kinect_eval.simulate import temporary_session

    protocol, seed, variants = args
    with temporary_session(protocol, None, seed) as sim:
        res = run_session(sim.root, None, RunOptions(jobs=1, variants=variants))
    return paper_rows(res.table2, res.table3, res.improvements, seed, variants)




def run_multiseed(protocol: str, seeds: Sequence[int], variants: tuple[str, ...], *,
                  jobs: int = 1, have: Sequence[dict[str, Any]] = (),
                  progress: Progress | None = None) -> pd.DataFrame:
    """:func:`multiseed` over ``seeds``; ``have`` holds rows already computed (the reported
    seed's run), their seeds are not run again. Seeds run in ``jobs`` processes."""
    with MultiseedRun(protocol, seeds, variants, jobs=jobs,
                      skip=[int(r["seed"]) for r in have]) as ms:
        return ms.result(have, progress)


class MultiseedRun:
    """The seeds of :func:`run_multiseed` started in worker processes at once, collected
    later: ``reproduce-paper`` runs its reported seed in the meantime, so the cores stay
    busy while that run is in one of its one-process stages (simulation, validation, the
    report). A context manager: leaving it stops the workers (queued seeds are dropped on
    an error).

    Parameters
    ----------
    protocol, seeds, variants : as :func:`run_multiseed`.
    jobs : worker processes (one seed each at a time; 1: the seeds run in this process,
        in :meth:`result`).
    skip : seeds not to run (their rows are given to :meth:`result`).
    """

    def __init__(self, protocol: str, seeds: Sequence[int], variants: tuple[str, ...], *,
                 jobs: int = 1, skip: Sequence[int] = ()) -> None:
        refuse_tuning_seeds(protocol, seeds, ": not evaluation seeds")
        done = {int(s) for s in skip}
        self.todo = [(protocol, int(s), variants) for s in seeds if int(s) not in done]
        self.jobs = max(1, int(jobs))
        self._pool: ProcessPoolExecutor | None = None
        self._futures: list[Any] = []

    def __enter__(self) -> MultiseedRun:
        if self.jobs > 1 and len(self.todo) > 1:
            from kinect_eval.pipeline.run import _one_blas_thread_env, worker_init

            with _one_blas_thread_env():
                self._pool = ProcessPoolExecutor(max_workers=min(self.jobs, len(self.todo)),
                                                 initializer=worker_init)
                self._futures = [self._pool.submit(evaluate_paper_seed, a) for a in self.todo]
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=exc_type is not None)
            self._pool = None

    def result(self, have: Sequence[dict[str, Any]] = (),
               progress: Progress | None = None) -> pd.DataFrame:
        """Wait for every seed (or run them here, with one job); the summary with ``have``."""
        rows = list(have)
        if progress:
            progress("seeds", 0, len(self.todo))
        done: Iterator[list[dict[str, Any]]] = (
            (f.result() for f in self._futures) if self._futures
            else map(evaluate_paper_seed, self.todo))
        for i, seed_rows in enumerate(done):
            rows += seed_rows
            if progress:
                progress("seeds", i + 1, len(self.todo))
        return multiseed(rows)


def fit_seed(protocol: str) -> int:
    """The seed the protocol's sensor models were fitted on (its fitted block's header)."""
    import re

    from kinect_eval.io.resources import resolve_data_file

    text = resolve_data_file("", protocol).read_text(encoding="utf-8")
    m = re.search(r"^# fitted on seed (\d+)", text, flags=re.MULTILINE)
    if m is None:
        raise KinectEvalError(f"{protocol}: no '# fitted on seed N' line in its fitted block")
    return int(m.group(1))
