"""The NIS contract (kinect_eval.evaluation.consistency) on hand-made trial summaries."""

from __future__ import annotations

from types import SimpleNamespace as NS

import pytest

from kinect_eval.evaluation.consistency import consistency_summary, warning_lines


def _fused(model, variant, **nis):
    return NS(sensor_model=model, variant=variant,
              nis={"fused": {"mean_nis_per_row": 9.0, "rows": 10},
                   **{k: {"mean_nis_per_row": m, "rows": r} for k, (m, r) in nis.items()}})


def test_outside_the_band_is_named_and_inside_is_not():
    trials = [NS(trial_id="t1", fused=[_fused("kinect2", "H", a=(0.1, 100), b=(0.2, 300)),
                                       _fused("kinect2", "noH", a=(1.0, 100), b=(3.9, 300))]),
              NS(trial_id="t2", fused=[_fused("kinect2", "H", a=(0.6, 100), b=(0.2, 100)),
                                       _fused("kinect2", "noH", a=(0.25, 100), b=(4.0, 100))])]
    s = consistency_summary(trials)
    assert s["band"] == [0.25, 4.0]
    by = {d["variant"]: d for d in s["by_variant"]}
    assert by["noH"]["consistent"] and not by["noH"]["outside"]  # the band's ends are in
    h = by["H"]
    assert not h["consistent"]
    assert [(o["trial"], o["sensor"]) for o in h["outside"]] == [("t1", "a"), ("t1", "b"),
                                                                  ("t2", "b")]
    # pooled over trials and cameras by rows (the fused update's own NIS is not a camera's)
    want = (0.1 * 100 + 0.2 * 300 + 0.6 * 100 + 0.2 * 100) / 600
    assert h["mean_nis_per_row"] == pytest.approx(want)
    assert (h["min_trial_sensor"], h["max_trial_sensor"]) == (0.1, 0.6)
    lines = warning_lines(s)
    assert len(lines) == 1
    assert lines[0].startswith("kinect2 fusion H: mean NIS per row outside 0.25-4")
    assert "t1/a 0.10" in lines[0] and "t2/b 0.20" in lines[0]
    assert "R larger than the cameras' errors" in lines[0]


def test_a_narrower_band_flags_more():
    trials = [NS(trial_id="t", fused=[_fused("azure_kinect", "noH", a=(3.0, 10))])]
    assert consistency_summary(trials)["by_variant"][0]["consistent"]
    s = consistency_summary(trials, band=(0.8, 1.25))
    assert not s["by_variant"][0]["consistent"]
    assert "R smaller than the cameras' errors" in warning_lines(s)[0]


def test_the_report_line_marks_the_inconsistent_variant():
    from kinect_eval.report.figures import consistency_lines

    trials = [NS(trial_id="t1", fused=[_fused("kinect2", "H", a=(0.1, 100), b=(0.2, 300)),
                                       _fused("kinect2", "noH", a=(1.0, 100), b=(1.2, 300))])]
    lines = consistency_lines({"consistency": consistency_summary(trials)})
    assert len(lines) == 1 and lines[0].startswith("Consistency, Kinect 2")
    assert "H 0.17 ✗ (cameras 0.10-0.20)" in lines[0]
    assert "noH 1.15." in lines[0] and "noH 1.15 ✗" not in lines[0]
    assert consistency_lines({}) == []
