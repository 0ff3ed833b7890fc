"""The cohort's figures and ``cohort_report.pdf`` (the only other module that draws).

* :func:`bland_altman_figure` — per series (each raw camera placement, each fusion variant),
  the segment lengths of every subject against the mocap reference: difference against mean,
  one dot per subject and segment, with the bias and 95 % limits of agreement of all segments
  pooled (the per-segment ones are in ``cohort_stats.csv``);
* :func:`per_subject_figure` — per sensor model, each subject's total joint error in every
  series (one grey line per subject), with the between-subject mean and its bootstrap CI.

Every file is written whole or not at all (:func:`kinect_eval.io.atomic.atomic_path`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from kinect_eval.evaluation.cohort import series_label
from kinect_eval.io.atomic import atomic_path
from kinect_eval.report.figures import (
    _PDF_META,
    _RC,
    _mpl,
    _new_figure,
    _save_pdf_png,
    _text_pages,
    flatten_for_text,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from kinect_eval.evaluation.cohort import CohortTables

__all__ = [
    "bland_altman_figure",
    "overview_lines",
    "per_subject_figure",
    "write_cohort_figures",
    "write_cohort_report",
]

_KEYS = ["sensor_model", "source", "placement_deg", "variant"]


def _label(r: Any) -> str:
    return series_label(r, degree="°", reference="mocap")


def _series(df: pd.DataFrame) -> list[dict[str, Any]]:
    return [dict(r) for _, r in df[_KEYS].drop_duplicates().iterrows()]


def _mask(df: pd.DataFrame, s: Mapping[str, Any]) -> pd.Series:
    m = ((df["sensor_model"] == s["sensor_model"]) & (df["source"] == s["source"])
         & (df["variant"] == s["variant"]))
    p = s["placement_deg"]
    return m & (df["placement_deg"].isna() if pd.isna(p) else df["placement_deg"] == p)


def bland_altman_figure(subjects: pd.DataFrame) -> Figure:
    """Bland–Altman plots of the segment lengths, one panel per series (see module doc)."""
    fig = _new_figure()
    fig.suptitle("Segment lengths against the mocap reference (Bland–Altman, one dot per "
                 "subject and segment)", fontsize=11)
    q = subjects[subjects["quantity"] == "segment_length"] if not subjects.empty else subjects
    if q.empty or not (q["source"] == "reference").any():
        fig.text(0.5, 0.5, "no segment lengths", ha="center")
        return fig
    ref = q[q["source"] == "reference"].set_index(["subject", "item"])["mean_mm"]
    series = _series(q[q["source"] != "reference"])
    n = len(series)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    for k, s in enumerate(series):
        ax = fig.add_subplot(rows, cols, k + 1)
        sq = q[_mask(q, s)].set_index(["subject", "item"])["mean_mm"]
        b = ref.reindex(sq.index).to_numpy(float)
        a = sq.to_numpy(float)
        ok = np.isfinite(a) & np.isfinite(b)
        a, b = a[ok], b[ok]
        if a.size:
            mean, diff = (a + b) / 2, a - b
            ax.scatter(mean, diff, s=6, alpha=0.7, color="#3a6fb0" if
                       s["sensor_model"] == "azure_kinect" else "#a0522d")
            bias = float(np.mean(diff))
            sd = float(np.std(diff, ddof=1)) if diff.size > 1 else 0.0
            for y, style in ((bias, "-"), (bias - 1.96 * sd, "--"), (bias + 1.96 * sd, "--")):
                ax.axhline(y, color="k", lw=0.8, ls=style)
            ax.text(0.02, 0.96, f"bias {bias:+.1f} mm, LoA ±{1.96 * sd:.1f}",
                    transform=ax.transAxes, fontsize=6.5, va="top")
        ax.set_title(_label(s), fontsize=8)
        ax.tick_params(labelsize=6)
        if k % cols == 0:
            ax.set_ylabel("camera − mocap (mm)", fontsize=7)
        if k >= (rows - 1) * cols:
            ax.set_xlabel("mean of the two (mm)", fontsize=7)
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.07, top=0.9, hspace=0.45, wspace=0.25)
    return fig


def per_subject_figure(subjects: pd.DataFrame, table2: pd.DataFrame) -> Figure:
    """Each subject's total joint error per series, per sensor model (see module doc)."""
    fig = _new_figure()
    fig.suptitle("Total joint-centre error per subject (grey: one subject; black: "
                 "between-subject mean and 95 % bootstrap CI)", fontsize=11)
    if subjects.empty:
        fig.text(0.5, 0.5, "no subject evaluated", ha="center")
        return fig
    q = subjects[(subjects["quantity"] == "joint_error") & (subjects["item"] == "total")]
    models = list(dict.fromkeys(q["sensor_model"]))
    for k, model in enumerate(models):
        ax = fig.add_subplot(1, max(1, len(models)), k + 1)
        mq = q[q["sensor_model"] == model]
        series = _series(mq)
        labels = [_label(s).replace(f"{model} ", "") for s in series]
        wide = pd.DataFrame({i: mq[_mask(mq, s)].set_index("subject")["mean_mm"]
                             for i, s in enumerate(series)})
        x = np.arange(len(series))
        for _, row in wide.iterrows():
            ax.plot(x, row.to_numpy(float), color="0.6", lw=0.7, marker="o", ms=2.5)
        tot = table2[(table2["joint"] == "total")] if not table2.empty else table2
        for i, s in enumerate(series):
            r = tot[_mask(tot, s)]
            if r.empty:
                continue
            m, lo, hi = (float(r.iloc[0][c]) for c in ("mean_mm", "ci_low_mm", "ci_high_mm"))
            if np.isfinite(lo) and np.isfinite(hi):
                ax.errorbar([i], [m], yerr=[[m - lo], [hi - m]], color="k", marker="s", ms=4,
                            capsize=3, lw=1.2)
            else:
                ax.plot([i], [m], color="k", marker="s", ms=4)
        ax.set_xticks(x, labels, rotation=40, ha="right", fontsize=7)
        ax.set_title(model, fontsize=10)
        ax.set_ylabel("total joint error (mm)", fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
        ax.grid(axis="y", lw=0.3)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.22, top=0.9, wspace=0.2)
    return fig


def write_cohort_figures(tables: CohortTables, out: Path) -> None:
    """``bland_altman.pdf/.png`` and ``per_subject_errors.pdf/.png`` into ``out``."""
    _save_pdf_png(bland_altman_figure(tables.subjects), out / "bland_altman.pdf",
                  out / "bland_altman.png")
    _save_pdf_png(per_subject_figure(tables.subjects, tables.table2),
                  out / "per_subject_errors.pdf", out / "per_subject_errors.png")


def _f(v: Any, fmt: str = "{:.1f}") -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    return fmt.format(x) if math.isfinite(x) else "—"


def _p(v: Any) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "—"
    return "—" if not math.isfinite(x) else (f"{x:.3f}" if x >= 0.001 else "<0.001")


def overview_lines(summary: Mapping[str, Any]) -> list[str]:
    """The first page's lines: what was run, what failed, how long it took."""
    co = summary.get("cohort", {})
    ex = summary.get("executor", {})
    t = summary.get("timings_s", {})
    lines = [
        f"cohort {co.get('name', '')} ({co.get('file', '')}, sha256 "
        f"{str(co.get('sha256', ''))[:12]}…)",
        f"sessions: {summary.get('n_ok', 0)} of {summary.get('n_sessions', 0)} evaluated; "
        f"executor {ex.get('executor', '')}"
        + (f", {ex.get('jobs')} job(s)" if "jobs" in ex else "")
        + (f", scheduler {ex.get('scheduler')} ({ex.get('workers')} workers)"
           if "scheduler" in ex else ""),
        f"time: sessions {_f(t.get('sessions'))} s (per session mean "
        f"{_f(t.get('per_session_mean'))} s), aggregation {_f(t.get('aggregate'), '{:.2f}')} s",
        f"statistics: over subjects (each subject's mean over its frames); 95 % CI = "
        f"percentile bootstrap over subjects, {co.get('bootstrap_resamples')} resamples, "
        f"seed {co.get('seed')}",
        "fused − raw: paired differences per subject, Wilcoxon signed-rank and paired t "
        "(two-sided); segment lengths: Bland–Altman bias and bias ± 1.96 SD, ICC(2,1) "
        "(two-way random, absolute agreement) and ICC(3,1) (consistency) against the mocap",
        "",
    ]
    failed = summary.get("failed", [])
    if failed:
        lines.append(f"FAILED SESSIONS ({len(failed)}): left out of every statistic")
        for f in failed:
            first = str(f.get("error", "")).splitlines()
            lines.append(f"  {f.get('subject')}: {first[0] if first else ''}"
                         + (f" (+{len(first) - 1} more lines)" if len(first) > 1 else ""))
    else:
        lines.append("no failed session")
    return lines


def _table_lines(table: pd.DataFrame, item_col: str, items: Sequence[str] | None) -> list[str]:
    if table.empty:
        return ["(no subject evaluated)"]
    head = (f"{'series':38s} {item_col:16s} {'n':>3s} {'mean':>7s} {'95% CI':>17s} "
            f"{'SD betw.':>8s} {'SD within':>9s} {'RMSE':>7s}")
    lines = [head, "-" * len(head)]
    for _, r in table.iterrows():
        if items is not None and r[item_col] not in items:
            continue
        lines.append(f"{_label(r):38s} {str(r[item_col]):16s} {int(r['n_subjects']):3d} "
                     f"{_f(r['mean_mm']):>7s} "
                     f"{'[' + _f(r['ci_low_mm']) + ', ' + _f(r['ci_high_mm']) + ']':>17s} "
                     f"{_f(r['between_sd_mm']):>8s} {_f(r['within_sd_mm']):>9s} "
                     f"{_f(r['rmse_mm']):>7s}")
    return lines


def _paired_lines(stats: pd.DataFrame) -> list[str]:
    p = stats[(stats["analysis"] == "fused_minus_raw") & (stats["item"] == "total")]
    if p.empty:
        return ["(no fused and raw pair)"]
    head = (f"{'fusion':38s} {'versus':26s} {'n':>3s} {'mean diff':>9s} {'95% CI':>17s} "
            f"{'Wilcoxon p':>10s} {'t':>7s} {'t p':>7s}")
    lines = [head, "-" * len(head)]
    for _, g in p.groupby(["sensor_model", "variant", "versus"], sort=False):
        v = g.set_index("statistic")
        m: Any = v.loc["mean_diff_mm"]
        lines.append(f"{_label(g.iloc[0]):38s} {str(g.iloc[0]['versus']):26s} "
                     f"{int(m['n_subjects']):3d} {_f(m['value']):>9s} "
                     f"{'[' + _f(m['ci_low']) + ', ' + _f(m['ci_high']) + ']':>17s} "
                     f"{_p(v.loc['wilcoxon_p', 'value']):>10s} "
                     f"{_f(v.loc['paired_t', 'value'], '{:.2f}'):>7s} "
                     f"{_p(v.loc['paired_t_p', 'value']):>7s}")
    return lines


def _agreement_lines(stats: pd.DataFrame) -> list[str]:
    a = stats[(stats["analysis"] == "agreement_with_reference")
              & (stats["quantity"] == "segment_length")]  # the angles' are in degrees
    if a.empty:
        return ["(no segment lengths)"]
    head = (f"{'series':38s} {'segment':16s} {'n':>3s} {'bias':>7s} {'LoA':>17s} "
            f"{'ICC(2,1)':>8s} {'ICC(3,1)':>8s}")
    lines = [head, "-" * len(head)]
    for _, g in a.groupby(["sensor_model", "source", "placement_deg", "variant", "item"],
                          sort=False, dropna=False):
        v = g.set_index("statistic")["value"]
        r = g.iloc[0]
        lines.append(f"{_label(r):38s} {str(r['item']):16s} {int(r['n_subjects']):3d} "
                     f"{_f(v['ba_bias_mm']):>7s} "
                     f"{'[' + _f(v['ba_loa_low_mm']) + ', ' + _f(v['ba_loa_high_mm']) + ']':>17s}"
                     f" {_f(v['icc2_1'], '{:.3f}'):>8s} {_f(v['icc3_1'], '{:.3f}'):>8s}")
    return lines


def write_cohort_report(path: str | Path, tables: CohortTables,
                        summary: Mapping[str, Any]) -> None:
    """``cohort_report.pdf``, atomically: overview (and failed sessions), the cohort tables'
    totals and per joint/segment, the paired comparisons, the agreement with the reference,
    the two figures, and the raw ``cohort.json`` summary as an appendix."""
    mpl = _mpl()
    from matplotlib.backends.backend_pdf import PdfPages

    figs: list[Figure] = []
    t2, t3 = tables.table2, tables.table3
    first = [*overview_lines(summary), "", "Total joint-centre error over subjects (mm):", "",
             *_table_lines(t2, "joint", ["total"]), "",
             "Fused minus raw side camera, total joint error (mm; negative: fusion better):", "",
             *_paired_lines(tables.stats)]
    figs += _text_pages("Cohort report", first,
                        head=[f"kinect-eval {summary.get('kinect_eval_version', '')}: "
                              "between-subject statistics (docs/cohort.md)"])
    figs += _text_pages("Segment lengths against the mocap reference (mm)",
                        _agreement_lines(tables.stats))
    figs.append(per_subject_figure(tables.subjects, t2))
    figs.append(bland_altman_figure(tables.subjects))
    figs += _text_pages("Joint-centre error over subjects, per joint (mm)",
                        _table_lines(t2, "joint", None) if not t2.empty else ["(none)"])
    figs += _text_pages("Segment-length error over subjects (mm)",
                        _table_lines(t3, "segment", None) if not t3.empty else ["(none)"])
    appendix = {k: v for k, v in summary.items() if k != "sessions"}
    figs += _text_pages("Appendix: cohort.json (without the per-session block)",
                        flatten_for_text(appendix))
    with mpl.rc_context(_RC), atomic_path(path) as tmp:
        with PdfPages(tmp, metadata=_PDF_META) as pdf:
            for fig in figs:
                pdf.savefig(fig)
