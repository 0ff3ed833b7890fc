"""The robustness matrix's tables: per profile x seed x sensor model x variant x side camera x
frame, the raw and fused totals and the improvement, summarised over seeds
(:func:`summarise`), the cells that fail (:func:`failing_cells`, :func:`cell_verdicts`), and
the multi-seed summary of ``reproduce-paper`` (:func:`paper_rows`, :func:`multiseed`). The
sessions are simulated and run by :mod:`kinect_eval.pipeline.robustness`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from kinect_eval.evaluation.evaluate import improvement_pct, summarise_columns, total_row

__all__ = ["BASELINE", "BASELINE_COLUMNS", "COLUMNS", "baseline_summary", "DEFAULT_SEEDS",
           "FAR_BETTER_RATIO", "FRAMES",
           "MULTISEED_COLUMNS", "PAPER_EVAL_SEEDS", "PAPER_VARIANTS", "RobustnessOptions",
           "RobustnessResult", "SEED_BASE", "SEED_COLUMNS", "WITHIN_PCT", "cell_verdicts",
           "describe", "failing_cells", "markdown_table", "multiseed", "paper_rows",
           "rows_from_result", "summarise", "verdict_lines"]


#: first matrix seed; the matrix uses DEFAULT_SEEDS[:n]
SEED_BASE = 1000


DEFAULT_SEEDS = tuple(range(SEED_BASE, SEED_BASE + 100))


BASELINE = "baseline"


FRAMES = ("body", "world")


#: the paper's variants; the protocol's [fusion.tuning] best_variant is added
PAPER_VARIANTS = ("H", "noH")


COLUMNS = ["profile", "sensor_model", "variant", "placement_deg", "frame", "raw_total_mm",
           "fused_total_mm", "improvement_pct", "improvement_min_pct", "improvement_max_pct",
           "raw_total_min_mm", "raw_total_max_mm", "fused_total_min_mm",
           "fused_total_max_mm", "seeds", "n_seeds"]


SEED_COLUMNS = ["profile", "seed", "sensor_model", "variant", "placement_deg", "frame",
                "raw_total_mm", "fused_total_mm", "improvement_pct"]


@dataclass(frozen=True)
class RobustnessOptions:
    """``profiles``: names (``baseline`` and/or shipped/stress profile names or paths); None =
    baseline + every shipped profile. ``seeds``: the matrix seeds. ``variants``: None = the
    paper's H and noH plus the protocol's ``[fusion.tuning] best_variant``.
    ``repetitions``: per task (None = the protocol's; the default 3 keeps it affordable)."""

    protocol: str = "colombel2020"
    profiles: tuple[str, ...] | None = None
    seeds: tuple[int, ...] = DEFAULT_SEEDS[:5]
    variants: tuple[str, ...] | None = None
    repetitions: int | None = 3
    jobs: int = 1
    true_offsets: bool = True
    tasks: tuple[str, ...] | None = None


@dataclass
class RobustnessResult:
    table: pd.DataFrame
    by_seed: pd.DataFrame
    options: RobustnessOptions
    variants: tuple[str, ...]
    profiles: tuple[str, ...]
    elapsed_s: float
    cell_seconds: dict[str, float] = field(default_factory=dict)
    #: the shipped protocol over many seeds (:func:`baseline_summary`); None if not asked
    baseline: pd.DataFrame | None = None
    baseline_seeds: tuple[int, ...] = ()


def _totals(err_chunks: Sequence[np.ndarray]) -> float:
    """The paper's total (mean over the joints of the per-joint means), mm."""
    mean, sd, _ = summarise_columns(np.concatenate(err_chunks).astype(float) * 1000.0)
    return float(total_row(mean, sd)[0])


def rows_from_result(res: Any, profile: str, seed: int) -> list[dict[str, Any]]:
    """Per-seed rows of one run (:class:`kinect_eval.pipeline.run.RunResult`): for both frames,
    each fusion variant against each side camera it fused (totals over all trials' frames,
    the pipeline's definition)."""
    rows: list[dict[str, Any]] = []
    for frame in FRAMES:
        raw: dict[tuple[str, float], list[np.ndarray]] = {}
        fused: dict[tuple[str, str], list[np.ndarray]] = {}
        sides: dict[str, set[float]] = {}
        for t in res.trials:
            placement_of = {c.sensor_id: c.placement_deg for c in t.cameras}
            for c in t.cameras:
                raw.setdefault((c.sensor_model, c.placement_deg), []).append(
                    c.joint_err_by_frame[frame])
            for f in t.fused:
                fused.setdefault((f.sensor_model, f.variant), []).append(
                    f.joint_err_by_frame[frame])
                sides.setdefault(f.sensor_model, set()).update(placement_of[s]
                                                               for s in f.sensors)
        for (model, variant), chunks in fused.items():
            ft = _totals(chunks)
            for placement in sorted(sides[model]):
                rt = _totals(raw[(model, placement)])
                rows.append({"profile": profile, "seed": seed, "sensor_model": model,
                             "variant": variant, "placement_deg": placement, "frame": frame,
                             "raw_total_mm": rt, "fused_total_mm": ft,
                             "improvement_pct": improvement_pct(rt, ft)})
    return rows


def summarise(by_seed: pd.DataFrame) -> pd.DataFrame:
    """The matrix table from the per-seed rows: means, min and max over the seeds."""
    if by_seed.empty:
        return pd.DataFrame(columns=COLUMNS)
    keys = ["profile", "sensor_model", "variant", "placement_deg", "frame"]
    out = []
    for key, g in by_seed.groupby(keys, sort=False):
        row = dict(zip(keys, key, strict=True))
        row.update({
            "raw_total_mm": g["raw_total_mm"].mean(), "fused_total_mm": g["fused_total_mm"].mean(),
            "improvement_pct": g["improvement_pct"].mean(),
            "improvement_min_pct": g["improvement_pct"].min(),
            "improvement_max_pct": g["improvement_pct"].max(),
            "raw_total_min_mm": g["raw_total_mm"].min(),
            "raw_total_max_mm": g["raw_total_mm"].max(),
            "fused_total_min_mm": g["fused_total_mm"].min(),
            "fused_total_max_mm": g["fused_total_mm"].max(),
            "seeds": ";".join(str(int(s)) for s in sorted(g["seed"])), "n_seeds": len(g),
        })
        out.append(row)
    return pd.DataFrame(out, columns=COLUMNS)


BASELINE_COLUMNS = ["sensor_model", "variant", "placement_deg", "frame", "improvement_pct",
                    "improvement_min_pct", "improvement_max_pct", "n_seeds", "n_negative",
                    "worst_seed"]


def baseline_summary(by_seed: pd.DataFrame) -> pd.DataFrame:
    """Per sensor model, variant, side camera and frame over the seeds of ``by_seed``: the
    improvement's mean, min and max, the number of seeds and of seeds where it is negative
    (the fusion worse than that camera), and the seed of the minimum."""
    out = []
    keys = ["sensor_model", "variant", "placement_deg", "frame"]
    for key, g in by_seed.groupby(keys, sort=False):
        imp = g["improvement_pct"].to_numpy(dtype=float)
        out.append({**dict(zip(keys, key, strict=True)), "improvement_pct": float(imp.mean()),
                    "improvement_min_pct": float(imp.min()),
                    "improvement_max_pct": float(imp.max()), "n_seeds": int(imp.size),
                    "n_negative": int(np.sum(imp < 0)),
                    "worst_seed": int(g["seed"].to_numpy()[int(np.argmin(imp))])})
    return pd.DataFrame(out, columns=BASELINE_COLUMNS)


def failing_cells(table: pd.DataFrame) -> pd.DataFrame:
    """Rows where the fusion does not beat the side camera on every seed."""
    if table.empty:
        return table
    return table[~(table["improvement_min_pct"] > 0)]


#: a side camera whose raw total is at least this many times the other's is
#: "far better placed"; there the fusion must beat the worse camera and stay within
#: ``WITHIN_PCT`` of the better one
FAR_BETTER_RATIO = 1.25


WITHIN_PCT = 5.0


def cell_verdicts(table: pd.DataFrame, far_ratio: float = FAR_BETTER_RATIO,
                  within_pct: float = WITHIN_PCT) -> pd.DataFrame:
    """Per profile, sensor model, variant and frame, item 3's verdict on every seed.

    ``beats both`` (better than each side camera on every seed), ``within 5 %`` (one camera
    is far better placed, mean raw totals at least ``far_ratio`` apart, and the fusion beats
    the worse one and is at most ``within_pct`` % worse than the better one on every seed) or
    ``fails``. Columns: the keys, ``raw_better_mm``, ``raw_worse_mm``, ``fused_total_mm``,
    ``vs_better_min_pct``, ``vs_worse_min_pct``, ``verdict``.
    """
    cols = ["profile", "sensor_model", "variant", "frame", "raw_better_mm", "raw_worse_mm",
            "fused_total_mm", "vs_better_min_pct", "vs_worse_min_pct", "verdict"]
    rows = []
    if table.empty:
        return pd.DataFrame(columns=cols)
    for key, g in table.groupby(["profile", "sensor_model", "variant", "frame"], sort=False):
        g = g.sort_values("raw_total_mm")
        better, worse = g.iloc[0], g.iloc[-1]
        vb, vw = float(better["improvement_min_pct"]), float(worse["improvement_min_pct"])
        if vb > 0 and vw > 0:
            verdict = "beats both"
        elif (worse["raw_total_mm"] >= far_ratio * better["raw_total_mm"] and vw > 0
              and vb >= -within_pct):
            verdict = f"within {within_pct:g} %"
        else:
            verdict = "fails"
        rows.append([*key, float(better["raw_total_mm"]), float(worse["raw_total_mm"]),
                     float(better["fused_total_mm"]), vb, vw, verdict])
    return pd.DataFrame(rows, columns=cols)


def verdict_lines(table: pd.DataFrame) -> list[str]:
    """Markdown lines listing every cell that does not beat both side cameras."""
    v = cell_verdicts(table)
    bad = v[v["verdict"] != "beats both"]
    out = [f"{int((v['verdict'] == 'beats both').sum())} of {len(v)} cells (profile, sensor, "
           f"variant, frame) beat both side cameras on every seed; "
           f"{int(v['verdict'].str.startswith('within').sum())} are within {WITHIN_PCT:g} % "
           f"of a far better placed camera (raw totals >= {FAR_BETTER_RATIO:g} x apart) and "
           f"beat the other; {int((v['verdict'] == 'fails').sum())} fail.", ""]
    if len(bad):
        out += ["| profile | sensor | variant | frame | raw better / worse (mm) | fused (mm) | "
                "vs better, worst seed % | vs worse, worst seed % | verdict |",
                "|---|---|---|---|---|---|---|---|---|"]
        for r in bad.itertuples(index=False):
            out.append(f"| {r.profile} | {r.sensor_model} | {r.variant} | {r.frame} | "
                       f"{r.raw_better_mm:.0f} / {r.raw_worse_mm:.0f} | {r.fused_total_mm:.0f} "
                       f"| {r.vs_better_min_pct:+.1f} | {r.vs_worse_min_pct:+.1f} | "
                       f"{r.verdict} |")
    return out


def markdown_table(table: pd.DataFrame) -> str:
    """The matrix as a compact markdown table: one row per profile, sensor model and
    variant; per frame the improvement over each side camera (mean [min, max] %)."""
    if table.empty:
        return "(empty)\n"
    lines = []
    head = "| profile | sensor | variant | body: raw → fused (mm) | body: improvement % | " \
           "world: raw → fused (mm) | world: improvement % |"
    lines.append(head)
    lines.append("|---|---|---|---|---|---|---|")
    keys = ["profile", "sensor_model", "variant"]
    for key, g in table.groupby(keys, sort=False):
        cells = []
        for frame in FRAMES:
            gf = g[g["frame"] == frame].sort_values("placement_deg")
            raw = " / ".join(f"{r:.0f}" for r in gf["raw_total_mm"])
            fused = f"{gf['fused_total_mm'].iloc[0]:.0f}" if len(gf) else ""
            imp = " / ".join(f"{m:+.1f} [{lo:+.1f}, {hi:+.1f}]" for m, lo, hi in zip(
                gf["improvement_pct"], gf["improvement_min_pct"], gf["improvement_max_pct"],
                strict=True))
            cells += [f"{raw} → {fused}", imp]
        lines.append("| " + " | ".join([*map(str, key), *cells]) + " |")
    return "\n".join(lines) + "\n"


def describe(result: RobustnessResult) -> list[str]:
    """The header lines of the table: what was run, on which seeds, how it is scored."""
    o = result.options
    n_fail = len(failing_cells(result.table))
    return [
        f"protocol {o.protocol}; profiles: {', '.join(result.profiles)}",
        f"seeds {', '.join(map(str, o.seeds))} (evaluation only: never used for tuning or "
        f"fitting); {o.repetitions or 'all'} repetitions per task; true clock offsets: "
        f"{'given' if o.true_offsets else 'estimated'}",
        f"variants: {', '.join(result.variants)}; improvement = (raw − fused) / raw · 100 over "
        "each side camera fused, mean [min, max] over the seeds",
        "world frame: each trial scored with the other trials' camera-to-mocap registrations "
        "(out of sample); ✗ = not better than that camera on every seed",
        f"{n_fail} of {len(result.table)} cells fail; wall time {result.elapsed_s:.0f} s "
        f"with {o.jobs} process(es)",
    ]


#: evaluation seeds of ``reproduce-paper`` (the first is the reported one); never tuning ones
PAPER_EVAL_SEEDS = (1, 2, 3, 4, 5)


MULTISEED_COLUMNS = ["quantity", "sensor_model", "column", "mean", "min", "max", "n_seeds",
                     "seeds"]


def paper_rows(table2: pd.DataFrame, table3: pd.DataFrame, improvements: pd.DataFrame,
               seed: int, variants: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Every total (Tables 2 and 3, mm) and every improvement (%) of one run, as rows
    ``quantity, sensor_model, column, value, seed`` (``variants`` restricts the fused ones)."""
    from kinect_eval.evaluation.comparison import column_id

    def keep(variant: object) -> bool:
        return variants is None or str(variant) in variants or str(variant) in ("", "all", "nan")

    rows: list[dict[str, Any]] = []
    for name, table, key in (("table2_total_mm", table2, "joint"),
                             ("table3_total_mm", table3, "segment")):
        tot = table[table[key] == "total"]
        for _, r in tot.iterrows():
            v = r["variant"] if isinstance(r["variant"], str) else ""
            if r["source"] == "fusion" and not keep(v):
                continue
            rows.append({"quantity": name, "sensor_model": r["sensor_model"],
                         "column": column_id(str(r["source"]), r["placement_deg"], v),
                         "value": float(r["mean_mm"]), "seed": seed})
    for _, r in improvements.iterrows():
        if not keep(r["variant"]):
            continue
        p = float(r["placement_deg"])
        cam = f"raw_{'m' if p < 0 else 'p'}{abs(p):g}"
        rows.append({"quantity": "improvement_pct", "sensor_model": r["sensor_model"],
                     "column": f"fusion_{r['variant']} vs {cam}",
                     "value": float(r["improvement_pct"]), "seed": seed})
    return rows


def multiseed(rows: Sequence[dict[str, Any]]) -> pd.DataFrame:
    """Mean, min and max over the seeds of every quantity; one column per seed too."""
    df = pd.DataFrame(rows)
    if df.empty:
        return pd.DataFrame(columns=MULTISEED_COLUMNS)
    seeds = sorted({int(s) for s in df["seed"]})
    out = []
    for (q, m, c), g in df.groupby(["quantity", "sensor_model", "column"], sort=False):
        row: dict[str, Any] = {"quantity": q, "sensor_model": m, "column": c,
                               "mean": g["value"].mean(), "min": g["value"].min(),
                               "max": g["value"].max(), "n_seeds": len(g),
                               "seeds": ";".join(str(int(s)) for s in sorted(g["seed"]))}
        for s in seeds:
            v = g.loc[g["seed"] == s, "value"]
            row[f"seed_{s}"] = float(v.iloc[0]) if len(v) else float("nan")
        out.append(row)
    return pd.DataFrame(out)


