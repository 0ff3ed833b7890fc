"""``kinect-eval cohort COHORT --out DIR``: every session of a cohort, then its statistics."""

from __future__ import annotations

from pathlib import Path

import click

from kinect_eval.cli.cmd_run import parse_placements, parse_variants
from kinect_eval.cli.outputs import locked_outputs, wait_option

__all__ = ["command"]


@click.command("cohort")
@click.argument("cohort", type=click.Path(path_type=Path))
@click.option("--out", "out_dir", type=click.Path(path_type=Path), required=True,
              help="Output folder (new or empty): sessions/<subject>/ (each session's run "
                   "outputs), cohort_table2.csv, cohort_table3.csv, cohort_stats.csv, "
                   "figures, cohort_report.pdf, cohort.json.")
@click.option("--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Sessions run at once by the local executor (one process each).")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local",
              show_default=True,
              help="local: processes on this machine; dask: the tasks go to a running "
                   "dask.distributed scheduler (--scheduler).")
@click.option("--scheduler", default=None,
              help="Address of the dask scheduler, e.g. tcp://HOST:8786 (--executor dask).")
@click.option("--fail-fast", is_flag=True,
              help="Stop at the first failed session (default: report it, run the others).")
@click.option("--frame", type=click.Choice(["body", "world"]), default="body", show_default=True,
              help="Evaluation frame of every session (as kinect-eval run).")
@click.option("--variants", default=None,
              help="Comma-separated fusion variants (default: H, noH and our own).")
@click.option("--placements", default=None,
              help="Comma-separated placements (deg) of the cameras to fuse (default from the "
                   "protocol: -80,80).")
@click.option("--force", is_flag=True, help="Replace the contents of a non-empty --out folder.")
@click.option("--quiet", is_flag=True, help="No line per finished session.")
@click.option("--resume", is_flag=True,
              help="Continue a stopped run of this --out (killed, interrupted) or a complete "
                   "one: the sessions already complete are reused when their inputs' hashes, "
                   "the protocol, the options and the package version are the same as "
                   "recorded; the others are run (cohort.json: reused, recomputed).")
@wait_option
def command(cohort: Path, out_dir: Path, jobs: int, executor: str, scheduler: str | None,
            fail_fast: bool, frame: str, variants: str | None, placements: str | None,
            force: bool, quiet: bool, resume: bool, wait: bool) -> None:
    """Run every session of COHORT (a cohort.toml, or the folder holding one) and write the
    between-subject statistics (docs/cohort.md). Exits with 1 when some sessions failed (the
    others are evaluated and reported; the failures are listed in cohort.json and the report).
    """
    from kinect_eval.errors import CohortError
    from kinect_eval.io.atomic import resolve_output_dir
    from kinect_eval.pipeline.cohort import CohortOptions, SessionOutcome, run_cohort
    from kinect_eval.pipeline.run import RunOptions

    run = RunOptions(frame=frame, variants=parse_variants(variants),
                     placements_deg=parse_placements(placements))
    opts = CohortOptions(jobs=jobs, executor=executor, scheduler=scheduler, fail_fast=fail_fast,
                         run=run)

    def progress(o: SessionOutcome, done: int, total: int) -> None:
        if quiet:
            return
        what = f"{o.elapsed_s:.1f} s" if o.ok else f"FAILED: {o.error.splitlines()[0]}"
        click.echo(f"[{done}/{total}] {o.subject}: {what}", err=True)

    def on_reuse(subjects: list[str]) -> None:
        if resume and not quiet:
            click.echo(f"resuming: {len(subjects)} session(s) reused"
                       + (f" ({', '.join(subjects)})" if subjects else ""), err=True)

    # locked before any work: a second process writing --out stops at once (or --wait)
    with locked_outputs([resolve_output_dir(out_dir)], wait):
        result = run_cohort(cohort, out_dir, opts, force=force, resume=resume,
                            progress=progress, on_reuse=on_reuse)
    t = result.table2
    click.echo(f"wrote {out_dir}: {result.summary['n_ok']} of {result.summary['n_sessions']} "
               f"session(s) evaluated in {result.summary['timings_s']['total']:.1f} s")
    if not t.empty:
        totals = t[t["joint"] == "total"]
        for _, r in totals.iterrows():
            what = (f"raw {r['placement_deg']:+.0f}°" if r["source"] == "raw"
                    else f"fusion {r['variant']}")
            click.echo(f"  {r['sensor_model']:13s} {what:22s} {r['mean_mm']:6.1f} mm "
                       f"[{r['ci_low_mm']:.1f}, {r['ci_high_mm']:.1f}] over "
                       f"{r['n_subjects']} subjects, RMSE {r['rmse_mm']:.1f} mm")
    if result.failed:
        lines = [f"  {o.subject}: {o.error}" for o in result.failed]
        raise CohortError(f"{len(result.failed)} of {len(result.outcomes)} session(s) failed "
                          "(listed in cohort.json and cohort_report.pdf):\n" + "\n".join(lines))
