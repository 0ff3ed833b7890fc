"""The filter's consistency as a run-time contract: each fused run's NIS against a band.

Every fused variant of every trial records, per camera and for the fused update, its mean
normalised innovation squared per measurement row over the trial and the 95 % chi-square
interval of that mean for a filter whose R and Q describe the data
(:meth:`kinect_eval.fusion.engine.FusionResult.nis_summary`). That interval is narrow (a
trial has tens of thousands of rows: 0.98-1.02) and assumes white measurement errors; a
depth camera's are not white. The contract is therefore a documented band, :data:`NIS_BAND`
= 0.25-4, derived, not tuned:

* with white errors and the right R, the mean NIS per row is 1;
* with the right R but errors that persist over frames (the biases and slow errors that
  dominate a Kinect's, Table 2 of the paper), the innovation against the prediction only
  sees the part of a camera's error that changed or that the other camera does not share:
  for two equal cameras whose errors are constant over the frames, ``nu ~ (e_a - e_b) / 2``
  of variance ``sigma^2 / 2`` against ``S = H P- H^T + R >= 1.5 sigma^2``, a mean NIS of at
  most 1/3;
* so a correctly sized R gives a mean NIS between about 1/3 and 1, and the band takes a
  factor 4 either side of 1 (the innovations' SD within a factor 2 of the filter's):
  below 0.25, R is too large for the cameras (e.g. the heuristics of ``H`` dividing R by
  weights well below 1: 0.1-0.3 on the simulated sessions); above 4, too small (R four
  times too small by variance, as when a camera's far-side joints are three times noisier
  than their flag says).

Outside the band, R does not describe the cameras, and the run says so, naming the trial,
the camera and the variant.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

__all__ = ["NIS_BAND", "consistency_summary", "warning_lines"]

#: the band of the mean NIS per measurement row within which a fused run counts as consistent
NIS_BAND: tuple[float, float] = (0.25, 4.0)


def consistency_summary(trials: Iterable[Any], band: tuple[float, float] = NIS_BAND
                        ) -> dict[str, Any]:
    """What ``run.json`` records under ``consistency``: the band, and per sensor model and
    variant the cameras' mean NIS per row (over all the run's trials: sum of NIS over sum of
    rows), its range over trials, and every (trial, camera) outside the band.

    ``trials``: :class:`kinect_eval.results.TrialResult` (their ``fused[*].nis``)."""
    lo, hi = band
    per: dict[str, dict[str, Any]] = {}
    for t in trials:
        for f in t.fused:
            key = f"{f.sensor_model}/{f.variant}"
            d = per.setdefault(key, {"sensor_model": f.sensor_model, "variant": f.variant,
                                     "nis_sum": 0.0, "rows": 0, "trial_means": [],
                                     "outside": []})
            for sensor, s in (f.nis or {}).items():
                if sensor == "fused":
                    continue
                m = float(s["mean_nis_per_row"])
                d["nis_sum"] += m * int(s["rows"])
                d["rows"] += int(s["rows"])
                d["trial_means"].append(m)
                if not lo <= m <= hi:
                    d["outside"].append({"trial": t.trial_id, "sensor": sensor,
                                         "mean_nis_per_row": m})
    out = []
    for d in per.values():
        means = d.pop("trial_means")
        rows = d.pop("rows")
        total = d.pop("nis_sum")
        d["mean_nis_per_row"] = total / rows if rows else None
        d["min_trial_sensor"] = min(means) if means else None
        d["max_trial_sensor"] = max(means) if means else None
        d["consistent"] = not d["outside"]
        out.append(d)
    return {"band": [lo, hi], "by_variant": out}


def warning_lines(summary: dict[str, Any]) -> list[str]:
    """One sentence per sensor model and variant outside the band (for the terminal and the
    report), naming its trials, cameras and variant."""
    lo, hi = summary["band"]
    lines = []
    for d in summary["by_variant"]:
        if d["consistent"]:
            continue
        bad: Sequence[dict[str, Any]] = d["outside"]
        vals = [b["mean_nis_per_row"] for b in bad]
        where = ", ".join(f"{b['trial']}/{b['sensor']} {b['mean_nis_per_row']:.2f}"
                          for b in bad)
        why = ("R larger than the cameras' errors" if max(vals) < lo else
               "R smaller than the cameras' errors" if min(vals) > hi else
               "R does not describe the cameras")
        lines.append(f"{d['sensor_model']} fusion {d['variant']}: mean NIS per row outside "
                     f"{lo:g}-{hi:g} ({why}) in {len(bad)} trial/camera(s): {where}")
    return lines
