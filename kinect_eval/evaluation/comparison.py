"""The reproduced Tables 2 and 3 beside the published ones, and the helpers the report shares.

Input tables are the pipeline's tidy DataFrames (one row per cell):

- ``table2``: ``sensor_model, source ("raw"|"fusion"), placement_deg (raw rows; NaN for fusion
  and pooled rows), variant ("" or NaN for raw rows, "all" for pooled raw rows, the fusion
  variant name otherwise), joint, mean_mm, sd_mm, n_frames``;
- ``table3``: the same with ``segment`` in place of ``joint`` (plus ``length_sd_mm``);
- ``improvements``: ``sensor_model, variant, placement_deg, raw_total_mm, fused_total_mm,
  improvement_pct``.

A *column* of a table is named as in :mod:`kinect_eval.evaluation.published`: ``raw_0``,
``raw_m80``,
``raw_p80`` (one raw placement), ``raw`` (raw pooled over placements), ``fusion_<variant>``.
Everything here is pure (no files, no plotting).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import pandas as pd

from kinect_eval.errors import KinectEvalError
from kinect_eval.evaluation.published import Published, placement_column, side_key
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS, SENSOR_MODELS

__all__ = ["FACING_COLUMNS", "LOST", "MODEL_LABELS", "Provenance", "Stat", "VARIANT_LABELS",
    "best_columns", "cell_map", "column_id", "column_label", "column_order_key",
    "comparison_markdown", "fmt_cell", "is_fitted_column", "model_order", "multiseed_markdown",
    "ordered_columns", "pool_stats", "pooled_raw", "row_label", "status_label"]

#: One reproduced cell: mean and SD (mm) and the number of frames behind it (NaN if unknown).
Stat = tuple[float, float, float]

MODEL_LABELS: dict[str, str] = {"kinect2": "Kinect 2", "azure_kinect": "Kinect 3 (Azure)"}
VARIANT_LABELS: dict[str, str] = {"H": "Fusion H", "noH": "Fusion !H"}
#: Columns excluded from the paper's bold rule: the facing camera.
FACING_COLUMNS: frozenset[str] = frozenset({"raw_0"})


# --------------------------------------------------------------------------- columns and labels


def _is_blank(v: object) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v)) or str(v).strip() == ""


def column_id(source: str, placement_deg: object, variant: object) -> str:
    """The column a tidy row belongs to (``raw_m80``, ``raw``, ``fusion_H``, ...)."""
    if source == "raw":
        if _is_blank(placement_deg) or (not _is_blank(variant) and str(variant) == "all"):
            return "raw"
        return placement_column(float(placement_deg))  # type: ignore[arg-type]
    if source == "fusion":
        if _is_blank(variant):
            raise KinectEvalError("a fusion row of the results table has no variant")
        return f"fusion_{variant}"
    raise KinectEvalError(f"unknown source {source!r} in the results table (raw or fusion)")


def _placement_of(col: str) -> float | None:
    if not col.startswith("raw_"):
        return None
    key = col.removeprefix("raw_")
    if key == "0":
        return 0.0
    return (-1.0 if key[0] == "m" else 1.0) * float(key[1:])


def column_label(col: str) -> str:
    """Human label of a column: ``0°``, ``−80°``, ``+80°``, ``raw (all)``, ``Fusion !H``..."""
    if col == "raw":
        return "raw (all)"
    p = _placement_of(col)
    if p is not None:
        if p == 0:
            return "0°"
        return f"{'−' if p < 0 else '+'}{abs(p):g}°"
    v = col.removeprefix("fusion_")
    return VARIANT_LABELS.get(v, f"Fusion {v}")


def row_label(name: str) -> str:
    """``elbow_l -> "Elbow L"``, ``upper_arm_r -> "Upper Arm R"``, ``total -> "Total"``."""
    parts = name.split("_")
    if parts[-1] in ("l", "r"):
        return " ".join(p.capitalize() for p in parts[:-1]) + " " + parts[-1].upper()
    return " ".join(p.capitalize() for p in parts)


def column_order_key(col: str) -> tuple[int, float, str]:
    """Paper order: raw 0°, −80°, +80° (other placements by |angle|), pooled raw, H, !H, others."""
    p = _placement_of(col)
    if p is not None:
        return (0, abs(p) + (0.0 if p <= 0 else 0.5), col)
    if col == "raw":
        return (1, 0.0, col)
    v = col.removeprefix("fusion_")
    return (2, float({"H": 0, "noH": 1}.get(v, 2)), v)


def ordered_columns(cols: Iterable[str]) -> list[str]:
    return sorted(set(cols), key=column_order_key)


def is_fitted_column(col: str) -> bool:
    """Raw columns are the ones the simulator's sensor models were fitted to."""
    return col == "raw" or col.startswith("raw_")


# --------------------------------------------------------------------------- cells


def pool_stats(stats: Iterable[Stat]) -> Stat:
    """Pool cells of the same quantity: frame-weighted mean, SD by the law of total variance.

    ``stats`` are ``(mean, sd, n)`` with SDs over frames (ddof=0); cells without a finite
    positive ``n`` get weight 1 when no cell has one. NaN cells are skipped.
    """
    cells = [s for s in stats if math.isfinite(s[0]) and math.isfinite(s[1])]
    if not cells:
        return (math.nan, math.nan, 0.0)
    ns = [s[2] for s in cells]
    if all(math.isfinite(n) and n > 0 for n in ns):
        w = ns
    else:
        w = [1.0] * len(cells)
    tw = float(sum(w))
    mean = sum(wi * m for wi, (m, _, _) in zip(w, cells, strict=True)) / tw
    second = sum(wi * (sd * sd + m * m) for wi, (m, sd, _) in zip(w, cells, strict=True)) / tw
    sd = math.sqrt(max(second - mean * mean, 0.0))
    n_total = float(sum(n for n in ns if math.isfinite(n)))
    return (mean, sd, n_total)


_REQUIRED = ("sensor_model", "source", "placement_deg", "variant", "mean_mm", "sd_mm")


def cell_map(
    df: pd.DataFrame, row_col: str, value_col: str = "mean_mm", sd_col: str | None = "sd_mm"
) -> dict[str, dict[str, dict[str, Stat]]]:
    """``{model: {column: {row: (value, sd, n)}}}`` of a tidy results table.

    ``row_col`` is ``"joint"`` (Table 2) or ``"segment"`` (Table 3). Several rows of one cell
    (for example two cameras of one model at one placement) are pooled by :func:`pool_stats`.
    ``value_col`` selects another value column (e.g. ``length_sd_mm``, with ``sd_col=None``:
    SDs are then NaN and duplicates are averaged, frame-weighted).
    """
    need = [*_REQUIRED[:4], row_col, value_col] + ([sd_col] if sd_col else [])
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise KinectEvalError(f"results table lacks column(s) {', '.join(missing)}")
    groups: dict[tuple[str, str, str], list[Stat]] = {}
    has_n = "n_frames" in df.columns
    for rec in df.to_dict("records"):
        model = str(rec["sensor_model"])
        col = column_id(str(rec["source"]), rec["placement_deg"], rec["variant"])
        n = float(rec["n_frames"]) if has_n and not _is_blank(rec["n_frames"]) else math.nan
        sd = float(rec[sd_col]) if sd_col else 0.0
        groups.setdefault((model, col, str(rec[row_col])), []).append(
            (float(rec[value_col]), sd, n)
        )
    out: dict[str, dict[str, dict[str, Stat]]] = {}
    for (model, col, row), stats in groups.items():
        cell = stats[0] if len(stats) == 1 else pool_stats(stats)
        if not sd_col:
            if len(stats) > 1:
                ok = [s for s in stats if math.isfinite(s[0])]
                w = [s[2] if math.isfinite(s[2]) and s[2] > 0 else 1.0 for s in ok]
                m = sum(wi * s[0] for wi, s in zip(w, ok, strict=True)) / sum(w) if ok else math.nan
                cell = (m, math.nan, cell[2])
            else:
                cell = (cell[0], math.nan, cell[2])
        out.setdefault(model, {}).setdefault(col, {})[row] = cell
    return out


def pooled_raw(cols: Mapping[str, Mapping[str, Stat]]) -> dict[str, Stat] | None:
    """Table 3's raw column (pooled over placements) from per-placement columns, or None."""
    raw_cols = [c for c in cols if c.startswith("raw_")]
    if not raw_cols:
        return None
    rows = {r for c in raw_cols for r in cols[c]}
    return {r: pool_stats(cols[c][r] for c in raw_cols if r in cols[c]) for r in rows}


def best_columns(
    values: Mapping[str, float],
    *,
    exclude: Iterable[str] = FACING_COLUMNS,
    decimals: int = 0,
) -> frozenset[str]:
    """The paper's bold rule for one row: the column(s) of smallest error.

    ``values`` maps column -> mean error; columns in ``exclude`` (the facing camera) and
    non-finite values never win; values are compared as displayed (rounded to ``decimals``),
    so displayed ties are all bold, as in the paper's Table 2 (Kinect 3 Hip L).
    """
    ex = set(exclude)
    cand = {c: round(v, decimals) for c, v in values.items()
            if c not in ex and v is not None and math.isfinite(v)}
    if not cand:
        return frozenset()
    best = min(cand.values())
    return frozenset(c for c, v in cand.items() if v == best)


def model_order(models: Iterable[str]) -> list[str]:
    ms = set(models)
    return [m for m in SENSOR_MODELS if m in ms] + sorted(ms - set(SENSOR_MODELS))


def fmt_cell(mean: float, sd: float, decimals: int = 0) -> str:
    """``"104 ± 50"``; an en dash when the mean is not finite."""
    if not math.isfinite(mean):
        return "–"
    if not math.isfinite(sd):
        return f"{mean:.{decimals}f}"
    return f"{mean:.{decimals}f} ± {sd:.{decimals}f}"


# --------------------------------------------------------------------------- comparison


LOST = "n/a (lost in extraction)"


@dataclass(frozen=True)
class _Diff:
    table: str
    model: str
    column: str
    row: str
    fitted: bool
    d_mean: float
    d_sd: float
    reproduced: str
    published: str


def _fmt_pub(cell: tuple[float, float]) -> str:
    return f"{cell[0]:g} ± {cell[1]:g}"


def _signed(x: float) -> str:
    return f"{x:+.1f}" if math.isfinite(x) else "–"


@dataclass(frozen=True)
class Provenance:
    """What the reproduced numbers were fitted and tuned on (labels of comparison.md).

    ``seed``: the simulated session reported; ``fit_seed``: the seed the sensor models were
    fitted on (to the raw columns); ``tuning_seeds``: the seeds the fusion settings were chosen
    on by looking at fused results (the protocol's ``[fusion.tuning] seeds``);
    ``tuned_parameters``: those settings."""

    seed: int
    fit_seed: int = 0
    tuning_seeds: tuple[int, ...] = ()
    tuned_parameters: tuple[str, ...] = ()

    @property
    def fused_tuned(self) -> bool:
        return self.seed in self.tuning_seeds


def status_label(fitted: bool, prov: Provenance | None = None) -> tuple[str, str]:
    """``(short, long)`` label of a column: FITTED, TUNED or PREDICTION."""
    if fitted:
        if prov is None:
            return "FITTED", ("FITTED (raw: the simulator's sensor models were fitted to this "
                              "column)")
        on = ("on this seed" if prov.seed == prov.fit_seed else
              f"on seed {prov.fit_seed}; this is seed {prov.seed}, a new draw of the same models")
        return "FITTED", (f"FITTED (raw: the simulator's sensor models were fitted to this "
                          f"column, {on})")
    if prov is None:
        return "PREDICTION", "PREDICTION (fused: nothing was fitted to this column)"
    seeds = ", ".join(map(str, prov.tuning_seeds)) or "none"
    if prov.fused_tuned:
        return "TUNED", (f"TUNED (fused: the fusion settings were chosen on this seed; tuning "
                         f"seeds {seeds})")
    return "PREDICTION", (f"PREDICTION (fused: neither fitted nor tuned on seed {prov.seed}; "
                          f"the fusion settings were tuned on seed(s) {seeds})")


def _column_section(
    table: str,
    model: str,
    col: str,
    rows: tuple[str, ...],
    repro: Mapping[str, Stat] | None,
    pub_cell: Mapping[str, tuple[float, float] | None],
    diffs: list[_Diff],
    note: str = "",
    prov: Provenance | None = None,
) -> list[str]:
    fitted = is_fitted_column(col)
    status = status_label(fitted, prov)[1]
    lines = [f"### {MODEL_LABELS.get(model, model)}, {column_label(col)}: {status}", ""]
    n_lost = sum(1 for r in rows if pub_cell.get(r) is None)
    if n_lost:
        note = (note + " " if note else "") + (
            f"The paper lost {n_lost} of these {len(rows)} cells in text extraction; only the "
            "cells with a published value are compared.")
    if note:
        lines += [note, ""]
    name = "Joint" if table == "table2" else "Segment"
    lines += [f"| {name} | Reproduced | Published | Δ mean | Δ SD |",
              "|---|---:|---:|---:|---:|"]
    for r in rows:
        rep = (repro or {}).get(r)
        rep_s = fmt_cell(rep[0], rep[1], 1) if rep else "not reproduced"
        pub = pub_cell.get(r)
        if pub is None:
            lines.append(f"| {row_label(r)} | {rep_s} | {LOST} | – | – |")
            continue
        if rep is None or not math.isfinite(rep[0]):
            lines.append(f"| {row_label(r)} | {rep_s} | {_fmt_pub(pub)} | – | – |")
            continue
        dm, ds = rep[0] - pub[0], rep[1] - pub[1]
        diffs.append(_Diff(table, model, col, r, fitted, dm, ds, rep_s, _fmt_pub(pub)))
        lines.append(f"| {row_label(r)} | {rep_s} | {_fmt_pub(pub)} | {_signed(dm)} | "
                     f"{_signed(ds)} |")
    return lines + [""]


def _table_sections(
    table: str,
    cells: dict[str, dict[str, dict[str, Stat]]],
    published: Published,
    rows: tuple[str, ...],
    diffs: list[_Diff],
    extra: list[tuple[str, str, Mapping[str, Stat]]],
    prov: Provenance | None = None,
) -> list[str]:
    lines: list[str] = []
    lookup = published.table2 if table == "table2" else published.table3
    pub_cols = published.table2_columns if table == "table2" else published.table3_columns
    for model in model_order([*published.sensor_models, *cells]):
        repro_cols = cells.get(model, {})
        pcols = pub_cols(model)
        for col in ordered_columns(pcols):
            repro = repro_cols.get(col)
            note = ""
            if table == "table3" and col == "raw" and repro is None:
                repro = pooled_raw(repro_cols)
                if repro is not None:
                    note = ("Raw cells pooled here over the raw placements (frame-weighted), as "
                            "the paper pools raw data of all placements.")
            pub_cell = {r: lookup(model, col, r) for r in rows}
            lines += _column_section(table, model, col, rows, repro, pub_cell, diffs, note,
                                     prov)
        for col in ordered_columns(repro_cols):
            if col not in pcols:
                extra.append((model, col, repro_cols[col]))
    return lines


def _mad(vals: list[float]) -> str:
    return f"{sum(abs(v) for v in vals) / len(vals):.1f} mm" if vals else "–"


def comparison_markdown(
    table2: pd.DataFrame,
    table3: pd.DataFrame,
    improvements: pd.DataFrame,
    published: Published,
    provenance: Provenance | None = None,
) -> str:
    """Markdown placing every reproduced cell of Tables 2 and 3 beside the published one.

    Differences are reproduced − published (mm; percentage points for improvements). Raw
    columns are marked FITTED, fused columns PREDICTION; cells the paper lost are marked
    ``n/a (lost in extraction)``. Ends with the improvements and the variants the paper
    does not have. Pure: returns the text.
    """
    diffs: list[_Diff] = []
    extra2: list[tuple[str, str, Mapping[str, Stat]]] = []
    extra3: list[tuple[str, str, Mapping[str, Stat]]] = []
    t2 = cell_map(table2, "joint")
    t3 = cell_map(table3, "segment")
    prov = provenance
    body2 = _table_sections("table2", t2, published, (*RETAINED_JOINTS, "total"), diffs, extra2,
                            prov)
    body3 = _table_sections("table3", t3, published, (*SEGMENTS, "total"), diffs, extra3,
                            prov)
    impr_lines, impr_facts = _improvements_section(improvements, published)

    out = [f"# Reproduction of {published.name}: reproduced cells beside the published ones", ""]
    if published.citation:
        out += [f"Paper: {' '.join(published.citation.split())}", ""]
    fused_short = status_label(False, prov)[0]
    out += [
        "Every difference is **reproduced − published** (mm for Tables 2 and 3, percentage "
        "points for the improvements).",
        "",
        *([f"- Simulated session: **seed {prov.seed}**. Sensor models fitted on seed "
           f"{prov.fit_seed}; fusion settings tuned on seed(s) "
           f"{', '.join(map(str, prov.tuning_seeds)) or 'none'} "
           f"({', '.join(prov.tuned_parameters) or 'nothing recorded'}; the protocol's "
           "[fusion.tuning])."] if prov else []),
        "- **FITTED** columns: the raw columns (Table 2: 0°, −80°, +80°; Table 3: raw). The "
        "simulator's sensor models were fitted to them"
        + (f" (on seed {prov.fit_seed})" if prov else "") + ", so their agreement shows the "
        "fit, not a finding.",
        ("- **TUNED** columns: the fused columns (Fusion H, Fusion !H). The fusion settings "
         "were chosen by looking at fused results of this very seed: the agreement is not a "
         "prediction." if fused_short == "TUNED" else
         "- **PREDICTION** columns: the fused columns (Fusion H, Fusion !H). Nothing was fitted "
         "to them" + (f" and nothing was tuned on seed {prov.seed}" if prov else "")
         + "; they are what the reproduction predicts."),
        f"- `{LOST}`: the paper's Table 2 lost this cell in text extraction (Kinect 2 per-joint "
        "0° cells); see docs/published-numbers.md for how the table was read.",
        "",
        "## Summary",
        "",
    ]
    out += _summary_lines(diffs, impr_facts, t2, published, fused_short)
    out += ["", "Totals (the `total` rows):", "",
            "| Table | Sensor | Column | Status | Reproduced | Published | Δ mean | Δ SD |",
            "|---|---|---|---|---:|---:|---:|---:|"]
    for d in diffs:
        if d.row != "total":
            continue
        out.append(f"| {d.table[-1]} | {MODEL_LABELS.get(d.model, d.model)} | "
                   f"{column_label(d.column)} | {status_label(d.fitted, prov)[0]} | "
                   f"{d.reproduced} | {d.published} | {_signed(d.d_mean)} | "
                   f"{_signed(d.d_sd)} |")
    out += ["", "## Table 2: joint-centre position error [mm]", "", *body2]
    out += ["## Table 3: segment-length absolute error [mm]", "", *body3]
    out += ["## Improvements of the fused total over each raw side camera [%]", "", *impr_lines]
    if extra2 or extra3:
        out += ["## Reproduced columns the paper does not have", "",
                "| Table | Sensor | Column | Total (reproduced) |", "|---|---|---|---:|"]
        for tab, extra in (("2", extra2), ("3", extra3)):
            for model, col, cells in extra:
                tot = cells.get("total")
                tot_s = fmt_cell(tot[0], tot[1], 1) if tot else "–"
                out.append(f"| {tab} | {MODEL_LABELS.get(model, model)} | "
                           f"{column_label(col)} | {tot_s} |")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


@dataclass(frozen=True)
class _ImprFact:
    model: str
    variant: str
    side: str
    reproduced: float
    published: float | None


def _improvements_section(
    improvements: pd.DataFrame, published: Published
) -> tuple[list[str], list[_ImprFact]]:
    need = ("sensor_model", "variant", "placement_deg", "raw_total_mm", "fused_total_mm",
            "improvement_pct")
    missing = [c for c in need if c not in improvements.columns]
    if missing:
        raise KinectEvalError(f"improvements table lacks column(s) {', '.join(missing)}")
    repro: dict[tuple[str, str, str], tuple[float, float, float]] = {}
    for rec in improvements.to_dict("records"):
        if _is_blank(rec["placement_deg"]):
            continue
        key = (str(rec["sensor_model"]), str(rec["variant"]), side_key(float(rec["placement_deg"])))
        repro[key] = (float(rec["raw_total_mm"]), float(rec["fused_total_mm"]),
                      float(rec["improvement_pct"]))
    pub_keys = [(m, v, s) for m in published.sensor_models for v in published.impr.get(m, {})
                for s in ("m80", "p80") if published.improvement(m, v, s) is not None]
    keys = list(dict.fromkeys(pub_keys))
    keys += sorted(k for k in repro if k not in keys)
    keys.sort(key=lambda k: (model_order([k[0], *SENSOR_MODELS]).index(k[0]),
                             column_order_key(f"fusion_{k[1]}"),
                             column_order_key(f"raw_{k[2]}")))
    lines = ["| Sensor | Fusion | Raw camera | Raw total | Fused total | Reproduced | "
             "Published | Δ |", "|---|---|---|---:|---:|---:|---:|---:|"]
    facts: list[_ImprFact] = []
    for model, variant, side in keys:
        pub = published.improvement(model, variant, side)
        rep = repro.get((model, variant, side))
        pub_s = f"{pub:.1f} %" if pub is not None else "not in the paper"
        cam = column_label(f"raw_{side}")
        head = f"| {MODEL_LABELS.get(model, model)} | {column_label('fusion_' + variant)} | {cam} |"
        if rep is None:
            lines.append(f"{head} – | – | not reproduced | {pub_s} | – |")
            continue
        d = _signed(rep[2] - pub) if pub is not None else "–"
        lines.append(f"{head} {rep[0]:.1f} | {rep[1]:.1f} | {rep[2]:.1f} % | {pub_s} | {d} |")
        facts.append(_ImprFact(model, variant, side, rep[2], pub))
    return lines + [""], facts


def _summary_lines(
    diffs: list[_Diff],
    facts: list[_ImprFact],
    t2: dict[str, dict[str, dict[str, Stat]]],
    published: Published,
    fused_label: str = "PREDICTION",
) -> list[str]:
    lines: list[str] = []
    word = "TUNED" if fused_label == "TUNED" else "PREDICTED"
    short = "tuned" if fused_label == "TUNED" else "predicted"
    for table, title in (("table2", "Table 2 (joint errors)"), ("table3", "Table 3 (segments)")):
        fit = [d for d in diffs if d.table == table and d.fitted]
        pred = [d for d in diffs if d.table == table and not d.fitted]
        lines.append(
            f"- {title}: mean absolute difference of the means, FITTED cells "
            f"{_mad([d.d_mean for d in fit])} over {len(fit)} cells, {word} cells "
            f"{_mad([d.d_mean for d in pred])} over {len(pred)} cells (of the SDs: "
            f"{_mad([d.d_sd for d in fit])} fitted, {_mad([d.d_sd for d in pred])} {short})."
        )
    paired = [f for f in facts if f.published is not None]
    if paired:
        pos_pub = sum(1 for f in paired if f.published is not None and f.published > 0)
        pos_rep = [f for f in paired if f.reproduced > 0]
        neg = [f for f in paired if f.reproduced <= 0]
        s = (f"- Does fusion improve each raw side camera? The paper: {pos_pub} of {len(paired)} "
             f"improvements positive. The reproduction: {len(pos_rep)} of {len(paired)}")
        if neg:
            s += " (not for: " + ", ".join(
                f"{MODEL_LABELS.get(f.model, f.model)} {column_label('fusion_' + f.variant)} vs "
                f"{column_label('raw_' + f.side)} ({f.reproduced:.1f} %)" for f in neg) + ")"
        lines.append(s + ".")
    for model in model_order(t2):
        cols = t2.get(model, {})
        h, n = cols.get("fusion_H", {}).get("total"), cols.get("fusion_noH", {}).get("total")
        ph, pn = (published.table2(model, "fusion_H", "total"),
                  published.table2(model, "fusion_noH", "total"))
        if h and n and ph and pn:
            better = "Fusion H" if h[0] < n[0] else "Fusion !H"
            pbetter = "Fusion H" if ph[0] < pn[0] else "Fusion !H"
            agree = "as in the paper" if better == pbetter else f"the paper found {pbetter}"
            lines.append(
                f"- {MODEL_LABELS.get(model, model)}: the better fusion is {better} "
                f"({h[0]:.1f} vs {n[0]:.1f} mm total; {agree}: {ph[0]:g} vs {pn[0]:g} mm)."
            )
    return lines


def _published_value(published: Published, quantity: str, model: str, column: str
                     ) -> float | None:
    if quantity == "improvement_pct":
        fused, _, cam = column.partition(" vs ")
        return published.improvement(model, fused.removeprefix("fusion_"),
                                     cam.removeprefix("raw_"))
    cell = (published.table2 if quantity == "table2_total_mm" else published.table3)(
        model, column, "total")
    return None if cell is None else float(cell[0])


def multiseed_markdown(ms: pd.DataFrame, published: Published,
                       provenance: Provenance | None = None) -> str:
    """The multi-seed section of comparison.md: mean, min and max over the evaluation seeds of
    every total and every improvement, beside the paper's value and the label of the column."""
    if ms.empty:
        return ""
    seeds = ms["seeds"].iloc[0]
    tuned = ", ".join(map(str, provenance.tuning_seeds)) if provenance else "?"
    lines = ["## Over several evaluation seeds", "",
             f"Seeds {seeds.replace(';', ', ')}: each a new simulated session of the same "
             f"protocol (subject, timing, camera poses, bias directions); none was used to fit "
             f"the sensor models (seed {provenance.fit_seed if provenance else '?'}) or to "
             f"tune the fusion settings (seed(s) {tuned}). A claim that holds on one seed "
             "and not on the others below is a property of that seed.", "",
             "| Quantity | Sensor | Column | Label | Mean | Min | Max | Paper |",
             "|---|---|---|---|---:|---:|---:|---:|"]
    names = {"table2_total_mm": "Table 2 total [mm]", "table3_total_mm": "Table 3 total [mm]",
             "improvement_pct": "Improvement [%]"}
    for _, r in ms.iterrows():
        col = str(r["column"])
        q = str(r["quantity"])
        if q == "improvement_pct":
            fused, _, cam = col.partition(" vs ")
            label_col = f"{column_label(fused)} vs {column_label(cam)}"
            fitted = False
        else:
            label_col = column_label(col)
            fitted = is_fitted_column(col)
        pub = _published_value(published, q, str(r["sensor_model"]), col)
        lines.append(
            f"| {names.get(q, q)} | {MODEL_LABELS.get(str(r['sensor_model']), r['sensor_model'])}"
            f" | {label_col} | {status_label(fitted, None)[0]} | {float(r['mean']):.1f} | "
            f"{float(r['min']):.1f} | {float(r['max']):.1f} | "
            f"{'–' if pub is None else f'{pub:g}'} |")
    return "\n".join(lines) + "\n"
