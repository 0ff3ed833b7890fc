"""The many-seed baseline summary (kinect_eval.evaluation.robustness.baseline_summary)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kinect_eval.evaluation.robustness import baseline_summary


def test_baseline_summary_counts_the_negative_seeds():
    rows = []
    imp = {1000: 5.0, 1001: -1.5, 1002: 3.0, 1003: -0.2}
    for seed, v in imp.items():
        for frame in ("body", "world"):
            rows.append({"profile": "baseline", "seed": seed, "sensor_model": "kinect2",
                         "variant": "H", "placement_deg": -80.0, "frame": frame,
                         "raw_total_mm": 100.0, "fused_total_mm": 100.0 - v,
                         "improvement_pct": v if frame == "body" else abs(v)})
    out = baseline_summary(pd.DataFrame(rows)).set_index("frame")
    body, world = out.loc["body"], out.loc["world"]
    assert body["n_seeds"] == 4 and body["n_negative"] == 2 and body["worst_seed"] == 1001
    assert body["improvement_pct"] == np.mean(list(imp.values()))
    assert (body["improvement_min_pct"], body["improvement_max_pct"]) == (-1.5, 5.0)
    assert world["n_negative"] == 0
