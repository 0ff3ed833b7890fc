"""``kinect-eval robustness``: the evaluation over stress profiles x seeds."""

from __future__ import annotations

from pathlib import Path

import click

from kinect_eval.cli.cmd_run import Progress
from kinect_eval.cli.outputs import locked_outputs, wait_option

__all__ = ["command"]


def _names(value: str | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    out = tuple(v.strip() for v in value.split(",") if v.strip())
    if not out:
        raise click.BadParameter("give at least one name", param_hint="--profiles")
    return out


@click.command("robustness")
@click.option("--protocol", default="colombel2020", show_default=True,
              help="Shipped protocol name or a path to one.")
@click.option("--seeds", "n_seeds", type=click.IntRange(min=1), default=5, show_default=True,
              help="Number of matrix seeds (1000, 1001, ...: never used for tuning).")
@click.option("--seed-list", default=None,
              help="Explicit comma-separated seeds instead of --seeds.")
@click.option("--profiles", default=None,
              help="Comma-separated profiles (baseline and/or protocols/stress/ names or "
                   "paths); default: baseline and every shipped profile.")
@click.option("--variants", default=None,
              help="Comma-separated fusion variants; default: H, noH and the protocol's "
                   "[fusion.tuning] best_variant.")
@click.option("--repetitions", type=click.IntRange(min=1), default=3, show_default=True,
              help="Repetitions per task of each simulated session.")
@click.option("--estimate-offsets", is_flag=True,
              help="Estimate the clock offsets as a user's run would (default: the true "
                   "offsets are given, so the matrix measures the fusion).")
@click.option("--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Cells (profile, seed) evaluated in parallel processes.")
@click.option("--baseline-seeds", type=click.IntRange(min=0), default=0, show_default=True,
              help="Also run the shipped protocol alone on this many matrix seeds and "
                   "summarise each fusion's improvement over each side camera "
                   "(baseline_summary.csv, a section of robustness.md).")
@click.option("--out", "out_dir", type=click.Path(path_type=Path),
              default=Path("reports/robustness"), show_default=True)
@click.option("--force", is_flag=True, help="Replace a non-empty --out folder.")
@click.option("--quiet", is_flag=True)
@wait_option
def command(protocol: str, n_seeds: int, seed_list: str | None, profiles: str | None,
            variants: str | None, repetitions: int, estimate_offsets: bool, jobs: int,
            baseline_seeds: int, out_dir: Path, force: bool, quiet: bool, wait: bool) -> None:
    """Simulate every stress profile x seed, evaluate Fusion H, !H and the best of ours in the
    body and the world frame, and write robustness.csv / .md / .pdf into --out."""
    from kinect_eval.evaluation.robustness import DEFAULT_SEEDS, describe, markdown_table
    from kinect_eval.pipeline.robustness import RobustnessOptions, run_with_baseline
    from kinect_eval.report.robustness_outputs import check_out_dir, write_outputs

    if seed_list is not None:
        try:
            seeds = tuple(int(s) for s in seed_list.split(",") if s.strip())
        except ValueError:
            raise click.BadParameter("seeds must be integers", param_hint="--seed-list") from None
    else:
        seeds = DEFAULT_SEEDS[:n_seeds]
    out = check_out_dir(out_dir, force)               # refuse before the long work
    opts = RobustnessOptions(protocol=protocol, profiles=_names(profiles), seeds=seeds,
                             variants=_names(variants), repetitions=repetitions, jobs=jobs,
                             true_offsets=not estimate_offsets)
    with locked_outputs([out], wait):
        bars = Progress(not quiet)
        try:
            result = run_with_baseline(opts, baseline_seeds, progress=bars)
        finally:
            bars.close()
        write_outputs(result, out, force=force)
    for line in describe(result):
        click.echo(line)
    if not quiet:
        click.echo(markdown_table(result.table))
    click.echo(f"wrote {out_dir}/robustness.csv, robustness.md, robustness.pdf")
