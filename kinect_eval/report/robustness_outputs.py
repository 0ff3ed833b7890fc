"""Writing the robustness matrix (``kinect-eval robustness --out DIR``), whole or not at all."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from kinect_eval.evaluation.robustness import (
    RobustnessResult,
    cell_verdicts,
    describe,
    failing_cells,
    markdown_table,
    verdict_lines,
)
from kinect_eval.io.atomic import prepare_output_dir, staged_folder

__all__ = ["baseline_markdown", "check_out_dir", "write_outputs"]


def check_out_dir(out_dir: Path, force: bool) -> Path:
    """Refuse a bad ``--out`` before the long work (one line naming it as given); returns the
    folder to write (a link's target)."""
    return prepare_output_dir(out_dir, force=force)


def baseline_markdown(result: RobustnessResult) -> str:
    """The ``robustness.md`` section of the many-seed baseline summary."""
    assert result.baseline is not None
    seeds = result.baseline_seeds
    lines = [f"\n## The shipped protocol on {len(seeds)} seeds ({seeds[0]}-{seeds[-1]})\n",
             "Improvement of each fusion over each side camera, mean [min, max] over the "
             "seeds, and the seeds where it is negative (the fusion worse than that camera).\n",
             "| sensor model | variant | camera | frame | improvement % | seeds < 0 |",
             "|---|---|---|---|---|---|"]
    for r in result.baseline.itertuples(index=False):
        lines.append(f"| {r.sensor_model} | {r.variant} | {r.placement_deg:+.0f}° | {r.frame} | "
                     f"{r.improvement_pct:.1f} [{r.improvement_min_pct:.1f}, "
                     f"{r.improvement_max_pct:.1f}] | {r.n_negative} of {r.n_seeds}"
                     + (f" (worst {r.worst_seed})" if r.n_negative else "") + " |")
    return "\n".join(lines) + "\n"


def write_outputs(result: RobustnessResult, out_dir: str | Path, *, force: bool = False
                  ) -> Path:
    """``robustness.csv`` (the matrix), ``robustness_by_seed.csv``, ``robustness.md``,
    ``robustness.pdf`` and ``robustness.json`` (options, variants, wall times), staged in a
    hidden folder and renamed onto ``out_dir``: written whole or not at all."""
    from kinect_eval.report import figures as report
    out = check_out_dir(Path(out_dir), force)
    with staged_folder(out) as stage:
        result.table.to_csv(stage / "robustness.csv", index=False, float_format="%.3f")
        result.by_seed.to_csv(stage / "robustness_by_seed.csv", index=False,
                              float_format="%.3f")
        head = describe(result)
        (stage / "robustness.md").write_text(
            "# Robustness matrix\n\n" + "\n".join(f"- {h}" for h in head) + "\n\n"
            + markdown_table(result.table) + "\n## Cells that do not beat both side cameras\n\n"
            + "\n".join(verdict_lines(result.table)) + "\n", encoding="utf-8")
        if result.baseline is not None:
            result.baseline.to_csv(stage / "baseline_summary.csv", index=False,
                                   float_format="%.3f")
            with (stage / "robustness.md").open("a", encoding="utf-8") as fh:
                fh.write(baseline_markdown(result))
        cell_verdicts(result.table).to_csv(stage / "robustness_verdicts.csv", index=False,
                                           float_format="%.3f")
        report.write_robustness_pdf(stage / "robustness.pdf", result.table, title_lines=head)
        meta = {"options": {k: (list(v) if isinstance(v, tuple) else v)
                            for k, v in asdict(result.options).items()},
                "variants": list(result.variants), "profiles": list(result.profiles),
                "elapsed_s": result.elapsed_s, "cell_seconds": result.cell_seconds,
                "failing_cells": int(len(failing_cells(result.table))),
                "verdicts": {str(k): int(n) for k, n in
                             cell_verdicts(result.table)["verdict"].value_counts().items()}}
        (stage / "robustness.json").write_text(json.dumps(meta, indent=2, sort_keys=True),
                                               encoding="utf-8")
    return out
