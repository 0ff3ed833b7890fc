"""A cohort's statistics over subjects, from each session's summary table: between-subject
mean, SD and bootstrap CI, fused against each raw side camera (paired differences, Wilcoxon
and paired t), segment lengths against the reference (Bland–Altman, ICC(2,1) and ICC(3,1));
in :mod:`kinect_eval.evaluation.cohort_stats`' terms. The joint angles
(:mod:`kinect_eval.evaluation.angles`, quantity ``joint_angle_error``) get the same three:
the between-subject bias and RMSE, fused against raw on each subject's RMSE, and each
subject's mean angle against the reference's on the same frames. The sessions are run by
:mod:`kinect_eval.pipeline.cohort`."""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kinect_eval.evaluation.cohort_stats import (
    bland_altman,
    bootstrap_ci,
    icc,
    paired_comparison,
    rmse,
)
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS
from kinect_eval.session.cohort import Cohort

__all__ = ["ANGLE_QUANTITY", "REFERENCE", "SERIES_KEYS", "STATS_COLUMNS", "CohortResult",
           "CohortTables",
           "SessionOutcome", "aggregate", "series_label", "subject_summary"]

#: columns identifying a series (one camera placement, or one fusion variant, or the mocap)
SERIES_KEYS = ["sensor_model", "source", "placement_deg", "variant"]


@dataclass
class SessionOutcome:
    """What a task sends back: the subject's summary table, or why it failed."""

    subject: str
    ok: bool
    summary: pd.DataFrame | None = None
    error: str = ""
    attempts: int = 1
    elapsed_s: float = 0.0
    worker: str = ""
    inputs: dict[str, str] = field(default_factory=dict)
    session_timings_s: dict[str, Any] = field(default_factory=dict)


@dataclass
class CohortTables:
    table2: pd.DataFrame
    table3: pd.DataFrame
    stats: pd.DataFrame
    subjects: pd.DataFrame  # the per-subject summaries, concatenated
    #: joint-angle errors over subjects, per series and angle (:func:`aggregate`)
    table4: pd.DataFrame = field(default_factory=pd.DataFrame)


@dataclass
class CohortResult:
    cohort: Cohort
    outcomes: list[SessionOutcome]
    tables: CohortTables
    summary: dict[str, Any]
    out_dir: Path | None = None

    @property
    def failed(self) -> list[SessionOutcome]:
        return [o for o in self.outcomes if not o.ok]

    @property
    def table2(self) -> pd.DataFrame:
        return self.tables.table2

    @property
    def table3(self) -> pd.DataFrame:
        return self.tables.table3

    @property
    def stats(self) -> pd.DataFrame:
        return self.tables.stats


def _summary_rows(subject: str, base: dict[str, Any], quantity: str, values_m: np.ndarray,
                  labels: Sequence[str]) -> list[dict[str, Any]]:
    from kinect_eval.evaluation.evaluate import summarise_columns, total_row

    mm = np.asarray(values_m, dtype=float) * 1000.0
    mean, sd, n = summarise_columns(mm)
    rows = []
    for k, lab in enumerate(labels):
        rows.append({"subject": subject, **base, "quantity": quantity, "item": lab,
                     "mean_mm": float(mean[k]), "sd_mm": float(sd[k]),
                     "rmse_mm": rmse(mm[:, k]), "n_frames": int(n[k])})
    if quantity != "segment_length":
        tm, ts = total_row(mean, sd)
        rows.append({"subject": subject, **base, "quantity": quantity, "item": "total",
                     "mean_mm": tm, "sd_mm": ts, "rmse_mm": rmse(mm),
                     "n_frames": int(mm.shape[0])})
    return rows


def subject_summary(subject: str, trials: Sequence[Any]) -> pd.DataFrame:
    """One subject's table from its run's :class:`~kinect_eval.pipeline.run.TrialResult` s.

    Rows: per series (each raw camera placement, each fusion variant, and the mocap
    ``reference`` for segment lengths) and per joint or segment, over all frames of all
    trials: ``mean_mm``, ``sd_mm`` (over frames), ``rmse_mm``, ``n_frames``. Quantities:
    ``joint_error`` and ``segment_error`` (with a ``total`` row as the paper's: mean of the
    per-item means and SDs; its RMSE over all items' frames) and ``segment_length``; and
    ``joint_angle_error`` per angle (degrees, :func:`_angle_summary_rows`: ``mean_deg``,
    ``sd_deg``, ``rmse_deg``, ``mean_abs_deg``, ``mean_angle_deg``, ``reference_angle_deg``,
    ``n_frames``; the ``_mm`` columns empty there, as the ``_deg`` ones on the other rows).
    """
    from kinect_eval.evaluation.evaluate import group_evaluations, sensor_model_order

    raw, fus = group_evaluations(trials)
    rows: list[dict[str, Any]] = []
    segs = list(SEGMENTS)
    groups: list[tuple[dict[str, Any], Sequence[Any]]] = [
        ({"sensor_model": model, "source": "raw", "placement_deg": float(placement),
          "variant": ""}, cams)
        for (model, placement), cams in sorted(
            raw.items(), key=lambda kv: (sensor_model_order(kv[0][0]), kv[0][1]))]
    groups += [({"sensor_model": model, "source": "fusion", "placement_deg": np.nan,
                 "variant": variant}, fs)
               for (model, variant), fs in sorted(fus.items(),
                                                  key=lambda kv: sensor_model_order(kv[0][0]))]
    for base, evals in groups:
        rows += _summary_rows(subject, base, "joint_error",
                              np.concatenate([e.joint_err_m for e in evals]), RETAINED_JOINTS)
        rows += _summary_rows(subject, base, "segment_error",
                              np.concatenate([e.seg_err_m for e in evals]), segs)
        rows += _summary_rows(subject, base, "segment_length",
                              np.concatenate([e.seg_len_m for e in evals]), segs)
    ref = [t.reference_seg_len_m for t in trials if t.reference_seg_len_m is not None]
    if ref:
        base = {"sensor_model": "mocap", "source": "reference", "placement_deg": np.nan,
                "variant": ""}
        rows += _summary_rows(subject, base, "segment_length", np.concatenate(ref), segs)
    for base, evals in groups:
        rows += _angle_summary_rows(subject, base, evals)
    return pd.DataFrame(rows)


def _angle_summary_rows(subject: str, base: dict[str, Any], evals: Sequence[Any]
                        ) -> list[dict[str, Any]]:
    """One series' ``joint_angle_error`` rows: per angle, over the frames Table 4 scores
    (:func:`kinect_eval.evaluation.evaluate.table4_errors_deg`), the error's ``mean_deg``
    (bias), ``sd_deg``, ``rmse_deg``, ``mean_abs_deg``, and the mean angle of the series
    (``mean_angle_deg``) and of the reference on the same frames (``reference_angle_deg``)."""
    from kinect_eval.evaluation.angles import ANGLES, angle_error_stats
    from kinect_eval.evaluation.evaluate import table4_errors_deg

    errs, angles = [], []
    for ev in evals:
        e = table4_errors_deg(ev)
        if e is None:
            continue
        errs.append(e)
        ang = np.nan if ev.angles_deg is None else np.asarray(ev.angles_deg, dtype=float)
        angles.append(np.where(np.isfinite(e), ang, np.nan))
    if not errs:
        return []
    err, ang = np.concatenate(errs), np.concatenate(angles)
    st = angle_error_stats(err)
    mean_angle = angle_error_stats(ang)["mean_deg"]
    return [{"subject": subject, **base, "quantity": "joint_angle_error", "item": a,
             "mean_deg": float(st["mean_deg"][k]), "sd_deg": float(st["sd_deg"][k]),
             "rmse_deg": float(st["rmse_deg"][k]), "mean_abs_deg": float(st["mean_abs_deg"][k]),
             "mean_angle_deg": float(mean_angle[k]),
             "reference_angle_deg": float(mean_angle[k] - st["mean_deg"][k]),
             "n_frames": int(st["n_frames"][k])}
            for k, a in enumerate(ANGLES)]


def _rng(seed: int, key: str) -> np.random.Generator:
    """A generator per statistic, from the cohort seed and the statistic's name (so that the
    CI of one quantity does not depend on which others were computed)."""
    return np.random.default_rng([int(seed), zlib.crc32(key.encode("utf-8"))])


def series_label(r: Any, *, degree: str = "", reference: str = "mocap reference") -> str:
    """A series' name: ``kinect2 raw -80`` (``degree`` appended to the angle), ``kinect2
    fusion H``, or ``reference`` for the mocap rows."""
    if r["source"] == "raw":
        return f"{r['sensor_model']} raw {float(r['placement_deg']):+.0f}{degree}"
    if r["source"] == "fusion":
        return f"{r['sensor_model']} fusion {r['variant']}"
    return reference


def _item_order(quantity: str) -> list[str]:
    return [*RETAINED_JOINTS, "total"] if quantity == "joint_error" else [*SEGMENTS, "total"]


#: the per-subject columns a :class:`_Cube` indexes (those the subjects' table has)
_CUBE_COLUMNS = ("mean_mm", "sd_mm", "rmse_mm", "mean_deg", "sd_deg", "rmse_deg",
                 "mean_abs_deg", "mean_angle_deg", "reference_angle_deg")


class _Cube:
    """The subjects' table indexed once: per (quantity, series label, item), the per-subject
    values (``mean_mm``, ``sd_mm``, ``rmse_mm``; for the angles the ``_deg`` columns,
    :data:`_CUBE_COLUMNS`) as arrays in the order of ``ids`` (NaN where a subject has no
    value); the series of each quantity in order of first appearance."""

    def __init__(self, subjects: pd.DataFrame, ids: Sequence[str]) -> None:
        self.ids = list(ids)
        labels = [series_label(r) for r in
                  subjects[SERIES_KEYS].to_dict("records")]
        df = subjects.assign(_series=labels)
        self.series: dict[str, list[str]] = {}
        self.meta: dict[str, dict[str, Any]] = {}
        for rec in df[[*SERIES_KEYS, "_series", "quantity"]].drop_duplicates(
                ["_series", "quantity"]).to_dict("records"):
            self.series.setdefault(str(rec["quantity"]), []).append(str(rec["_series"]))
            self.meta[str(rec["_series"])] = {k: rec[k] for k in SERIES_KEYS}
        self.cells: dict[tuple[str, str, str], dict[str, np.ndarray]] = {}
        pos = {sid: i for i, sid in enumerate(self.ids)}
        value_cols = [c for c in _CUBE_COLUMNS if c in df.columns]
        for (q, ser, item), g in df.groupby(["quantity", "_series", "item"], sort=False):
            idx = np.array([pos[x] for x in g["subject"]], dtype=int)
            cell = {}
            for col in value_cols:
                v = np.full(len(self.ids), np.nan)
                v[idx] = g[col].to_numpy(float)
                cell[col] = v
            self.cells[(str(q), str(ser), str(item))] = cell

    def get(self, quantity: str, series: str, item: str) -> dict[str, np.ndarray] | None:
        return self.cells.get((quantity, series, item))


def _between_rows(cohort: Cohort, cube: _Cube, quantity: str
                  ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Cohort table rows and tidy statistic rows: the between-subject summary of
    ``quantity`` for every series and item."""
    table: list[dict[str, Any]] = []
    tidy: list[dict[str, Any]] = []
    label = "joint" if quantity == "joint_error" else "segment"
    for ser in cube.series.get(quantity, []):
        meta = cube.meta[ser]
        for item in _item_order(quantity):
            cell = cube.get(quantity, ser, item)
            if cell is None:
                continue
            means, rmses, within = cell["mean_mm"], cell["rmse_mm"], cell["sd_mm"]
            n = int(np.isfinite(means).sum())
            key = f"{quantity}|{ser}|{item}"
            lo, hi = bootstrap_ci(means, _rng(cohort.seed, key + "|mean"),
                                  n_resamples=cohort.n_bootstrap, confidence=cohort.confidence)
            rlo, rhi = bootstrap_ci(rmses, _rng(cohort.seed, key + "|rmse"),
                                    n_resamples=cohort.n_bootstrap,
                                    confidence=cohort.confidence)
            mean = float(np.nanmean(means)) if n else np.nan
            sd = float(np.nanstd(means, ddof=1)) if n > 1 else np.nan
            rm = float(np.nanmean(rmses)) if np.isfinite(rmses).any() else np.nan
            wsd = float(np.nanmean(within)) if np.isfinite(within).any() else np.nan
            table.append({**meta, label: item, "n_subjects": n, "mean_mm": mean,
                          "between_sd_mm": sd, "ci_low_mm": lo, "ci_high_mm": hi,
                          "within_sd_mm": wsd, "rmse_mm": rm, "rmse_ci_low_mm": rlo,
                          "rmse_ci_high_mm": rhi})
            common = {"analysis": "between_subjects", "quantity": quantity, **meta,
                      "versus": "", "item": item, "n_subjects": n}
            tidy += [
                {**common, "statistic": "mean_mm", "value": mean, "ci_low": lo, "ci_high": hi},
                {**common, "statistic": "between_sd_mm", "value": sd},
                {**common, "statistic": "within_sd_mm", "value": wsd},
                {**common, "statistic": "rmse_mm", "value": rm, "ci_low": rlo,
                 "ci_high": rhi},
            ]
    return table, tidy


def _paired_rows(cohort: Cohort, cube: _Cube, fused_placements: Mapping[str, set[float]]
                 ) -> list[dict[str, Any]]:
    """Each fusion variant against each raw camera of its sensor model at a fused placement
    (the protocol's side cameras), per joint and total: fused minus raw, per subject."""
    out: list[dict[str, Any]] = []
    series = cube.series.get("joint_error", [])
    for fser in series:
        fmeta = cube.meta[fser]
        if fmeta["source"] != "fusion":
            continue
        model = str(fmeta["sensor_model"])
        for rser in series:
            rmeta = cube.meta[rser]
            if rmeta["source"] != "raw" or rmeta["sensor_model"] != model:
                continue
            if float(rmeta["placement_deg"]) not in fused_placements.get(model, set()):
                continue
            for item in _item_order("joint_error"):
                fc, rc = cube.get("joint_error", fser, item), cube.get("joint_error", rser, item)
                if fc is None or rc is None:
                    continue
                key = f"paired|{fser}|{rser}|{item}"
                pc = paired_comparison(fc["mean_mm"], rc["mean_mm"], _rng(cohort.seed, key),
                                       n_resamples=cohort.n_bootstrap,
                                       confidence=cohort.confidence)
                common = {"analysis": "fused_minus_raw", "quantity": "joint_error", **fmeta,
                          "versus": rser, "item": item, "n_subjects": pc.n_subjects}
                out += [
                    {**common, "statistic": "mean_diff_mm", "value": pc.mean_diff,
                     "ci_low": pc.ci_low, "ci_high": pc.ci_high},
                    {**common, "statistic": "sd_diff_mm", "value": pc.sd_diff},
                    {**common, "statistic": "wilcoxon_W", "value": pc.wilcoxon_statistic},
                    {**common, "statistic": "wilcoxon_p", "value": pc.wilcoxon_p},
                    {**common, "statistic": "paired_t", "value": pc.t_statistic},
                    {**common, "statistic": "paired_t_p", "value": pc.t_p},
                ]
    return out


REFERENCE = "mocap reference"


def _agreement_rows(cube: _Cube) -> list[dict[str, Any]]:
    """Segment lengths of every camera and fusion variant against the mocap reference, per
    segment over subjects (each subject's mean length): Bland–Altman and ICC."""
    out: list[dict[str, Any]] = []
    for ser in cube.series.get("segment_length", []):
        if ser == REFERENCE:
            continue
        meta = cube.meta[ser]
        for seg in SEGMENTS:
            sc, rc = cube.get("segment_length", ser, seg), cube.get("segment_length",
                                                                   REFERENCE, seg)
            if sc is None or rc is None:
                continue
            a, b = sc["mean_mm"], rc["mean_mm"]
            ba = bland_altman(a, b)
            ic = icc(np.column_stack([a, b]))
            common = {"analysis": "agreement_with_reference", "quantity": "segment_length",
                      **meta, "versus": REFERENCE, "item": seg, "n_subjects": ba.n_subjects}
            out += [
                {**common, "statistic": "ba_bias_mm", "value": ba.bias},
                {**common, "statistic": "ba_sd_mm", "value": ba.sd},
                {**common, "statistic": "ba_loa_low_mm", "value": ba.loa_low},
                {**common, "statistic": "ba_loa_high_mm", "value": ba.loa_high},
                {**common, "statistic": "icc2_1", "value": ic["icc2_1"]},
                {**common, "statistic": "icc3_1", "value": ic["icc3_1"]},
            ]
    return out


STATS_COLUMNS = ["analysis", "quantity", *SERIES_KEYS, "versus", "item", "statistic", "value",
                 "ci_low", "ci_high", "n_subjects"]


def aggregate(cohort: Cohort, outcomes: Sequence[SessionOutcome],
              fused_placements: Mapping[str, Iterable[float]] | None = None) -> CohortTables:
    """The cohort tables from the successful outcomes (sorted by subject, so the executor and
    the completion order do not matter).

    ``table2`` (joint errors) and ``table3`` (segment-length errors, with the mean lengths and
    the reference's): per series and item, over subjects, ``mean_mm`` (of the per-subject
    means), ``between_sd_mm``, its bootstrap CI ``ci_low_mm``/``ci_high_mm``,
    ``within_sd_mm`` (the mean of the per-subject SDs over frames: the paper's ± SD),
    ``rmse_mm`` (mean of the per-subject RMSE) and its CI. ``stats``: tidy, one row per
    quantity (:data:`STATS_COLUMNS`). ``fused_placements``: per sensor model, the raw
    placements each fusion variant is compared with (default: every one but 0°)."""
    ok = sorted((o for o in outcomes if o.ok and o.summary is not None),
                key=lambda o: o.subject)
    if not ok:
        empty = pd.DataFrame()
        return CohortTables(empty, empty, pd.DataFrame(columns=STATS_COLUMNS), empty)
    subjects = pd.concat([o.summary for o in ok if o.summary is not None], ignore_index=True)
    cube = _Cube(subjects, [o.subject for o in ok])
    if fused_placements is None:
        raw = subjects[subjects["source"] == "raw"]
        places: dict[str, set[float]] = {}
        for m, p in zip(raw["sensor_model"], raw["placement_deg"], strict=True):
            if float(p) != 0.0:
                places.setdefault(str(m), set()).add(float(p))
    else:
        places = {str(k): {float(p) for p in v} for k, v in fused_placements.items()}
    t2, s2 = _between_rows(cohort, cube, "joint_error")
    t3, s3 = _between_rows(cohort, cube, "segment_error")
    table3 = pd.DataFrame(t3)
    if not table3.empty:
        mean_len, ref_len = [], []
        for r in table3.to_dict("records"):
            c = cube.get("segment_length", series_label(r), str(r["segment"]))
            rc = cube.get("segment_length", REFERENCE, str(r["segment"]))
            mean_len.append(float(np.nanmean(c["mean_mm"])) if c is not None else np.nan)
            ref_len.append(float(np.nanmean(rc["mean_mm"])) if rc is not None else np.nan)
        table3["mean_length_mm"] = mean_len
        table3["reference_length_mm"] = ref_len
    t4, s4 = _angle_between_rows(cohort, cube)
    stats_rows = (s2 + s3 + _paired_rows(cohort, cube, places) + _agreement_rows(cube) + s4
                  + _angle_paired_rows(cohort, cube, places) + _angle_agreement_rows(cube))
    stats_df = pd.DataFrame(stats_rows).reindex(columns=STATS_COLUMNS)
    return CohortTables(table2=pd.DataFrame(t2), table3=table3, stats=stats_df,
                        subjects=subjects, table4=pd.DataFrame(t4))


# --------------------------------------------------------------------------- joint angles

ANGLE_QUANTITY = "joint_angle_error"


def _angle_items(cube: _Cube, series: str) -> list[str]:
    from kinect_eval.evaluation.angles import ANGLES

    return [a for a in ANGLES if cube.get(ANGLE_QUANTITY, series, a) is not None]


def _angle_between_rows(cohort: Cohort, cube: _Cube
                        ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Per series and angle over subjects: the bias (mean of the per-subject mean errors)
    with its bootstrap CI, its between-subject SD, the within-subject SD (mean of the
    per-subject SDs), the RMSE (mean of the per-subject RMSEs) with its CI; as cohort table
    rows and tidy statistic rows."""
    table: list[dict[str, Any]] = []
    tidy: list[dict[str, Any]] = []
    for ser in cube.series.get(ANGLE_QUANTITY, []):
        meta = cube.meta[ser]
        for item in _angle_items(cube, ser):
            cell = cube.get(ANGLE_QUANTITY, ser, item)
            assert cell is not None
            bias, rmses = cell["mean_deg"], cell["rmse_deg"]
            n = int(np.isfinite(bias).sum())
            key = f"{ANGLE_QUANTITY}|{ser}|{item}"
            ci = [bootstrap_ci(v, _rng(cohort.seed, key + tag), n_resamples=cohort.n_bootstrap,
                               confidence=cohort.confidence)
                  for v, tag in ((bias, "|mean"), (rmses, "|rmse"))]
            mean = float(np.nanmean(bias)) if n else np.nan
            sd = float(np.nanstd(bias, ddof=1)) if n > 1 else np.nan
            wsd = (float(np.nanmean(cell["sd_deg"])) if np.isfinite(cell["sd_deg"]).any()
                   else np.nan)
            rm = float(np.nanmean(rmses)) if np.isfinite(rmses).any() else np.nan
            table.append({**meta, "angle": item, "n_subjects": n, "mean_deg": mean,
                          "between_sd_deg": sd, "ci_low_deg": ci[0][0], "ci_high_deg": ci[0][1],
                          "within_sd_deg": wsd, "rmse_deg": rm, "rmse_ci_low_deg": ci[1][0],
                          "rmse_ci_high_deg": ci[1][1]})
            common = {"analysis": "between_subjects", "quantity": ANGLE_QUANTITY, **meta,
                      "versus": "", "item": item, "n_subjects": n}
            tidy += [
                {**common, "statistic": "mean_deg", "value": mean, "ci_low": ci[0][0],
                 "ci_high": ci[0][1]},
                {**common, "statistic": "between_sd_deg", "value": sd},
                {**common, "statistic": "within_sd_deg", "value": wsd},
                {**common, "statistic": "rmse_deg", "value": rm, "ci_low": ci[1][0],
                 "ci_high": ci[1][1]},
            ]
    return table, tidy


def _angle_paired_rows(cohort: Cohort, cube: _Cube, fused_placements: Mapping[str, set[float]]
                       ) -> list[dict[str, Any]]:
    """Each fusion variant against each raw camera of its sensor model at a fused placement,
    per angle, on each subject's RMSE (fused minus raw: negative, the fusion is closer to the
    reference; a bias difference would not say which is better)."""
    out: list[dict[str, Any]] = []
    series = cube.series.get(ANGLE_QUANTITY, [])
    for fser in series:
        fmeta = cube.meta[fser]
        if fmeta["source"] != "fusion":
            continue
        model = str(fmeta["sensor_model"])
        for rser in series:
            rmeta = cube.meta[rser]
            if (rmeta["source"] != "raw" or rmeta["sensor_model"] != model
                    or float(rmeta["placement_deg"]) not in fused_placements.get(model, set())):
                continue
            for item in _angle_items(cube, fser):
                fc, rc = cube.get(ANGLE_QUANTITY, fser, item), cube.get(ANGLE_QUANTITY, rser, item)
                if fc is None or rc is None:
                    continue
                pc = paired_comparison(fc["rmse_deg"], rc["rmse_deg"],
                                       _rng(cohort.seed, f"paired|{ANGLE_QUANTITY}|{fser}|"
                                                         f"{rser}|{item}"),
                                       n_resamples=cohort.n_bootstrap,
                                       confidence=cohort.confidence)
                common = {"analysis": "fused_minus_raw", "quantity": ANGLE_QUANTITY, **fmeta,
                          "versus": rser, "item": item, "n_subjects": pc.n_subjects}
                out += [
                    {**common, "statistic": "rmse_diff_deg", "value": pc.mean_diff,
                     "ci_low": pc.ci_low, "ci_high": pc.ci_high},
                    {**common, "statistic": "sd_diff_deg", "value": pc.sd_diff},
                    {**common, "statistic": "wilcoxon_W", "value": pc.wilcoxon_statistic},
                    {**common, "statistic": "wilcoxon_p", "value": pc.wilcoxon_p},
                    {**common, "statistic": "paired_t", "value": pc.t_statistic},
                    {**common, "statistic": "paired_t_p", "value": pc.t_p},
                ]
    return out


def _angle_agreement_rows(cube: _Cube) -> list[dict[str, Any]]:
    """Each camera's and fusion variant's per-subject mean angle against the reference's mean
    on the same frames, per angle over subjects: Bland–Altman and ICC (quantity
    ``joint_angle``)."""
    out: list[dict[str, Any]] = []
    for ser in cube.series.get(ANGLE_QUANTITY, []):
        meta = cube.meta[ser]
        for item in _angle_items(cube, ser):
            cell = cube.get(ANGLE_QUANTITY, ser, item)
            assert cell is not None
            a, b = cell["mean_angle_deg"], cell["reference_angle_deg"]
            ba = bland_altman(a, b)
            ic = icc(np.column_stack([a, b]))
            common = {"analysis": "agreement_with_reference", "quantity": "joint_angle",
                      **meta, "versus": REFERENCE, "item": item, "n_subjects": ba.n_subjects}
            out += [
                {**common, "statistic": "ba_bias_deg", "value": ba.bias},
                {**common, "statistic": "ba_sd_deg", "value": ba.sd},
                {**common, "statistic": "ba_loa_low_deg", "value": ba.loa_low},
                {**common, "statistic": "ba_loa_high_deg", "value": ba.loa_high},
                {**common, "statistic": "icc2_1", "value": ic["icc2_1"]},
                {**common, "statistic": "icc3_1", "value": ic["icc3_1"]},
            ]
    return out


