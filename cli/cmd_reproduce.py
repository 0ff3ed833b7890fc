"""``kinect-eval reproduce-paper``: simulate the study's protocol, run it, compare to the paper.

This is what ``make reproduce-paper`` calls: the protocol ``protocols/colombel2020.toml``, an
evaluation seed that was never used to fit the sensor models nor to tune the fusion settings
(the protocol's ``[fusion.tuning] seeds``), the evaluation of ``kinect-eval run``, and
``comparison.md`` placing every reproduced cell beside the published one, each column
labelled FITTED, TUNED or PREDICTION; then the same totals and improvements over several
evaluation seeds (``multiseed.csv`` and a section of ``comparison.md``). Those seeds start
first, in ``--jobs`` worker processes (:class:`kinect_eval.pipeline.robustness.MultiseedRun`), and
run
beside the reported seed's simulation, run and report.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from kinect_eval.cli.cmd_run import Progress
from kinect_eval.cli.outputs import locked_outputs, wait_option
from kinect_eval.io.atomic import staged_folder, write_text
from kinect_eval.pipeline.run import RunOptions, default_jobs, run_session

__all__ = ["PROTOCOL", "command"]

PROTOCOL = "colombel2020"


@click.command("reproduce-paper")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), default=Path("reports/paper"),
              show_default=True, help="Where the tables, figures, PDF and comparison go.")
@click.option("--work", "work_dir", type=click.Path(path_type=Path),
              default=Path("build/paper-session"), show_default=True,
              help="Where the simulated session is written (replaced on each call).")
@click.option("--seed", type=int, default=None,
              help="Seed of the reported session (default: the first evaluation seed, 1). "
                   "A tuning seed is allowed but its fused columns are labelled TUNED.")
@click.option("--seeds", "n_seeds", type=click.IntRange(min=0), default=5, show_default=True,
              help="Evaluation seeds of the multi-seed summary (1, 2, ...; 0: none).")
@click.option("--jobs", type=click.IntRange(min=1), default=None,
              help="Worker processes (default: the cores this process may use).")
@click.option("--quiet", is_flag=True)
@wait_option
# a shorter reported session than the protocol's, for the tests that stop this command
# (tests/faults): not the paper's protocol, so hidden
@click.option("--tasks", default=None, hidden=True)
@click.option("--repetitions", type=click.IntRange(min=1), default=None, hidden=True)
@click.option("--duration-s", type=click.FloatRange(min=0.0, min_open=True), default=None,
              hidden=True)
def command(out_dir: Path, work_dir: Path, seed: int | None, n_seeds: int, jobs: int | None,
            quiet: bool, wait: bool, tasks: str | None, repetitions: int | None,
            duration_s: float | None) -> None:
    """Rebuild the paper's Tables 2-3 and Fig. 4 from a simulated session of its protocol."""
    from kinect_eval.io.atomic import prepare_output_dir

    # both folders are replaced on each call; checked as typed and locked before any work
    work = prepare_output_dir(work_dir, force=True)
    out = prepare_output_dir(out_dir, force=True, inputs=[work_dir])
    short = {"tasks": [t.strip() for t in tasks.split(",") if t.strip()] if tasks else None,
             "repetitions": repetitions, "duration_s": duration_s}
    with locked_outputs([out, work], wait):
        _reproduce(out, work, seed, n_seeds, jobs, quiet, short)


def _reproduce(out_dir: Path, work_dir: Path, seed: int | None, n_seeds: int,
               jobs: int | None, quiet: bool, short: dict[str, Any]) -> None:
    from kinect_eval.evaluation.comparison import Provenance
    from kinect_eval.evaluation.robustness import PAPER_EVAL_SEEDS
    from kinect_eval.pipeline.robustness import (
        MultiseedRun,
        default_variants,
        fit_seed,
        tuning_record,
    )
    from kinect_eval.simulate import simulate_session

    tuning = tuning_record(PROTOCOL)
    tuning_seeds = tuple(int(s) for s in tuning.get("seeds", []))
    seeds = tuple(s for s in range(PAPER_EVAL_SEEDS[0], PAPER_EVAL_SEEDS[0] + 1000)
                  if s not in tuning_seeds)[:n_seeds]
    report_seed = seed if seed is not None else PAPER_EVAL_SEEDS[0]
    prov = Provenance(seed=report_seed, fit_seed=fit_seed(PROTOCOL), tuning_seeds=tuning_seeds,
                      tuned_parameters=tuple(str(p) for p in tuning.get("parameters", [])))
    label = "TUNED on it" if prov.fused_tuned else "never used for tuning or fitting"
    t0 = time.perf_counter()
    if jobs is None:
        jobs = default_jobs()
    variants = default_variants(PROTOCOL)
    # the other evaluation seeds start at once in their own processes: they keep the cores
    # busy while the reported seed is simulated, validated and reported (one process each)
    with MultiseedRun(PROTOCOL, seeds, variants, jobs=jobs,
                      skip=[report_seed] if report_seed in seeds else []) as background:
        if seeds:
            click.echo(f"multi-seed summary over evaluation seeds "
                       f"{', '.join(map(str, seeds))} (variants {', '.join(variants)}): "
                       f"{len(background.todo)} seed(s) started in {jobs} process(es)")
        click.echo(f"simulating the {PROTOCOL} protocol, evaluation seed {report_seed} "
                   f"({label}), into {work_dir}")
        simulate_session(work_dir, protocol=PROTOCOL, seed=report_seed, force=True, **short)
        t1 = time.perf_counter()
        click.echo(f"  {t1 - t0:.1f} s; running the evaluation into {out_dir}")
        # out_dir appears whole at the end, the run's files with the comparison and the
        # multi-seed summary, or not at all (docs/run.md, "What survives what")
        with staged_folder(out_dir) as stage:
            _evaluate_into(stage, work_dir, jobs, variants, report_seed, seeds, background,
                           prov, quiet, t1)
    click.echo(f"wrote {out_dir}" + (f"/multiseed.csv and {out_dir}" if seeds else "")
               + f"/comparison.md (reported seed {report_seed}; total "
               f"{time.perf_counter() - t0:.1f} s)")


def _evaluate_into(stage: Path, work_dir: Path, jobs: int, variants: tuple[str, ...],
                   report_seed: int, seeds: tuple[int, ...], background: Any, prov: Any,
                   quiet: bool, t1: float) -> None:
    """The reported seed's run, comparison.md and multiseed.csv, into the staging folder."""
    from kinect_eval.evaluation.comparison import comparison_markdown, multiseed_markdown
    from kinect_eval.evaluation.published import load_published
    from kinect_eval.fusion.engine import DEFAULT_VARIANTS
    from kinect_eval.pipeline.robustness import paper_rows

    # the run's default variants, plus "the best of ours" when it is not one of them, so
    # that the reported seed has every column of the multi-seed summary
    run_variants = tuple(dict.fromkeys((*DEFAULT_VARIANTS, *variants)))
    bars = Progress(not quiet)
    try:
        result = run_session(work_dir, stage / "run", RunOptions(jobs=jobs, variants=run_variants),
                             force=True, progress=bars)
    finally:
        bars.close()
    for entry in sorted((stage / "run").iterdir()):  # the run's files at the top, as before
        entry.rename(stage / entry.name)
    (stage / "run").rmdir()
    published = load_published(PROTOCOL)
    text = comparison_markdown(result.table2, result.table3, result.improvements,
                               published, provenance=prov)
    t2 = time.perf_counter()
    click.echo(f"  {t2 - t1:.1f} s")
    if seeds:
        have = paper_rows(result.table2, result.table3, result.improvements, report_seed,
                          variants) if report_seed in seeds else []
        click.echo(f"multi-seed summary: waiting for {len(background.todo)} seed(s)")
        bars = Progress(not quiet)
        try:
            ms = background.result(have, progress=bars)
        finally:
            bars.close()
        write_text(stage / "multiseed.csv", ms.to_csv(index=False, float_format="%.3f"))
        text = text.rstrip() + "\n\n" + multiseed_markdown(ms, published, prov)
        _echo_multiseed(ms)
        click.echo(f"  {time.perf_counter() - t2:.1f} s more")
    write_text(stage / "comparison.md", text)


def _echo_multiseed(ms: Any) -> None:
    click.echo(f"  {'quantity':18s} {'sensor':13s} {'column':28s} {'mean':>8s} {'min':>8s} "
               f"{'max':>8s}")
    for _, r in ms.iterrows():
        click.echo(f"  {r['quantity']:18s} {r['sensor_model']:13s} {r['column']:28s} "
                   f"{r['mean']:8.1f} {r['min']:8.1f} {r['max']:8.1f}")
