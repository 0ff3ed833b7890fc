"""Accuracy of a skeleton against the reference: per-frame errors and their summaries.

Pure functions on arrays. Every skeleton (raw camera, fused, reference) goes through the same
functions: joint-position error is the Euclidean distance to the reference joint centre after
both skeletons are expressed in their own body frame (paper §2.4, ``frame="body"``) or directly
in a common frame (``frame="world"``); segment-length error is the absolute difference of the
segment lengths (:func:`kinect_eval.segments.segment_lengths`).

Summaries follow the paper's tables: a joint's cell is mean ± SD over all evaluated frames of
all trials; the ``total`` row is the mean over joints of the per-joint means and the mean over
joints of the per-joint SDs (this reproduces the paper's totals from its per-joint cells, e.g.
Kinect 3 at 0°: the mean of the 15 per-joint means is 121 mm, as published).

:func:`build_tables` turns a run's trial results into the tidy tables (Tables 2 and 3, the
improvements, per-trial breakdowns, the long table of lengths behind Fig. 4, and Table 4: the
joint-angle errors of :mod:`kinect_eval.evaluation.angles` on the frames Table 2 uses), and
:func:`by_task` pools per-trial cells by task with
:func:`kinect_eval.evaluation.comparison.pool_stats`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from kinect_eval.evaluation.angles import ANGLES, angle_error_stats, table2_frames
from kinect_eval.evaluation.comparison import pool_stats
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS
from kinect_eval.reference.bodyframe import to_body_frame
from kinect_eval.results import CameraEval, FusedEval, TrialResult
from kinect_eval.segments import segment_lengths

__all__ = ["SEGMENT_NAMES", "TABLE4_COLUMNS", "build_tables", "by_task", "group_evaluations",
           "improvement_pct", "improvements_table", "joint_errors_m", "joint_table",
           "long_lengths", "segment_errors_m", "select", "sensor_model_order",
           "summarise_columns", "table4_by_task", "table4_errors_deg", "total_row",
           "trunk_direction_difference_deg"]


def select(positions_m: np.ndarray, names: Sequence[str], wanted: Sequence[str]) -> np.ndarray:
    """``(N, K, 3)`` columns ``wanted`` of a ``(N, J, 3)`` skeleton; NaN for absent names."""
    names = list(names)
    out = np.full((positions_m.shape[0], len(wanted), 3), np.nan)
    for k, w in enumerate(wanted):
        if w in names:
            out[:, k] = positions_m[:, names.index(w)]
    return out


def joint_errors_m(
    estimate_m: np.ndarray,
    estimate_names: Sequence[str],
    reference_m: np.ndarray,
    reference_names: Sequence[str],
    *,
    joints: Sequence[str] = RETAINED_JOINTS,
    frame: str = "body",
) -> np.ndarray:
    """``(N, K)`` Euclidean error (metres) of each joint in ``joints``, frame by frame.

    ``estimate_m`` and ``reference_m`` are ``(N, ., 3)`` on the same time samples. With
    ``frame="body"`` each is first expressed in its own body frame; with ``"world"`` they must
    already be in one frame. NaN where either side is missing.
    """
    if frame not in ("body", "world"):
        raise ValueError(f"frame must be 'body' or 'world', not {frame!r}")
    est = np.asarray(estimate_m, dtype=float)
    ref = np.asarray(reference_m, dtype=float)
    if est.shape[0] != ref.shape[0]:
        raise ValueError(f"estimate has {est.shape[0]} frames, reference {ref.shape[0]}")
    if frame == "body":
        est = to_body_frame(est, estimate_names)
        ref = to_body_frame(ref, reference_names)
    e = select(est, estimate_names, joints)
    r = select(ref, reference_names, joints)
    return np.sqrt(np.sum((e - r) ** 2, axis=2))


def trunk_direction_difference_deg(
    estimate_m: np.ndarray,
    estimate_names: Sequence[str],
    reference_m: np.ndarray,
    reference_names: Sequence[str],
) -> np.ndarray:
    """``(N,)`` angle (degrees) between the estimate's trunk direction (spine base -> neck)
    and the reference's, frame by frame; both ``(N, ., 3)`` in one frame (the world frame:
    a camera after its registration to the mocap). NaN where a joint is missing.

    The body frame of the evaluation (:mod:`kinect_eval.reference.bodyframe`) takes its y
    axis from this direction, so a difference of ``d`` radians moves a joint at distance
    ``r`` from the spine base by about ``r d`` in the body frame (docs/reference.md).
    """
    def trunk(p: np.ndarray, names: Sequence[str]) -> np.ndarray:
        names = list(names)
        if "spine_base" not in names or "neck" not in names:
            return np.full((np.asarray(p).shape[0], 3), np.nan)
        q = np.asarray(p, dtype=float)
        return q[:, names.index("neck")] - q[:, names.index("spine_base")]

    a = trunk(estimate_m, estimate_names)
    b = trunk(reference_m, reference_names)
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"estimate has {a.shape[0]} frames, reference {b.shape[0]}")
    with np.errstate(invalid="ignore", divide="ignore"):
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        dot = np.sum(a * b, axis=1)
        return np.degrees(np.arctan2(cross, dot))  # NaN where either is NaN


def segment_errors_m(
    estimate_m: np.ndarray,
    estimate_names: Sequence[str],
    reference_m: np.ndarray,
    reference_names: Sequence[str],
) -> tuple[np.ndarray, np.ndarray]:
    """Segment lengths of the estimate and their absolute errors against the reference.

    Returns ``(lengths_m, abs_errors_m)``, each ``(N, 14)`` in the order of
    :data:`kinect_eval.joints.SEGMENTS`. Frame-independent.
    """
    est = segment_lengths(estimate_m, estimate_names)
    ref = segment_lengths(reference_m, reference_names)
    lengths = np.stack([est[s] for s in SEGMENTS], axis=1)
    ref_l = np.stack([ref[s] for s in SEGMENTS], axis=1)
    return lengths, np.abs(lengths - ref_l)


def summarise_columns(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-column mean, SD (ddof=0) and count of the finite values of a ``(N, K)`` array."""
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    n = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(finite, v, 0.0).sum(axis=0)
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        dev = np.where(finite, v - mean, 0.0)
        sd = np.where(n > 0, np.sqrt((dev * dev).sum(axis=0) / np.maximum(n, 1)), np.nan)
    return mean, sd, n


def total_row(mean: np.ndarray, sd: np.ndarray) -> tuple[float, float]:
    """The ``total`` cell: mean of the per-joint means and of the per-joint SDs (NaN skipped)."""
    m = np.asarray(mean, dtype=float)
    s = np.asarray(sd, dtype=float)
    ok = np.isfinite(m) & np.isfinite(s)
    if not ok.any():
        return float("nan"), float("nan")
    return float(m[ok].mean()), float(s[ok].mean())


def improvement_pct(raw_total_mm: float, fused_total_mm: float) -> float:
    """The paper's improvement: ``(raw - fused) / raw * 100``."""
    return float((raw_total_mm - fused_total_mm) / raw_total_mm * 100.0)


# --------------------------------------------------------------------------- run tables


SEGMENT_NAMES: tuple[str, ...] = tuple(SEGMENTS)


def _rows(
    base: dict[str, Any], values_m: np.ndarray, labels: Sequence[str], key: str,
    extra_sd_m: np.ndarray | None = None,
) -> list[dict[str, Any]]:
    # per-frame errors may be stored as float32; the statistics are accumulated in float64
    mean, sd, n = summarise_columns(np.asarray(values_m, dtype=float) * 1000.0)
    rows = []
    for k, lab in enumerate(labels):
        row = {**base, key: lab, "mean_mm": mean[k], "sd_mm": sd[k], "n_frames": int(n[k])}
        if extra_sd_m is not None:
            row["length_sd_mm"] = extra_sd_m[k] * 1000.0
        rows.append(row)
    tm, ts = total_row(mean, sd)
    total = {**base, key: "total", "mean_mm": tm, "sd_mm": ts,
             "n_frames": int(values_m.shape[0])}
    if extra_sd_m is not None:
        total["length_sd_mm"] = float(np.nanmean(extra_sd_m)) * 1000.0
    rows.append(total)
    return rows


def _length_sd(lengths_m: np.ndarray) -> np.ndarray:
    return summarise_columns(np.asarray(lengths_m, dtype=float))[1]


def _raw_base(sensor_model: str, placement: float) -> dict[str, Any]:
    return {"sensor_model": sensor_model, "source": "raw", "placement_deg": placement,
            "variant": ""}


def _fused_base(sensor_model: str, variant: str) -> dict[str, Any]:
    return {"sensor_model": sensor_model, "source": "fusion", "placement_deg": np.nan,
            "variant": variant}


def group_evaluations(trials: Sequence[TrialResult]
                      ) -> tuple[dict[tuple[str, float], list[CameraEval]],
                                 dict[tuple[str, str], list[FusedEval]]]:
    """The trials' raw cameras by (sensor model, placement) and fused variants by (sensor
    model, variant), in trial order."""
    raw: dict[tuple[str, float], list[CameraEval]] = {}
    fus: dict[tuple[str, str], list[FusedEval]] = {}
    for t in trials:
        for c in t.cameras:
            raw.setdefault((c.sensor_model, c.placement_deg), []).append(c)
        for f in t.fused:
            fus.setdefault((f.sensor_model, f.variant), []).append(f)
    return raw, fus


def sensor_model_order(sensor_model: str) -> int:
    return 0 if sensor_model == "kinect2" else 1


def _joint_err(e: CameraEval | FusedEval, frame: str | None) -> np.ndarray:
    """``e``'s per-frame joint errors in ``frame`` (None: the run's frame, ``joint_err_m``)."""
    if frame is None:
        return e.joint_err_m
    if frame not in e.joint_err_by_frame:
        raise KeyError(f"no {frame!r}-frame joint errors for {type(e).__name__} "
                       f"{getattr(e, 'sensor_id', getattr(e, 'variant', ''))}")
    return e.joint_err_by_frame[frame]


def _cells(base: dict[str, Any], evals: Sequence[CameraEval | FusedEval],
           t2: list[dict[str, Any]] | None, t3: list[dict[str, Any]] | None,
           frame: str | None = None) -> None:
    """Append the Table 2 (when ``t2`` is given, joint errors in ``frame``) and Table 3
    (when ``t3`` is given) rows of ``evals`` pooled."""
    if t2 is not None:
        err = np.concatenate([_joint_err(e, frame) for e in evals])
        t2 += _rows(base, err, RETAINED_JOINTS, "joint")
    if t3 is None:
        return
    seg = np.concatenate([e.seg_err_m for e in evals])
    lengths = np.concatenate([e.seg_len_m for e in evals])
    t3 += _rows(base, seg, SEGMENT_NAMES, "segment", _length_sd(lengths))


def _sorted_groups(trials: Sequence[TrialResult]
                   ) -> tuple[list[tuple[tuple[str, float], list[CameraEval]]],
                              list[tuple[tuple[str, str], list[FusedEval]]]]:
    raw, fus = group_evaluations(trials)
    return (sorted(raw.items(), key=lambda kv: (sensor_model_order(kv[0][0]), kv[0][1])),
            sorted(fus.items(), key=lambda kv: sensor_model_order(kv[0][0])))


def joint_table(trials: Sequence[TrialResult], frame: str | None = None) -> pd.DataFrame:
    """Table 2 of ``trials`` with the joint errors of ``frame`` (``"body"``, ``"world"``;
    None: each evaluation's ``joint_err_m``, the run's frame): the rows of
    :func:`build_tables`'s ``table2``."""
    raw, fus = _sorted_groups(trials)
    t2: list[dict[str, Any]] = []
    for (model, placement), cams in raw:
        _cells(_raw_base(model, placement), cams, t2, None, frame)
    for (model, variant), fs in fus:
        _cells(_fused_base(model, variant), fs, t2, None, frame)
    return pd.DataFrame(t2)


def improvements_table(trials: Sequence[TrialResult], table2: pd.DataFrame) -> pd.DataFrame:
    """The paper's improvements: each fusion variant's Table 2 total against each raw camera
    it fused (columns ``sensor_model, variant, placement_deg, raw_total_mm, fused_total_mm,
    improvement_pct``)."""
    fused_placements: dict[str, set[float]] = {}
    for t in trials:
        placement_of = {c.sensor_id: c.placement_deg for c in t.cameras}
        for f in t.fused:
            fused_placements.setdefault(f.sensor_model, set()).update(
                placement_of[s] for s in f.sensors)
    imp: list[dict[str, Any]] = []
    totals = table2[table2["joint"] == "total"] if not table2.empty else table2
    for _, frow in (totals[totals["source"] == "fusion"].iterrows() if not totals.empty
                    else iter(())):
        sides = fused_placements.get(frow["sensor_model"], set())
        raws = totals[(totals["source"] == "raw")
                      & (totals["sensor_model"] == frow["sensor_model"])
                      & totals["placement_deg"].isin(sides)]
        for _, r in raws.iterrows():
            imp.append({
                "sensor_model": frow["sensor_model"], "variant": frow["variant"],
                "placement_deg": r["placement_deg"], "raw_total_mm": r["mean_mm"],
                "fused_total_mm": frow["mean_mm"],
                "improvement_pct": improvement_pct(r["mean_mm"], frow["mean_mm"]),
            })
    return pd.DataFrame(imp, columns=["sensor_model", "variant", "placement_deg",
                                      "raw_total_mm", "fused_total_mm", "improvement_pct"])


def build_tables(trials: Sequence[TrialResult]) -> dict[str, pd.DataFrame]:
    """Tables 2 and 3, improvements and the per-trial breakdowns from trial results (joint
    errors in the run's frame; :func:`joint_table` gives Table 2 in another)."""
    raw, fus = _sorted_groups(trials)
    table2 = joint_table(trials)
    t3: list[dict[str, Any]] = []
    for (model, placement), cams in raw:
        _cells(_raw_base(model, placement), cams, None, t3)
    # Paper Table 3 pools raw data "independently of the placement".
    for model in sorted({m for (m, _), _ in raw}, key=sensor_model_order):
        cams = [c for (m, _), cs in raw if m == model for c in cs]
        _cells({**_raw_base(model, np.nan), "variant": "all"}, cams, None, t3)
    for (model, variant), fs in fus:
        _cells(_fused_base(model, variant), fs, None, t3)
    table3 = pd.DataFrame(t3)
    improvements = improvements_table(trials, table2)

    by2: list[dict[str, Any]] = []
    by3: list[dict[str, Any]] = []
    for t in trials:
        tb = {"trial": t.trial_id, "task": t.task}
        for c in t.cameras:
            _cells({**tb, **_raw_base(c.sensor_model, c.placement_deg)}, [c], by2, by3)
        for f in t.fused:
            _cells({**tb, **_fused_base(f.sensor_model, f.variant)}, [f], by2, by3)

    raw_seen, fus_seen = group_evaluations(trials)  # first-seen order, as Fig. 4 draws them
    parts = [(model, "raw", c.seg_len_m) for (model, _), cams in raw_seen.items()
             for c in cams]
    parts += [(model, variant, f.seg_len_m) for (model, variant), fs in fus_seen.items()
              for f in fs]
    parts += [("mocap", "reference", t.reference_seg_len_m) for t in trials
              if t.reference_seg_len_m is not None]
    t4: list[dict[str, Any]] = []
    for (model, placement), cams in sorted(
            raw, key=lambda kv: (sensor_model_order(kv[0][0]), kv[0][1])):
        t4 += _angle_rows(_raw_base(model, placement), cams)
    for (model, variant), fs in sorted(fus, key=lambda kv: sensor_model_order(kv[0][0])):
        t4 += _angle_rows(_fused_base(model, variant), fs)
    by4: list[dict[str, Any]] = []
    for t in trials:
        tb = {"trial": t.trial_id, "task": t.task}
        for c in t.cameras:
            by4 += _angle_rows({**tb, **_raw_base(c.sensor_model, c.placement_deg)}, [c])
        for f in t.fused:
            by4 += _angle_rows({**tb, **_fused_base(f.sensor_model, f.variant)}, [f])
    return {"table2": table2, "table3": table3, "improvements": improvements,
            "table2_by_trial": pd.DataFrame(by2), "table3_by_trial": pd.DataFrame(by3),
            "lengths": long_lengths(parts),
            "table4": pd.DataFrame(t4, columns=TABLE4_COLUMNS),
            "table4_by_trial": pd.DataFrame(by4, columns=["trial", "task", *TABLE4_COLUMNS])}


# --------------------------------------------------------------------------- Table 4

#: Columns of Table 4 (joint-angle errors, degrees): per series and angle, the error
#: ``skeleton − reference`` over the frames Table 2 scores: its mean (the bias), SD (over
#: frames, ddof 0), RMSE, mean absolute value and the frames counted.
TABLE4_COLUMNS = ["sensor_model", "source", "placement_deg", "variant", "angle", "mean_deg",
                  "sd_deg", "rmse_deg", "mean_abs_deg", "n_frames"]


def table4_errors_deg(ev: CameraEval | FusedEval) -> np.ndarray | None:
    """``(N, A)`` joint-angle errors (degrees, float64, :data:`ANGLES` order) of one camera or
    fused variant on the frames Table 2 uses (:func:`kinect_eval.evaluation.angles.
    table2_frames` of its ``joint_err_m``, the run's frame), NaN on the others; None when the
    evaluation has no angles."""
    if ev.angle_err_deg is None:
        return None
    err = np.asarray(ev.angle_err_deg, dtype=float)
    return np.where(table2_frames(ev.joint_err_m), err, np.nan)


def _angle_rows(base: dict[str, Any], evals: Sequence[CameraEval | FusedEval]
                ) -> list[dict[str, Any]]:
    """Table 4 rows of ``evals`` pooled (one per angle); none when they have no angles."""
    errs = [e for e in (table4_errors_deg(ev) for ev in evals) if e is not None]
    if not errs:
        return []
    st = angle_error_stats(np.concatenate(errs))
    return [{**base, "angle": a, "mean_deg": float(st["mean_deg"][k]),
             "sd_deg": float(st["sd_deg"][k]), "rmse_deg": float(st["rmse_deg"][k]),
             "mean_abs_deg": float(st["mean_abs_deg"][k]), "n_frames": int(st["n_frames"][k])}
            for k, a in enumerate(ANGLES)]


def table4_by_task(table4_by_trial: pd.DataFrame) -> pd.DataFrame:
    """Table 4 per task, pooled from its per-trial cells weighted by their frame counts: the
    mean and SD as :func:`by_task` pools them (frame-weighted mean, SD by the law of total
    variance), the RMSE as the root of the frame-weighted mean square, the mean absolute error
    frame-weighted; cells without frames are left out. Vectorised over the groups."""
    cols = ["task", *TABLE4_COLUMNS[:5]]
    out_cols = [*cols, *TABLE4_COLUMNS[5:]]
    if table4_by_trial.empty:
        return pd.DataFrame(columns=out_cols)
    df = table4_by_trial
    gid = df.groupby(cols, sort=False, dropna=False).ngroup().to_numpy()
    k = int(gid.max()) + 1
    m, sd, rmse, mabs = (df[c].to_numpy(float) for c in
                         ("mean_deg", "sd_deg", "rmse_deg", "mean_abs_deg"))
    n = df["n_frames"].to_numpy(float).clip(min=0)
    w = np.where((n > 0) & np.isfinite(m) & np.isfinite(sd), n, 0.0)

    def wsum(v: np.ndarray, weights: np.ndarray) -> np.ndarray:
        return np.bincount(gid, np.where(weights > 0, weights * v, 0.0), minlength=k)

    tw = np.bincount(gid, w, minlength=k)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = wsum(m, w) / tw
        second = wsum(sd * sd + m * m, w) / tw
        pooled_sd = np.sqrt(np.maximum(second - mean * mean, 0.0))
        wr = np.where((n > 0) & np.isfinite(rmse), n, 0.0)
        pooled_rmse = np.sqrt(wsum(rmse * rmse, wr) / np.bincount(gid, wr, minlength=k))
        wa = np.where((n > 0) & np.isfinite(mabs), n, 0.0)
        pooled_abs = wsum(mabs, wa) / np.bincount(gid, wa, minlength=k)
    first = np.unique(gid, return_index=True)[1]
    out = df.iloc[first][cols].reset_index(drop=True)
    out["mean_deg"], out["sd_deg"] = mean, np.where(tw > 0, pooled_sd, np.nan)
    out["rmse_deg"], out["mean_abs_deg"] = pooled_rmse, pooled_abs
    out["n_frames"] = tw.astype(int)
    return out[out_cols]


def long_lengths(parts: Sequence[tuple[str, str, np.ndarray]]) -> pd.DataFrame:
    """The long table of segment lengths behind Fig. 4: one row per finite sample of each
    ``(sensor_model, series, (N, 14) lengths in SEGMENTS order)``, columns ``sensor_model,
    series, segment`` (categorical: a long recording has millions of rows) and ``length_m``
    (metres, float32: its samples are only drawn, as Fig. 4's boxes, and float32 holds a
    length to 0.1 µm)."""
    models = list(dict.fromkeys(m for m, _, _ in parts))
    series = list(dict.fromkeys(s for _, s, _ in parts))
    codes: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    for m, s, lengths_m in parts:
        n = lengths_m.shape[0]
        flat = np.asarray(lengths_m, dtype=np.float32).reshape(-1)
        keep = np.isfinite(flat)
        seg = np.tile(np.arange(len(SEGMENT_NAMES), dtype=np.int16), n)[keep]
        codes.append((np.full(seg.size, models.index(m), np.int16),
                      np.full(seg.size, series.index(s), np.int16), seg, flat[keep]))
    if not codes:
        return pd.DataFrame(columns=["sensor_model", "series", "segment", "length_m"])

    def cat(k: int, names: Sequence[str]) -> pd.Categorical:
        dtype = pd.CategoricalDtype(categories=list(names))
        return pd.Categorical.from_codes(np.concatenate([c[k] for c in codes]).astype(np.int64),
                                         dtype=dtype)

    return pd.DataFrame({"sensor_model": cat(0, models), "series": cat(1, series),
                         "segment": cat(2, SEGMENT_NAMES),
                         "length_m": np.concatenate([c[3] for c in codes])})


def by_task(table_by_trial: pd.DataFrame, key: str) -> pd.DataFrame:
    """Per-task breakdown: the per-trial cells of each task pooled, weighted by their frame
    counts (:func:`kinect_eval.evaluation.comparison.pool_stats`: frame-weighted mean, SD by the
    law of
    total variance)."""
    if table_by_trial.empty:
        return table_by_trial
    cols = ["task", "sensor_model", "source", "placement_deg", "variant", key]
    rows = []
    for keys, g in table_by_trial.groupby(cols, sort=False, dropna=False):
        mean, sd, n = pool_stats(zip(g["mean_mm"], g["sd_mm"], g["n_frames"].clip(lower=0),
                                     strict=True))
        rows.append((*keys, mean, sd, int(n)))
    return pd.DataFrame(rows, columns=[*cols, "mean_mm", "sd_mm", "n_frames"])
