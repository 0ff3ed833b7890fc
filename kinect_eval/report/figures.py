"""Figures and the PDF report. The only module that imports matplotlib (lazily, Agg backend).

Inputs are the pipeline's tidy tables (see :mod:`kinect_eval.evaluation.comparison` for their
columns)
and, for Fig. 4, a long DataFrame of segment-length samples with columns ``sensor_model``,
``series`` (``"raw"`` or a fusion variant name), ``segment``, ``length_m``.
Every file is written whole or not at all (:func:`kinect_eval.io.atomic.atomic_path`).
PDFs carry no creation date, so the same inputs give the same bytes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from kinect_eval.errors import InputFileError, KinectEvalError
from kinect_eval.evaluation.comparison import (
    FACING_COLUMNS,
    MODEL_LABELS,
    Stat,
    best_columns,
    cell_map,
    column_label,
    fmt_cell,
    model_order,
    ordered_columns,
    row_label,
)
from kinect_eval.evaluation.published import side_key
from kinect_eval.io.atomic import atomic_path
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS, SENSOR_MODELS

__all__ = ["A4_LANDSCAPE", "FIG4_TITLE", "LENGTH_SD_CAPTION", "MODEL_HUES", "PAPER_COLOURS",
           "TABLE2_CAPTION", "TABLE3_CAPTION", "TABLE4_CAPTION", "angle_curves_figure",
           "angle_label", "conclusion_sentences", "consistency_lines", "figure4",
           "figure4_segment_lengths", "flatten_for_text", "header_label", "improvements_rows",
           "joint_error_bars", "joint_errors_figure", "overview_lines", "paper_table3_columns",
           "paper_table_pages", "robustness_rows", "series_colour", "swap_counts",
           "save_angle_curves", "table4_figures", "table4_pages", "write_angle_curves",
           "write_report_pdf",
           "totals_rows", "trunk_rows", "trunk_summary_line", "write_report_pdf",
           "write_robustness_pdf"]

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from kinect_eval.results import TrialResult

A4_LANDSCAPE = (11.69, 8.27)
#: The paper's Fig. 4 colours: (sensor model, series) -> colour.
PAPER_COLOURS: dict[tuple[str, str], str] = {
    ("kinect2", "raw"): "#8b0000",        # dark red
    ("kinect2", "H"): "#ff8c00",          # orange
    ("kinect2", "noH"): "#ffd700",        # yellow
    ("azure_kinect", "raw"): "#1f3fbf",   # blue
    ("azure_kinect", "H"): "#87cefa",     # light blue
    ("azure_kinect", "noH"): "#008080",   # teal
}
#: Hue of each sensor model for the variants outside the paper's (shaded lighter in turn).
MODEL_HUES: dict[str, str] = {"kinect2": "#a0522d", "azure_kinect": "#3a6fb0"}
_OTHER_HUE = "#555555"
_RC = {"pdf.fonttype": 42, "ps.fonttype": 42, "font.family": "DejaVu Sans",
       "svg.hashsalt": "kinect-eval"}
_PDF_META = {"CreationDate": None, "Creator": "kinect-eval", "Producer": "kinect-eval"}


def _mpl() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    return matplotlib


def _new_figure(size: tuple[float, float] = A4_LANDSCAPE) -> Figure:
    _mpl()
    from matplotlib.figure import Figure

    return Figure(figsize=size)


def _save_pdf_png(fig: Figure, pdf_path: str | Path, png_path: str | Path) -> None:
    mpl = _mpl()
    with mpl.rc_context(_RC):
        with atomic_path(pdf_path) as tmp:
            fig.savefig(tmp, format="pdf", metadata=_PDF_META)
        with atomic_path(png_path) as tmp:
            fig.savefig(tmp, format="png", dpi=120, metadata={"Software": None})


def series_colour(model: str, series: str, others: Sequence[str] = ()) -> str:
    """Fig. 4 colour of a series: the paper's colours for raw, H and noH; the other variants
    get shades of the sensor model's hue (:data:`MODEL_HUES`: sienna for Kinect 2, steel blue
    for Azure Kinect), lighter in ``others`` order, so a colour tells the sensor and a shade the
    variant."""
    c = PAPER_COLOURS.get((model, series))
    if c is not None:
        return c
    mpl = _mpl()
    idx = list(others).index(series) if series in others else 0
    n = max(len(others), 1)
    rgb = np.array(mpl.colors.to_rgb(MODEL_HUES.get(model, _OTHER_HUE)))
    frac = 0.6 * idx / max(n - 1, 1) if n > 1 else 0.0
    return str(mpl.colors.to_hex(rgb + (1.0 - rgb) * frac))


def _series_label(series: str) -> str:
    return "raw" if series == "raw" else column_label(f"fusion_{series}")


def _series_order(series: Sequence[str]) -> list[str]:
    known = [s for s in ("raw", "H", "noH") if s in series]
    return known + sorted(set(series) - set(known))


# --------------------------------------------------------------------------- figures


FIG4_TITLE = ("Segment lengths of the Kinect skeletons, raw and fused, against the "
              "motion-capture reference (all trials)")


def figure4_segment_lengths(
    lengths_df: pd.DataFrame, pdf_path: str | Path, png_path: str | Path
) -> None:
    """Fig. 4 (:func:`figure4`) written as a PDF (vector) and a PNG."""
    _save_pdf_png(figure4(lengths_df), pdf_path, png_path)


def figure4(lengths_df: pd.DataFrame) -> Figure:
    """Fig. 4: boxplots of the 14 segment lengths [m], raw against filtered, per Kinect.

    One panel per segment; in each, one box per (sensor model, series): the paper's colours for
    raw, H and noH, shades of the sensor's hue for other variants. Rows with ``sensor_model``
    ``"mocap"`` (series ``"reference"``) are the reference: their median is drawn as a black
    dashed line across the panel and written in mm under the panel's title. Whiskers span
    1.5 IQR; outliers are not drawn (the figure stays vector and light).
    """
    need = ("sensor_model", "series", "segment", "length_m")
    missing = [c for c in need if c not in lengths_df.columns]
    if missing:
        raise KinectEvalError(f"segment-length samples lack column(s) {', '.join(missing)}")
    # Codes and views, no copy of the table: a long recording has millions of samples.
    model_code, model_names = _codes(lengths_df["sensor_model"])
    series_code, series_names = _codes(lengths_df["series"])
    seg_code, seg_names = _codes(lengths_df["segment"])
    values = lengths_df["length_m"].to_numpy()
    if values.dtype.kind != "f":
        values = values.astype(float)
    finite = np.isfinite(values)
    ref_m = model_names.index("mocap") if "mocap" in model_names else -2
    is_ref = model_code == ref_m
    ref_median: dict[str, float] = {}
    for g, name in enumerate(seg_names):
        v = values[is_ref & finite & (seg_code == g)]
        if v.size:
            ref_median[name] = float(np.median(v.astype(float)))
    keep = finite & ~is_ref & (model_code >= 0) & (series_code >= 0) & (seg_code >= 0)
    present_models = np.unique(model_code[keep])
    models = model_order([model_names[k] for k in present_models])
    boxes: list[tuple[str, str]] = []
    for m in models:
        in_m = keep & (model_code == model_names.index(m))
        ser = [series_names[k] for k in np.unique(series_code[in_m])]
        boxes += [(m, s) for s in _series_order(ser)]
    others = sorted({s for _, s in boxes if s not in ("raw", "H", "noH")})
    present = {seg_names[k] for k in np.unique(seg_code[keep])}
    segs = [s for s in SEGMENTS if s in present]
    segs += sorted(present - set(segs))

    def panel(seg: str) -> list[np.ndarray]:
        """The samples of each box of one segment's panel, in ``boxes`` order."""
        rows = np.flatnonzero(keep & (seg_code == seg_names.index(seg)))
        mc, sc, v = model_code[rows], series_code[rows], values[rows].astype(float)
        return [v[(mc == model_names.index(m)) & (sc == series_names.index(s))]
                for m, s in boxes]

    fig = _new_figure((16.0, 8.0))
    if not segs or not boxes:
        fig.text(0.5, 0.5, "no segment-length samples", ha="center", va="center")
    else:
        ncol = 7
        nrow = max(1, math.ceil(len(segs) / ncol))
        for i, seg in enumerate(segs):
            ax = fig.add_subplot(nrow, ncol, i + 1)
            data = panel(seg)
            pos = [j for j, d in enumerate(data) if d.size]
            if pos:
                bp = ax.boxplot([data[j] for j in pos], positions=pos, widths=0.7,
                                patch_artist=True, showfliers=False,
                                medianprops={"color": "black", "linewidth": 1.0})
                for patch, j in zip(bp["boxes"], pos, strict=True):
                    m, s = boxes[j]
                    patch.set_facecolor(series_colour(m, s, others))
                    patch.set_linewidth(0.5)
                ends = np.concatenate([w.get_ydata() for w in bp["whiskers"]])
                lo, hi = float(np.min(ends)), float(np.max(ends))
                if seg in ref_median:
                    lo, hi = min(lo, ref_median[seg]), max(hi, ref_median[seg])
                span = max(hi - lo, 1e-3)
                ax.set_ylim(lo - 0.12 * span, hi + 0.22 * span)
            if seg in ref_median:
                ax.axhline(ref_median[seg], color="black", linestyle="--", linewidth=0.9)
            ax.set_xlim(-0.6, len(boxes) - 0.4)
            ax.set_xticks([])
            ref_txt = (f"\nreference {1000 * ref_median[seg]:.0f} mm" if seg in ref_median
                       else "")
            ax.set_title(row_label(seg) + ref_txt, fontsize=9)
            ax.tick_params(labelsize=7)
            if i % ncol == 0:
                ax.set_ylabel("length [m]", fontsize=8)
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        handles: list[Any] = [Patch(facecolor=series_colour(m, s, others), edgecolor="black",
                                    label=f"{MODEL_LABELS.get(m, m)}: {_series_label(s)}")
                              for m, s in boxes]
        if ref_median:
            handles.append(Line2D([0], [0], color="black", linestyle="--",
                                  label="reference (mocap), median"))
        fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), fontsize=8,
                   frameon=False)
        fig.suptitle(FIG4_TITLE, fontsize=13)
        fig.text(0.5, 0.925, "Boxes: quartiles and median over all analysed frames; whiskers "
                 "1.5 IQR, outliers not drawn; dashed: the reference length (median).",
                 ha="center", fontsize=8)
        fig.subplots_adjust(left=0.05, right=0.99, top=0.87, bottom=0.14, wspace=0.45,
                            hspace=0.3)
    return fig


def _codes(column: pd.Series) -> tuple[np.ndarray, list[str]]:
    """``(N,)`` integer codes of a column and the labels they index (-1: missing). A
    categorical column gives its own codes (no copy); any other is factorised."""
    if isinstance(column.dtype, pd.CategoricalDtype):
        return (np.asarray(column.cat.codes.to_numpy()),
                [str(c) for c in column.cat.categories])
    codes, uniques = pd.factorize(column.astype(str))
    return np.asarray(codes), [str(u) for u in uniques]


def _column_colour(model: str, col: str, cols: Sequence[str]) -> str:
    if col.startswith("fusion_"):
        v = col.removeprefix("fusion_")
        others = [c.removeprefix("fusion_") for c in cols
                  if c.startswith("fusion_") and c not in ("fusion_H", "fusion_noH")]
        return series_colour(model, v, others)
    raw = [c for c in cols if not c.startswith("fusion_")]
    base = PAPER_COLOURS.get((model, "raw"), "#444444")
    mpl = _mpl()
    rgb = np.array(mpl.colors.to_rgb(base))
    k = raw.index(col) if col in raw else 0
    frac = 0.55 * k / max(len(raw) - 1, 1)  # lighter shades for the later placements
    return str(mpl.colors.to_hex(rgb + (1.0 - rgb) * frac))


def joint_error_bars(table2: pd.DataFrame, pdf_path: str | Path, png_path: str | Path) -> None:
    """The joint-error figure (:func:`joint_errors_figure`) as a PDF (vector) and a PNG."""
    _save_pdf_png(joint_errors_figure(table2), pdf_path, png_path)


def joint_errors_figure(table2: pd.DataFrame) -> Figure:
    """Error per joint [mm], one panel per sensor model: a bar per column (raw placements and
    fusion variants) with a +1 SD whisker (an error is never negative, so only the upper
    whisker is drawn; the axis always holds its end)."""
    cells = cell_map(table2, "joint")
    models = model_order(cells)
    fig = _new_figure((14.0, 4.2 * max(len(models), 1) + 0.6))
    if not models:
        fig.text(0.5, 0.5, "no joint errors", ha="center", va="center")
    joints = [*RETAINED_JOINTS, "total"]
    for i, model in enumerate(models):
        ax = fig.add_subplot(len(models), 1, i + 1)
        cols = ordered_columns(cells[model])
        width = 0.8 / max(len(cols), 1)
        x = np.arange(len(joints), dtype=float)
        top = 0.0
        for k, col in enumerate(cols):
            vals = [cells[model][col].get(j, (math.nan, math.nan, 0.0)) for j in joints]
            means = np.array([v[0] for v in vals])
            sds = np.nan_to_num(np.array([v[1] for v in vals]))
            ends = means + sds
            if np.isfinite(ends).any():
                top = max(top, float(np.nanmax(ends)))
            ax.bar(x - 0.4 + width * (k + 0.5), means, width,
                   yerr=np.vstack([np.zeros_like(sds), sds]), capsize=1.5,
                   color=_column_colour(model, col, cols), edgecolor="black", linewidth=0.3,
                   error_kw={"elinewidth": 0.6}, label=column_label(col))
        ax.set_xticks(x)
        ax.set_xticklabels([row_label(j) for j in joints], rotation=45, ha="right", fontsize=8)
        ax.set_ylabel("error [mm]")
        ax.set_ylim(0.0, 1.06 * top if top > 0 else 1.0)
        ax.set_xlim(-0.6, len(joints) - 0.4)
        ax.set_title(f"{MODEL_LABELS.get(model, model)}: joint-centre error, mean with a "
                     "+1 SD whisker", fontsize=10, pad=22)
        ax.legend(fontsize=7, ncol=min(len(cols), 8), loc="lower center",
                  bbox_to_anchor=(0.5, 1.0), frameon=False)
        ax.grid(axis="y", linewidth=0.3)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- tables on pages


def _draw_grid(
    fig: Figure,
    *,
    top: float,
    col_x: Sequence[float],
    header_rows: Sequence[Sequence[tuple[str, int]]],
    body: Sequence[Sequence[str]],
    bold: Sequence[Sequence[bool]] | None = None,
    row_h: float = 0.038,
    fontsize: float = 8.0,
) -> float:
    """Draw a grid of text in figure coordinates; returns the y below the last row.

    ``col_x`` are the column left edges plus the right edge (len = n_cols + 1);
    ``header_rows`` are lists of ``(text, span)``; column 0 is left-aligned, others centred.
    """
    y = top
    line = {"color": "black", "linewidth": 0.6}
    fig.add_artist(_line(col_x[0], col_x[-1], y + row_h * 0.5, **line))
    for hr in header_rows:
        n_lines = max((t.count("\n") + 1 for t, _ in hr), default=1)
        extra = row_h * 0.75 * (n_lines - 1)  # a taller row for two-line headers
        yc = y - extra / 2
        c = 0
        for text, span in hr:
            x0, x1 = col_x[c], col_x[c + span]
            gid = f"header:{x0:.6f}:{x1:.6f}"
            if c == 0 and span == 1:
                fig.text(x0 + 0.003, yc, text, fontsize=fontsize, va="center", weight="bold",
                         gid=gid)
            else:
                fig.text((x0 + x1) / 2, yc, text, fontsize=fontsize, va="center", ha="center",
                         weight="bold", gid=gid, linespacing=1.1)
                if span > 1 and text:
                    fig.add_artist(_line(x0 + 0.005, x1 - 0.005, yc - row_h * 0.45, **line))
            c += span
        y -= row_h + extra
    fig.add_artist(_line(col_x[0], col_x[-1], y + row_h * 0.5, **line))
    for r, row in enumerate(body):
        for c, text in enumerate(row):
            w = "bold" if bold is not None and bold[r][c] else "normal"
            if c == 0:
                fig.text(col_x[0] + 0.003, y, text, fontsize=fontsize, va="center", weight=w)
            else:
                fig.text((col_x[c] + col_x[c + 1]) / 2, y, text, fontsize=fontsize,
                         va="center", ha="center", weight=w)
        y -= row_h
    fig.add_artist(_line(col_x[0], col_x[-1], y + row_h * 0.5, **line))
    return y


def _line(x0: float, x1: float, y: float, **kw: Any) -> Any:
    _mpl()
    from matplotlib.lines import Line2D

    return Line2D([x0, x1], [y, y], **kw)


def _col_edges(n: int, first: float = 0.13, left: float = 0.03, right: float = 0.97) -> list[float]:
    w = (right - left - first) / max(n, 1)
    return [left] + [left + first + w * i for i in range(n + 1)]


def header_label(col: str) -> str:
    """A table header that fits its column: fusion variants on two lines (``Fusion`` above the
    variant name, whose options are split at ``_`` onto a second line when long), placements
    as they are."""
    label = column_label(col)
    if not label.startswith("Fusion "):
        return label
    v = label.removeprefix("Fusion ")
    if len(v) > 8 and "_" in v:
        head, _, tail = v.partition("_")
        return f"Fusion {head}\n{tail.replace('_', ' ')}"
    return f"Fusion\n{v}"


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width) or [""]


def paper_table_pages(
    cells: Mapping[str, Mapping[str, Mapping[str, Stat]]],
    rows: Sequence[str],
    *,
    title: str,
    max_columns: int = 11,
) -> list[tuple[str, list[list[str]], list[list[bool]], list[tuple[str, list[str]]]]]:
    """The content of the paper-style table pages (pure, for tests): one page with every sensor
    model side by side when at most ``max_columns`` value columns, else one page per model.

    Returns ``[(page_title, body_rows, bold_mask, groups)]`` with ``groups = [(model, cols)]``;
    body rows start with the row label; bold marks the best of each row per model (the paper's
    rule: smallest mean, the facing camera 0° excluded).
    """
    groups_all = [(m, ordered_columns(cells[m])) for m in model_order(cells)]
    n_all = sum(len(c) for _, c in groups_all)
    pages_groups = [groups_all] if n_all <= max_columns else [[g] for g in groups_all]
    pages = []
    for groups in pages_groups:
        body: list[list[str]] = []
        mask: list[list[bool]] = []
        present = [r for r in rows if any(r in cells[m][c] for m, cols in groups for c in cols)]
        for r in present:
            text = [row_label(r)]
            bold = [False]
            for m, cols in groups:
                vals = {c: cells[m][c][r][0] for c in cols if r in cells[m][c]}
                best = best_columns(vals, exclude=FACING_COLUMNS, decimals=0)
                for c in cols:
                    st = cells[m][c].get(r)
                    text.append(fmt_cell(st[0], st[1], 0) if st else "–")
                    bold.append(c in best)
            body.append(text)
            mask.append(bold)
        only = groups[0][0]
        suffix = "" if len(pages_groups) == 1 else f": {MODEL_LABELS.get(only, only)}"
        pages.append((title + suffix, body, mask, [(m, list(c)) for m, c in groups]))
    return pages


def paper_table3_columns(
    cells: Mapping[str, Mapping[str, Mapping[str, Stat]]],
) -> dict[str, dict[str, Mapping[str, Stat]]]:
    """Table 3 as the paper lays it out: when a sensor model has raw rows pooled over the
    placements (column ``raw``), its per-placement raw columns are left out (they stay in the
    CSV)."""
    out: dict[str, dict[str, Mapping[str, Stat]]] = {}
    for model, cols in cells.items():
        pooled = "raw" in cols
        out[model] = {c: v for c, v in cols.items() if not (pooled and c.startswith("raw_"))}
    return out


def _table_figures(
    pages: list[tuple[str, list[list[str]], list[list[bool]], list[tuple[str, list[str]]]]],
    caption: str,
    first_header: str,
) -> list[Figure]:
    figs = []
    for page_title, body, mask, groups in pages:
        fig = _new_figure()
        fig.text(0.03, 0.95, page_title, fontsize=13, weight="bold")
        y = 0.91
        for ln in _wrap(caption, 170):
            fig.text(0.03, y, ln, fontsize=8)
            y -= 0.022
        ncols = sum(len(c) for _, c in groups)
        edges = _col_edges(ncols)
        header1 = [("", 1)] + [(MODEL_LABELS.get(m, m), len(c)) for m, c in groups]
        header2 = [(first_header, 1)] + [(header_label(c), 1) for _, cs in groups for c in cs]
        fs = 8.0 if ncols <= 8 else 7.0 if ncols <= 11 else 6.0
        _draw_grid(fig, top=y - 0.02, col_x=edges, header_rows=[header1, header2], body=body,
                   bold=mask, fontsize=fs, row_h=min(0.038, (y - 0.06) / (len(body) + 3)))
        figs.append(fig)
    return figs


def _fmt_value(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return "nan" if not math.isfinite(f) else f"{f:.6g}"
    return str(v)


def flatten_for_text(obj: Any, prefix: str = "") -> list[str]:
    """``key.path: value`` lines of a nested dict/list (dicts of scalars on one line; list
    items of dicts labelled by their ``trial``/``id``/``name`` key when present)."""
    lines: list[str] = []
    scalar = (str, int, float, bool, type(None), np.floating, np.integer)
    if isinstance(obj, Mapping):
        if obj and all(isinstance(v, scalar) for v in obj.values()) and len(obj) <= 8 and prefix:
            return [f"{prefix}: " + ", ".join(f"{k}={_fmt_value(v)}" for k, v in obj.items())]
        for k, v in obj.items():
            lines += flatten_for_text(v, f"{prefix}.{k}" if prefix else str(k))
        return lines or [f"{prefix}: {{}}"]
    if isinstance(obj, list | tuple):
        if all(isinstance(v, scalar) for v in obj):
            return [f"{prefix}: " + ", ".join(_fmt_value(v) for v in obj)]
        for i, v in enumerate(obj):
            label: Any = i
            if isinstance(v, Mapping):
                for key in ("trial", "id", "name"):
                    if key in v and isinstance(v[key], str | int):
                        label = v[key]
                        v = {k: x for k, x in v.items() if k != key}
                        break
            lines += flatten_for_text(v, f"{prefix}[{label}]")
        return lines
    return [f"{prefix}: {_fmt_value(obj)}"]


def _text_pages(title: str, lines: Sequence[str], *, per_page: int = 52,
                head: Sequence[str] = ()) -> list[Figure]:
    wrapped: list[str] = []
    for ln in lines:
        parts = _wrap(ln, 150)
        wrapped += [parts[0]] + ["    " + p for p in parts[1:]]
    chunks = [wrapped[i:i + per_page] for i in range(0, len(wrapped), per_page)] or [[]]
    figs = []
    for k, chunk in enumerate(chunks):
        fig = _new_figure()
        t = title if len(chunks) == 1 else f"{title} ({k + 1}/{len(chunks)})"
        fig.text(0.03, 0.95, t, fontsize=14 if k == 0 and head else 13, weight="bold")
        y = 0.91
        if k == 0:
            for h in head:
                fig.text(0.03, y, h, fontsize=10)
                y -= 0.03
            y -= 0.01 if head else 0.0
        step = min(0.016, (y - 0.03) / max(len(chunk), 1))
        for ln in chunk:
            fig.text(0.03, y, ln, fontsize=7.5, family="monospace")
            y -= step
        figs.append(fig)
    return figs


def improvements_rows(improvements: pd.DataFrame) -> list[list[str]]:
    """Body rows of the improvements page: sensor, fusion, raw camera, totals, improvement."""
    need = ("sensor_model", "variant", "placement_deg", "raw_total_mm", "fused_total_mm",
            "improvement_pct")
    missing = [c for c in need if c not in improvements.columns]
    if missing:
        raise KinectEvalError(f"improvements table lacks column(s) {', '.join(missing)}")
    recs: list[dict[str, Any]] = [
        {str(k): v for k, v in r.items()} for r in improvements.to_dict("records")
    ]
    order = model_order(str(r["sensor_model"]) for r in recs)

    def key(r: dict[str, Any]) -> tuple[Any, ...]:
        from kinect_eval.evaluation.comparison import column_order_key

        p = float(r["placement_deg"])
        return (order.index(str(r["sensor_model"])), column_order_key(f"fusion_{r['variant']}"),
                column_order_key(f"raw_{side_key(p)}") if math.isfinite(p) else (9,))

    out = []
    for r in sorted(recs, key=key):
        p = float(r["placement_deg"])
        cam = column_label(f"raw_{side_key(p)}") if math.isfinite(p) else "–"
        out.append([MODEL_LABELS.get(str(r["sensor_model"]), str(r["sensor_model"])),
                    column_label(f"fusion_{r['variant']}"), cam,
                    f"{float(r['raw_total_mm']):.1f}", f"{float(r['fused_total_mm']):.1f}",
                    f"{float(r['improvement_pct']):.1f} %"])
    return out


def _improvements_figure(improvements: pd.DataFrame) -> Figure:
    fig = _new_figure()
    fig.text(0.03, 0.95, "Improvement of the fused total over each raw camera", fontsize=13,
             weight="bold")
    fig.text(0.03, 0.91, "improvement = (raw total − fused total) / raw total · 100 "
             "(totals: mean over the 15 joints of Table 2, mm)", fontsize=8)
    body = improvements_rows(improvements)
    edges = [0.03, 0.22, 0.40, 0.52, 0.66, 0.80, 0.95]
    header = [("Sensor", 1), ("Fusion", 1), ("Raw camera", 1), ("Raw total [mm]", 1),
              ("Fused total [mm]", 1), ("Improvement", 1)]
    _draw_grid(fig, top=0.85, col_x=edges, header_rows=[header], body=body,
               row_h=min(0.038, 0.78 / (len(body) + 2)), fontsize=9)
    return fig


def _image_figure(png: Path) -> Figure:
    mpl = _mpl()
    if not png.is_file():
        raise InputFileError(png, "figure for the report not found")
    img = mpl.image.imread(str(png))
    fig = _new_figure()
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.9))
    ax.imshow(img)
    ax.set_axis_off()
    fig.text(0.03, 0.95, png.stem.replace("_", " "), fontsize=12, weight="bold")
    return fig


# --------------------------------------------------------------------------- first page


def _totals(cells: Mapping[str, Mapping[str, Mapping[str, Stat]]]) -> dict[str, dict[str, Stat]]:
    return {m: {c: rows["total"] for c, rows in cols.items() if "total" in rows}
            for m, cols in cells.items()}


def _fmt_mm(v: float) -> str:
    return f"{v:.0f} mm" if math.isfinite(v) else "n/a"


def conclusion_sentences(table2: pd.DataFrame, table3: pd.DataFrame,
                         summary: Mapping[str, Any]) -> list[str]:
    """The three sentences that close the first page, computed from the tables (pure).

    1. per sensor model, the best fusion's total joint error against the best side camera's;
    2. the same for the segment-length error (Table 3 totals);
    3. how far the data can be trusted: calibration residuals to the mocap, clock offsets
       trusted.
    """
    t2 = _totals(cell_map(table2, "joint"))
    t3 = _totals(cell_map(table3, "segment"))

    def best(cols: Mapping[str, Stat], fusion: bool) -> tuple[str, float]:
        cand = {c: v[0] for c, v in cols.items()
                if c.startswith("fusion_") == fusion and c not in FACING_COLUMNS
                and math.isfinite(v[0])}
        if not cand:
            return "", math.nan
        c = min(cand, key=lambda k: cand[k])
        return c, cand[c]

    parts2, parts3 = [], []
    for m in model_order(t2):
        fc, fv = best(t2[m], True)
        rc, rv = best(t2[m], False)
        if fc and rc:
            gain = 100.0 * (rv - fv) / rv if rv > 0 else math.nan
            parts2.append(f"for {MODEL_LABELS.get(m, m)} the best fusion ({column_label(fc)}) "
                          f"reached {_fmt_mm(fv)} against {_fmt_mm(rv)} for the best side "
                          f"camera ({column_label(rc)}), {gain:+.0f} %")
    for m in model_order(t3):
        fc, fv = best(t3.get(m, {}), True)
        rc, rv = best(t3.get(m, {}), False)
        if fc and rc:
            parts3.append(f"{MODEL_LABELS.get(m, m)} {_fmt_mm(rv)} raw ({column_label(rc)}) "
                          f"and {_fmt_mm(fv)} fused ({column_label(fc)})")
    s1 = ("Total joint-centre error (Table 2): " + "; ".join(parts2) + "."
          if parts2 else "Table 2 holds no fused and raw totals to compare.")
    s2 = ("Total segment-length error (Table 3): " + "; ".join(parts3) + "."
          if parts3 else "Table 3 holds no fused and raw totals to compare.")
    resid: list[float] = []
    n_off = n_trusted = 0
    untrusted: set[str] = set()
    for tr in summary.get("per_trial", []) or []:
        for cal in (tr.get("calibration") or {}).values():
            v = cal.get("to_mocap_residual_mm") if isinstance(cal, Mapping) else None
            if isinstance(v, int | float) and math.isfinite(float(v)):
                resid.append(float(v))
        for sid, off in (tr.get("time_offsets_s") or {}).items():
            if isinstance(off, Mapping) and "trusted" in off:
                n_off += 1
                if off["trusted"]:
                    n_trusted += 1
                else:
                    untrusted.add(str(sid))
    r = (f"the cameras' registrations to the mocap left median joint residuals of "
         f"{min(resid):.0f} to {max(resid):.0f} mm" if resid else
         "no camera-to-mocap residual was recorded")
    o = (f"{n_trusted} of {n_off} clock offsets were trusted"
         + (f" (not: {', '.join(sorted(untrusted))})" if untrusted else "")
         if n_off else "no clock offset was recorded")
    s3 = f"As to trust, {r}, and {o}."
    return [s1, s2, s3]


def overview_lines(summary: Mapping[str, Any]) -> list[str]:
    """The first page's facts (pure): session, sensors, frames kept, calibration residuals,
    clock offsets with their trust."""
    out = []
    trials = summary.get("per_trial", []) or []
    tasks = sorted({str(t.get("task", "")) for t in trials if t.get("task")})
    out.append(f"Session {summary.get('session', '?')}: {summary.get('trials', len(trials))} "
               f"trial(s) ({', '.join(tasks) or 'no task'}), evaluation frame "
               f"{summary.get('frame', '?')}, fusion variants "
               f"{', '.join(map(str, summary.get('variants', []) or [])) or 'none'}.")
    sensors = summary.get("sensors", []) or []
    desc = []
    for sn in sensors:
        p = sn.get("placement_deg")
        place = column_label(f"raw_{side_key(float(p))}") if isinstance(p, int | float) else "?"
        ver = f", SDK {sn['sdk_version']}" if sn.get("sdk_version") else ""
        desc.append(f"{sn.get('id')} ({MODEL_LABELS.get(sn.get('model'), sn.get('model'))} "
                    f"at {place}{ver})")
    out.append(f"Sensors ({len(sensors)}): " + "; ".join(desc) + ".")
    frames: dict[str, int] = {}
    for tr in trials:
        for sid, n in (tr.get("camera_frames") or {}).items():
            frames[str(sid)] = frames.get(str(sid), 0) + int(n)
    out.append(f"Frames kept: mocap {summary.get('mocap_frames', '?')}; cameras "
               + (", ".join(f"{k} {v}" for k, v in frames.items()) or "none") + ".")
    cal_parts = []
    off_parts = []
    ids = [str(sn.get("id")) for sn in sensors] or sorted(
        {k for tr in trials for k in (tr.get("calibration") or {})})
    for sid in ids:
        to_mocap = [float(c[sid]["to_mocap_residual_mm"]) for c in
                    (tr.get("calibration") or {} for tr in trials)
                    if sid in c and isinstance(c[sid].get("to_mocap_residual_mm"), int | float)]
        to_anchor = [float(c[sid]["residual_mm"]) for c in
                     (tr.get("calibration") or {} for tr in trials)
                     if sid in c and isinstance(c[sid].get("residual_mm"), int | float)]
        if to_mocap or to_anchor:
            txt = f"{sid} to mocap {np.median(to_mocap):.0f} mm" if to_mocap else f"{sid}"
            if to_anchor:
                txt += f", to its fusion anchor {np.median(to_anchor):.0f} mm"
            cal_parts.append(txt)
        offs = [tr.get("time_offsets_s", {}).get(sid) for tr in trials]
        offs = [o for o in offs if isinstance(o, Mapping) and "offset_s" in o]
        if offs:
            vals = [1000 * float(o["offset_s"]) for o in offs]
            trusted = sum(bool(o.get("trusted")) for o in offs)
            src = sorted({str(o.get("source", "?")) for o in offs})
            off_parts.append(f"{sid} {np.median(vals):+.0f} ms ({'/'.join(src)}, trusted "
                             f"{trusted}/{len(offs)})")
    if cal_parts:
        out.append("Calibration residuals (median over trials): " + "; ".join(cal_parts) + ".")
    if off_parts:
        out.append("Clock offsets (median over trials): " + "; ".join(off_parts) + ".")
    clocks = summary.get("clock_offsets")
    if isinstance(clocks, Mapping) and clocks.get("text"):  # the trust rule and its policy
        out.append(str(clocks["text"]))
    swaps = swap_counts(summary)
    if swaps:
        out.append("Left/right swaps detected and exchanged back (" + ", ".join(
            f"{v}: " + "; ".join(f"{sid} {e} episode(s), {f} frame(s)"
                                 for sid, (e, f) in per.items())
            for v, per in swaps.items()) + ").")
    out += consistency_lines(summary)
    return out


def consistency_lines(summary: Mapping[str, Any]) -> list[str]:
    """One line per sensor model: each fused variant's mean NIS per row over the run against
    the band of ``summary["consistency"]`` (pure); a variant outside it is marked ✗ and named
    as not consistent (its R does not describe the cameras)."""
    cons = summary.get("consistency")
    if not isinstance(cons, Mapping) or not cons.get("by_variant"):
        return []
    lo, hi = cons["band"]
    per: dict[str, list[str]] = {}
    for d in cons["by_variant"]:
        m = d.get("mean_nis_per_row")
        txt = (f"{d['variant']} {m:.2f}" if isinstance(m, int | float) else str(d["variant"]))
        if not d.get("consistent", True):
            txt += (f" ✗ (cameras {float(d['min_trial_sensor']):.2f}-"
                    f"{float(d['max_trial_sensor']):.2f})")
        per.setdefault(str(d["sensor_model"]), []).append(txt)
    return [f"Consistency, {MODEL_LABELS.get(model, model)} (mean NIS per row; band "
            f"{lo:g}-{hi:g}, ✗ = outside it for a trial and camera: R does not describe the "
            f"cameras): " + "; ".join(parts) + "." for model, parts in per.items()]


def swap_counts(summary: Mapping[str, Any]) -> dict[str, dict[str, tuple[int, int]]]:
    """Swap episodes and frames per sensor, summed over trials, for the first ``_swap``
    variant of each sensor model (the ``_swap`` variants of a model see the same swaps):
    ``{"kinect2/noH_swap_gate": {sensor: (episodes, frames)}}``."""
    out: dict[str, dict[str, tuple[int, int]]] = {}
    first: dict[str, str] = {}
    for tr in summary.get("per_trial", []) or []:
        for key, per in (tr.get("swaps") or {}).items():
            model = str(key).split("/", 1)[0]
            if first.setdefault(model, str(key)) != key:
                continue
            acc = out.setdefault(str(key), {})
            for sid, c in (per or {}).items():
                e, f = acc.get(str(sid), (0, 0))
                acc[str(sid)] = (e + int(c.get("episodes", 0)), f + int(c.get("frames", 0)))
    return out


def totals_rows(table2: pd.DataFrame, table3: pd.DataFrame,
                table2_by_frame: Mapping[str, pd.DataFrame] | None = None,
                frame: str = "body") -> list[list[str]]:
    """The first page's totals (pure, for tests): per sensor model and column, the Table 2
    total in the body frame and in the world frame side by side (``table2_by_frame``; the
    run's ``frame`` from ``table2`` when a frame is missing there), the Table 3 total and the
    frames of Table 2."""
    frames = {"body": None, "world": None} | dict(table2_by_frame or {})
    frames[frame] = frames.get(frame) if frames.get(frame) is not None else table2
    t2 = {f: _totals(cell_map(t, "joint")) if t is not None else {} for f, t in frames.items()}
    t3 = _totals(cell_map(table3, "segment"))
    models = set(t3) | {m for t in t2.values() for m in t}
    body: list[list[str]] = []
    for m in model_order(models):
        cols = ordered_columns(set(t3.get(m, {})) | {c for t in t2.values()
                                                      for c in t.get(m, {})})
        for c in cols:
            a, w = (t2[f].get(m, {}).get(c) for f in ("body", "world"))
            b = t3.get(m, {}).get(c)
            n = t2[frame].get(m, {}).get(c)
            body.append([MODEL_LABELS.get(m, m), column_label(c),
                         fmt_cell(a[0], a[1], 0) if a else "–",
                         fmt_cell(w[0], w[1], 0) if w else "–",
                         fmt_cell(b[0], b[1], 0) if b else "–",
                         str(int(n[2])) if n and len(n) > 2 else "–"])
    return body


def _overview_figure(summary: Mapping[str, Any], table2: pd.DataFrame, table3: pd.DataFrame,
                     tool: str, table2_by_frame: Mapping[str, pd.DataFrame] | None = None
                     ) -> Figure:
    fig = _new_figure()
    fig.text(0.03, 0.95, f"kinect-eval report: session {summary.get('session', '?')}",
             fontsize=15, weight="bold")
    fig.text(0.03, 0.925, "Kinect skeletons against optical motion capture, and their fusion "
             f"(reproducing Colombel et al. 2020). kinect-eval {tool}".rstrip(), fontsize=9)
    y = 0.885
    lines = overview_lines(summary)
    trunk = trunk_summary_line(summary)
    if trunk:
        lines.append(trunk)
    for ln in lines:
        for part in _wrap(ln, 175):
            fig.text(0.03, y, part, fontsize=8.5)
            y -= 0.021
        y -= 0.006
    # the totals side by side: Table 2 in both frames, Table 3
    frame = str(summary.get("frame", "body"))
    body = totals_rows(table2, table3, table2_by_frame, frame)
    fig.text(0.03, y - 0.01, "Totals of Table 2 (joint-centre error) in both frames and of "
             "Table 3 (segment-length error), mean ± SD [mm]", fontsize=10, weight="bold")
    y -= 0.02
    fig.text(0.03, y - 0.01, "Body frame: each skeleton in its own (the paper's); world frame: "
             "the camera registered to the mocap. The tables that follow are in the "
             f"{frame} frame (world: table2_joint_errors_world.csv).", fontsize=8)
    header = [("Sensor", 1), ("Column", 1), ("Table 2 total, body [mm]", 1),
              ("Table 2 total, world [mm]", 1), ("Table 3 total [mm]", 1),
              ("frames (Table 2)", 1)]
    room = y - 0.05 - 0.185
    row_h = min(0.024, room / (len(body) + 2)) if body else 0.024
    y = _draw_grid(fig, top=y - 0.05, col_x=[0.03, 0.18, 0.33, 0.48, 0.63, 0.77, 0.89],
                   header_rows=[header], body=body, row_h=row_h,
                   fontsize=7.5 if len(body) > 14 else 8.5)
    fig.text(0.03, y - 0.015, "Conclusion", fontsize=10, weight="bold")
    y -= 0.04
    for sent in conclusion_sentences(table2, table3, summary):
        for part in _wrap(sent, 175):
            fig.text(0.03, y, part, fontsize=8.5)
            y -= 0.021
    fig.text(0.03, 0.02, "The raw run summary, the parameters and the versions are in the "
             "appendix at the end.", fontsize=7.5, style="italic")
    return fig


def trunk_rows(summary: Mapping[str, Any]) -> list[list[str]]:
    """Per trial and camera, the trunk-direction difference to the mocap (degrees, mean and
    max over the trial; ``run.json`` per trial ``trunk_direction_difference_deg``), for the
    report's page (pure, for tests)."""
    out = []
    for tr in summary.get("per_trial", []) or []:
        for sid, v in (tr.get("trunk_direction_difference_deg") or {}).items():
            if not isinstance(v, Mapping):
                continue
            mean, mx = v.get("mean"), v.get("max")
            out.append([str(tr.get("trial", "?")), str(tr.get("task", "")), str(sid),
                        f"{mean:.1f}" if isinstance(mean, int | float) else "n/a",
                        f"{mx:.1f}" if isinstance(mx, int | float) else "n/a"])
    return out


def trunk_summary_line(summary: Mapping[str, Any]) -> str:
    """One first-page line: the range over trials and cameras of the mean trunk-direction
    difference to the mocap, and its largest maximum (empty when none was recorded)."""
    means, maxes = [], []
    for tr in summary.get("per_trial", []) or []:
        for v in (tr.get("trunk_direction_difference_deg") or {}).values():
            if isinstance(v, Mapping) and isinstance(v.get("mean"), int | float):
                means.append(float(v["mean"]))
                if isinstance(v.get("max"), int | float):
                    maxes.append(float(v["max"]))
    if not means:
        return ""
    return (f"Trunk direction (spine base to neck) against the mocap's, world frame: mean "
            f"{min(means):.1f} to {max(means):.1f}° over trials and cameras, at most "
            f"{max(maxes):.1f}°. In the body frame a trunk difference of a few degrees moves "
            "the distal joints by centimetres (docs/reference.md); the per-trial numbers are "
            "on the page after the tables.")


def _trunk_figure(summary: Mapping[str, Any]) -> Figure | None:
    """A page of :func:`trunk_rows` (None when the summary has none)."""
    rows = trunk_rows(summary)
    if not rows:
        return None
    fig = _new_figure()
    fig.text(0.03, 0.95, "Trunk direction against the mocap, per trial and camera",
             fontsize=12, weight="bold")
    for k, part in enumerate(_wrap(
            "The angle between the camera's spine base -> neck direction and the mocap's, "
            "both in the world (mocap) frame after the camera's registration, mean and max "
            "over the trial's frames [deg]. The body frame of Table 2 hangs on that direction: "
            "a difference of d degrees at a joint r metres from the spine base moves it by "
            "about r x d x pi / 180 in the body frame (0.9 m and 3°: 47 mm), whatever the "
            "camera's limb error. Compare with the world-frame totals on the first page.", 170)):
        fig.text(0.03, 0.915 - 0.022 * k, part, fontsize=8.5)
    per_page = 30
    header = [("Trial", 1), ("Task", 1), ("Camera", 1), ("mean [deg]", 1), ("max [deg]", 1)]
    _draw_grid(fig, top=0.82, col_x=[0.03, 0.25, 0.40, 0.55, 0.70, 0.85],
               header_rows=[header], body=rows[:per_page],
               row_h=min(0.024, 0.7 / (min(len(rows), per_page) + 2)), fontsize=8.0)
    if len(rows) > per_page:
        fig.text(0.03, 0.03, f"{len(rows) - per_page} more rows in run.json (summary.per_trial."
                 "trunk_direction_difference_deg)", fontsize=7.5, style="italic")
    return fig


TABLE2_CAPTION = (
    "Table 2 (as in the paper): joint-centre position error, Euclidean distance to the reference "
    "joint centre, mean ± SD [mm] over all analysed frames, for the raw cameras at each placement "
    "and the fusion variants. Bold: the best accuracy of each row per sensor among the fusion "
    "variants and the side cameras (the facing camera 0° excluded)."
)
TABLE3_CAPTION = (
    "Table 3 (as in the paper): absolute error of the segment lengths against the reference, "
    "mean ± SD [mm] over all analysed frames; 'raw (all)' pools the raw data of every placement. "
    "Bold: the best of each row per sensor (the facing camera 0° excluded)."
)
LENGTH_SD_CAPTION = (
    "SD of each segment length over time [mm] (the stability the filter's constraint aims at). "
    "Bold: the smallest of each row per sensor (the facing camera 0° excluded)."
)


def write_report_pdf(
    path: str | Path,
    *,
    table2: pd.DataFrame,
    table3: pd.DataFrame,
    improvements: pd.DataFrame,
    figure_pngs: Sequence[str | Path],
    summary: Mapping[str, Any],
    parameters: Mapping[str, Any],
    versions: Mapping[str, Any],
    lengths: pd.DataFrame | None = None,
    table4: pd.DataFrame | None = None,
    angle_figures: Sequence[Figure] = (),
    table2_by_frame: Mapping[str, pd.DataFrame] | None = None,
) -> None:
    """One multi-page PDF, written atomically:

    1. a first page for a reviewer (:func:`overview_lines`, the two tables' totals,
       :func:`conclusion_sentences`);
    2. Tables 2 and 3 laid out like the paper (and the segment-length SD over time when
       ``table3`` has ``length_sd_mm``), the improvements;
    3. Table 4 (joint-angle errors, one page per sensor model) when ``table4`` is given;
    4. the figures as vector pages: Fig. 4 from ``lengths`` (segment-length samples) and the
       joint errors from ``table2``, then ``angle_figures`` (the figures themselves, drawn
       once by the caller: the angle curves of each trial); any ``figure_pngs`` follow as
       image pages;
    5. the appendix: the raw run summary, the parameters, the versions.
    """
    mpl = _mpl()
    from matplotlib.backends.backend_pdf import PdfPages

    t2 = cell_map(table2, "joint")
    t3 = paper_table3_columns(cell_map(table3, "segment"))
    figs: list[Figure] = []
    tool = str(versions.get("kinect_eval", ""))
    figs.append(_overview_figure(summary, table2, table3, tool, table2_by_frame))
    figs += _table_figures(
        paper_table_pages(t2, [*RETAINED_JOINTS, "total"], title="Table 2: joint-centre error"),
        TABLE2_CAPTION, "Joint")
    figs += _table_figures(
        paper_table_pages(t3, [*SEGMENTS, "total"], title="Table 3: segment-length error"),
        TABLE3_CAPTION, "Segment")
    if "length_sd_mm" in table3.columns:
        tsd = paper_table3_columns(
            cell_map(table3, "segment", value_col="length_sd_mm", sd_col=None))
        figs += _table_figures(
            paper_table_pages(tsd, [*SEGMENTS, "total"], title="Segment-length SD over time"),
            LENGTH_SD_CAPTION, "Segment")
    figs.append(_improvements_figure(improvements))
    if table4 is not None and not table4.empty:
        figs += table4_figures(table4)
    trunk = _trunk_figure(summary)
    if trunk is not None:
        figs.append(trunk)
    if lengths is not None:
        figs.append(figure4(lengths))
        figs.append(joint_errors_figure(table2))
    figs += list(angle_figures)
    figs += [_image_figure(Path(p)) for p in figure_pngs]
    figs += _text_pages("Appendix A: run summary (raw)", flatten_for_text(dict(summary)))
    figs += _text_pages("Appendix B: parameters", flatten_for_text(dict(parameters)))
    figs += _text_pages("Appendix C: versions", flatten_for_text(dict(versions)))
    with mpl.rc_context(_RC), atomic_path(path) as tmp:
        with PdfPages(tmp, metadata=_PDF_META) as pdf:
            for fig in figs:
                pdf.savefig(fig)


# --------------------------------------------------------------------------- robustness
def robustness_rows(table: pd.DataFrame) -> list[list[str]]:
    """Body rows of the robustness pages (pure, for tests): profile, sensor, variant, then
    per frame and side camera (sorted by placement) ``mean [min, max]`` improvement in %."""
    out: list[list[str]] = []
    for (profile, model, variant), g in table.groupby(["profile", "sensor_model", "variant"],
                                                      sort=False):
        row = [str(profile), MODEL_LABELS.get(str(model), str(model)),
               column_label(f"fusion_{variant}")]
        for frame in ("body", "world"):
            gf = g[g["frame"] == frame].sort_values("placement_deg")
            for _, r in gf.iterrows():
                mark = "" if float(r["improvement_min_pct"]) > 0 else " ✗"
                row.append(f"{float(r['placement_deg']):+.0f}°: {float(r['improvement_pct']):+.1f}"
                           f" [{float(r['improvement_min_pct']):+.1f}, "
                           f"{float(r['improvement_max_pct']):+.1f}]{mark}")
            row += [""] * (2 - len(gf))
        out.append(row)
    return out


def write_robustness_pdf(path: str | Path, table: pd.DataFrame, *, title_lines: Sequence[str],
                         notes: Sequence[str] = (), rows_per_page: int = 30) -> None:
    """The robustness matrix as PDF pages (improvement over each side camera, both frames;
    ✗ where the fusion is not better than that camera on every seed). Written atomically."""
    mpl = _mpl()
    from matplotlib.backends.backend_pdf import PdfPages

    body = robustness_rows(table)
    chunks = [body[i:i + rows_per_page] for i in range(0, len(body), rows_per_page)] or [[]]
    figs: list[Figure] = []
    edges = [0.03, 0.16, 0.27, 0.36, 0.515, 0.67, 0.825, 0.98]
    header = [("Profile", 1), ("Sensor", 1), ("Fusion", 1), ("body frame", 2),
              ("world frame (registration out of sample)", 2)]
    sub = [("", 1), ("", 1), ("", 1), ("− side", 1), ("+ side", 1), ("− side", 1),
           ("+ side", 1)]
    for k, chunk in enumerate(chunks):
        fig = _new_figure()
        t = "Robustness: improvement of the fused total over each side camera, %"
        fig.text(0.03, 0.955, t if len(chunks) == 1 else f"{t} ({k + 1}/{len(chunks)})",
                 fontsize=13, weight="bold")
        y = 0.925
        for ln in title_lines:
            fig.text(0.03, y, ln, fontsize=7.5)
            y -= 0.02
        _draw_grid(fig, top=y - 0.015, col_x=edges, header_rows=[header, sub], body=chunk,
                   row_h=min(0.026, (y - 0.08) / (len(chunk) + 3)), fontsize=6.8)
        figs.append(fig)
    if notes:
        figs += _text_pages("Robustness: notes", list(notes))
    with mpl.rc_context(_RC), atomic_path(path) as tmp:
        with PdfPages(tmp, metadata=_PDF_META) as pdf:
            for fig in figs:
                pdf.savefig(fig)


# --------------------------------------------------------------------------- joint angles

TABLE4_CAPTION = (
    "Table 4: joint-angle error, skeleton angle − reference angle [degrees] over the frames "
    "Table 2 scores (kinect_eval.evaluation.angles: joint-centre angles, not ISB joint "
    "coordinate systems). Each cell: bias (mean error) ± SD over frames, and the RMSE below. "
    "Bold: the smallest RMSE of each row among the fusion variants and the side cameras (the "
    "facing camera 0° excluded)."
)


def angle_label(angle: str) -> str:
    """``knee_flexion_r -> "Knee flexion R"``, ``trunk_inclination -> "Trunk inclination"``."""
    parts = angle.split("_")
    side = parts[-1] if parts[-1] in ("l", "r") else ""
    words = " ".join(parts[:-1] if side else parts)
    return words.capitalize() + (f" {side.upper()}" if side else "")


def table4_pages(table4: pd.DataFrame
                 ) -> list[tuple[str, list[list[str]], list[list[bool]], list[str]]]:
    """The content of the Table 4 pages (pure, for tests): one page per sensor model, as
    ``(title, body rows, bold mask, columns)``. A row is an angle
    (:data:`kinect_eval.evaluation.angles.ANGLES` order), a column a raw placement or a fusion
    variant (the paper's order); a cell ``"+1.2 ± 3.4\\nRMSE 3.6"`` (degrees, a negative bias
    with a typeset minus ``−``) or ``–``. Bold:
    the smallest RMSE of the row as displayed (one decimal), the facing camera excluded."""
    from kinect_eval.evaluation.angles import ANGLES
    from kinect_eval.evaluation.comparison import column_id

    need = ("sensor_model", "source", "placement_deg", "variant", "angle", "mean_deg",
            "sd_deg", "rmse_deg")
    missing = [c for c in need if c not in table4.columns]
    if missing:
        raise KinectEvalError(f"Table 4 lacks column(s) {', '.join(missing)}")
    cells: dict[str, dict[str, dict[str, tuple[float, float, float]]]] = {}
    for r in table4.to_dict("records"):
        col = column_id(str(r["source"]), r["placement_deg"], r["variant"])
        cells.setdefault(str(r["sensor_model"]), {}).setdefault(col, {})[str(r["angle"])] = (
            float(r["mean_deg"]), float(r["sd_deg"]), float(r["rmse_deg"]))
    pages = []
    for model in model_order(cells):
        cols = ordered_columns(cells[model])
        present = [a for a in ANGLES if any(a in cells[model][c] for c in cols)]
        present += sorted({a for c in cols for a in cells[model][c]} - set(present))
        body: list[list[str]] = []
        mask: list[list[bool]] = []
        for a in present:
            vals = {c: cells[model][c][a][2] for c in cols if a in cells[model][c]}
            best = best_columns(vals, exclude=FACING_COLUMNS, decimals=1)
            text, bold = [angle_label(a)], [False]
            for c in cols:
                st = cells[model][c].get(a)
                if st is None or not math.isfinite(st[0]):
                    text.append("–")
                else:
                    sd = f" ± {st[1]:.1f}" if math.isfinite(st[1]) else ""
                    bias = f"{st[0]:+.1f}".replace("-", "−")  # a typeset minus, as "+"
                    text.append(f"{bias}{sd}\nRMSE {st[2]:.1f}")
                bold.append(c in best)
            body.append(text)
            mask.append(bold)
        pages.append((f"Table 4: joint-angle error: {MODEL_LABELS.get(model, model)}", body,
                      mask, cols))
    return pages


def table4_figures(table4: pd.DataFrame) -> list[Figure]:
    """The Table 4 pages of the report, one per sensor model, typeset like Table 2's."""
    figs = []
    for title, body, mask, cols in table4_pages(table4):
        fig = _new_figure()
        fig.text(0.03, 0.95, title, fontsize=13, weight="bold")
        y = 0.91
        for ln in _wrap(TABLE4_CAPTION, 170):
            fig.text(0.03, y, ln, fontsize=8)
            y -= 0.022
        edges = _col_edges(len(cols), first=0.16)
        header = [("Angle", 1)] + [(header_label(c), 1) for c in cols]
        fs = 8.0 if len(cols) <= 8 else 7.0
        _draw_grid(fig, top=y - 0.03, col_x=edges, header_rows=[header], body=body, bold=mask,
                   fontsize=fs, row_h=min(0.075, (y - 0.08) / (len(body) + 2)))
        figs.append(fig)
    return figs


def angle_curves_figure(trial: TrialResult, variant: str | None) -> Figure:
    """One trial's joint angles over time [degrees], a panel per angle: the reference (mocap,
    black), each side camera (the cameras the trial fused; solid, the sensor's raw colour,
    lighter for the second) and the fusion ``variant`` of each sensor model (dashed, the
    variant's colour). Times on the mocap clock."""
    from kinect_eval.evaluation.angles import ANGLES
    from kinect_eval.evaluation.comparison import column_id

    fused_ids = {s for f in trial.fused for s in f.sensors}
    cams = [c for c in trial.cameras if c.angles_deg is not None and c.time_s is not None
            and (c.sensor_id in fused_ids if fused_ids else c.placement_deg != 0)]
    rank = {m: i for i, m in enumerate(SENSOR_MODELS)}
    cams.sort(key=lambda c: (rank.get(c.sensor_model, len(rank)), c.placement_deg))
    fused = [f for f in trial.fused if f.variant == variant and f.angles_deg is not None]
    series: list[tuple[str, np.ndarray, np.ndarray, dict[str, Any]]] = []
    if trial.reference_angles_deg is not None and trial.reference_time_s is not None:
        series.append(("reference (mocap)", trial.reference_time_s, trial.reference_angles_deg,
                       {"color": "black", "lw": 1.1, "zorder": 3}))
    for c in cams:
        col = column_id("raw", c.placement_deg, "")
        cols = [column_id("raw", x.placement_deg, "") for x in cams
                if x.sensor_model == c.sensor_model]
        assert c.time_s is not None and c.angles_deg is not None
        series.append((f"{MODEL_LABELS.get(c.sensor_model, c.sensor_model)} "
                       f"{column_label(col)} ({c.sensor_id})", c.time_s, c.angles_deg,
                       {"color": _column_colour(c.sensor_model, col, cols), "lw": 0.7}))
    for f in fused:
        assert f.angles_deg is not None
        series.append((f"{MODEL_LABELS.get(f.sensor_model, f.sensor_model)} "
                       f"{column_label('fusion_' + f.variant)}", f.time_s, f.angles_deg,
                       {"color": series_colour(f.sensor_model, f.variant), "lw": 1.1,
                        "ls": "--", "zorder": 2}))
    fig = _new_figure()
    task = f" ({trial.task})" if trial.task and trial.task != trial.trial_id else ""
    fig.suptitle(f"Joint angles over time, trial {trial.trial_id}{task}: the reference, the "
                 f"side cameras and fusion {variant or '–'}", fontsize=12)
    if not series:
        fig.text(0.5, 0.5, "no joint angles", ha="center", va="center")
        return fig
    from matplotlib.ticker import MaxNLocator

    axes = fig.subplots(3, 3, squeeze=False).ravel()
    t_lo = min(float(np.nanmin(t)) for _, t, _, _ in series if np.size(t))
    t_hi = max(float(np.nanmax(t)) for _, t, _, _ in series if np.size(t))
    t_ticks = [v for v in MaxNLocator(7).tick_values(t_lo, t_hi) if t_lo <= v <= t_hi]
    for k, a in enumerate(ANGLES):
        ax = axes[k]
        for label, t, ang, style in series:
            ax.plot(t, ang[:, k], label=label, **style)
        ax.set_xlim(t_lo, t_hi)
        lo, hi = ax.get_ylim()
        _light_ticks(ax, [v for v in MaxNLocator(4).tick_values(lo, hi) if lo <= v <= hi],
                     t_ticks, x_labels=k >= 6)
        title = ax.text(0.5, 1.02, angle_label(a), transform=ax.transAxes, fontsize=9,
                        ha="center", va="bottom")
        if hasattr(title, "set_fontfeatures"):  # matplotlib >= 3.11: no "fl" ligature, which
            title.set_fontfeatures(["-liga"])   # makes the PDF embed a second font subset
        if k % 3 == 0:
            ax.text(-0.11, 0.5, "angle [°]", transform=ax.transAxes, fontsize=8, rotation=90,
                    ha="center", va="center")
        if k >= 6:
            ax.text(0.5, -0.15, "time [s] (mocap clock)", transform=ax.transAxes, fontsize=8,
                    ha="center", va="top")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=7.5,
               frameon=False)
    fig.subplots_adjust(left=0.06, right=0.99, top=0.92, bottom=0.14, hspace=0.3, wspace=0.18)
    return fig


def _light_ticks(ax: Any, y_ticks: Sequence[float], x_ticks: Sequence[float], *,
                 x_labels: bool) -> None:
    """Grid lines and tick labels at ``y_ticks`` and ``x_ticks`` drawn as two line
    collections and plain texts, matplotlib's own ticks switched off: its tick objects (five
    artists each, laid out at every drawing) were most of a figure's drawing time, not the
    curves (profiled: a 3 × 3 grid of empty axes drew in 0.6 s with its default ticks, 0.08 s
    without)."""
    from matplotlib.ticker import NullLocator

    ax.xaxis.set_major_locator(NullLocator())
    ax.yaxis.set_major_locator(NullLocator())
    grid = {"color": "0.85", "linewidth": 0.4, "zorder": 0}
    ax.hlines(y_ticks, 0, 1, transform=ax.get_yaxis_transform(), **grid)
    ax.vlines(x_ticks, 0, 1, transform=ax.get_xaxis_transform(), **grid)
    for v in y_ticks:
        ax.text(-0.012, v, f"{v:g}", transform=ax.get_yaxis_transform(), fontsize=7,
                ha="right", va="center")
    if x_labels:
        for v in x_ticks:
            ax.text(v, -0.025, f"{v:g}", transform=ax.get_xaxis_transform(), fontsize=7,
                    ha="center", va="top")


def save_angle_curves(figures: Sequence[tuple[str, Figure]], out_dir: str | Path) -> None:
    """``(trial id, figure)`` pairs written as ``<out_dir>/<trial>_angles.pdf`` (vector) and
    ``.png``, each file whole or not at all."""
    out = Path(out_dir)
    for trial_id, fig in figures:
        _save_pdf_png(fig, out / f"{trial_id}_angles.pdf", out / f"{trial_id}_angles.png")


def write_angle_curves(trials: Sequence[TrialResult], variant: str | None,
                       out_dir: str | Path) -> list[Figure]:
    """Each trial's :func:`angle_curves_figure`, drawn once, written by
    :func:`save_angle_curves`; returns the figures (for the report, which prints the same
    ones)."""
    figs = [angle_curves_figure(t, variant) for t in trials]
    save_angle_curves([(t.trial_id, f) for t, f in zip(trials, figs, strict=True)], out_dir)
    return figs
