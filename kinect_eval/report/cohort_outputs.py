"""Writing a cohort's tables, figures and report (``kinect-eval cohort --out DIR``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from kinect_eval.evaluation.cohort import CohortResult

__all__ = ["CSV_FLOAT", "table_csv", "write_json", "write_outputs"]

def write_json(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True) + "\n"


CSV_FLOAT = "%.4f"


def table_csv(df: pd.DataFrame) -> str:
    """The bytes of a cohort CSV (fixed float format: identical across executors)."""
    return str(df.to_csv(index=False, float_format=CSV_FLOAT, lineterminator="\n"))


def write_outputs(result: CohortResult, out: Path) -> None:
    """The cohort's tables, figures and report into ``out`` (each file atomically)."""
    from kinect_eval.io.atomic import write_text
    from kinect_eval.report import cohort_report

    t = result.tables
    write_text(out / "cohort_table2.csv", table_csv(t.table2))
    write_text(out / "cohort_table3.csv", table_csv(t.table3))
    write_text(out / "cohort_stats.csv", table_csv(t.stats))
    write_text(out / "cohort_subjects.csv", table_csv(t.subjects))
    cohort_report.write_cohort_figures(t, out)
    cohort_report.write_cohort_report(out / "cohort_report.pdf", t, result.summary)


