"""comparison_markdown: every published cell beside the reproduced one, with the difference."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from kinect_eval.evaluation.comparison import (
    best_columns,
    cell_map,
    column_id,
    column_label,
    comparison_markdown,
    pool_stats,
    row_label,
)
from kinect_eval.evaluation.published import load_published
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS

PLACE = {"raw_0": 0.0, "raw_m80": -80.0, "raw_p80": 80.0}
RAW_OFF, FUS_OFF, SD_OFF = 5.0, -3.0, 2.0


@pytest.fixture(scope="module")
def pub():
    return load_published()


def _rows(pub, table):
    rows, cols = [], []
    models = ("kinect2", "azure_kinect")
    names = (*RETAINED_JOINTS, "total") if table == 2 else (*SEGMENTS, "total")
    colnames = ("raw_0", "raw_m80", "raw_p80", "fusion_H", "fusion_noH") if table == 2 else (
        "raw", "fusion_H", "fusion_noH")
    for m in models:
        for c in colnames:
            for j in names:
                cell = pub.table2(m, c, j) if table == 2 else pub.table3(m, c, j)
                base = cell if cell is not None else (50.0, 10.0)  # lost cells: any value
                raw = c.startswith("raw")
                off = RAW_OFF if raw else FUS_OFF
                rows.append({
                    "sensor_model": m,
                    "source": "raw" if raw else "fusion",
                    "placement_deg": PLACE.get(c, np.nan),
                    "variant": ("all" if c == "raw" else "") if raw else c.split("_", 1)[1],
                    ("joint" if table == 2 else "segment"): j,
                    "mean_mm": base[0] + off, "sd_mm": base[1] + SD_OFF, "n_frames": 100,
                })
            cols.append(c)
    return pd.DataFrame(rows)


def _improvements(pub):
    rows = []
    for m in ("kinect2", "azure_kinect"):
        for v in ("H", "noH"):
            for p in (-80.0, 80.0):
                side = "raw_m80" if p < 0 else "raw_p80"
                raw = pub.table2(m, side, "total")[0] + RAW_OFF
                fused = pub.table2(m, f"fusion_{v}", "total")[0] + FUS_OFF
                rows.append({"sensor_model": m, "variant": v, "placement_deg": p,
                             "raw_total_mm": raw, "fused_total_mm": fused,
                             "improvement_pct": (raw - fused) / raw * 100})
    rows.append({"sensor_model": "kinect2", "variant": "H_gate", "placement_deg": -80.0,
                 "raw_total_mm": 100.0, "fused_total_mm": 120.0, "improvement_pct": -20.0})
    return pd.DataFrame(rows)


def _section(md, title_start, after=""):
    i = md.index(title_start, md.index(after) if after else 0)
    j = md.find("\n### ", i + 1)
    k = md.find("\n## ", i + 1)
    ends = [e for e in (j, k) if e >= 0]
    return md[i:min(ends) if ends else len(md)]


def test_every_published_cell_with_its_difference(pub):
    md = comparison_markdown(_rows(pub, 2), _rows(pub, 3), _improvements(pub), pub)
    n_checked = 0
    for m, mlabel in (("kinect2", "Kinect 2"), ("azure_kinect", "Kinect 3 (Azure)")):
        for c in ("raw_0", "raw_m80", "raw_p80", "fusion_H", "fusion_noH"):
            sec = _section(md, f"### {mlabel}, {column_label(c)}:", after="## Table 2")
            assert ("FITTED" in sec.splitlines()[0]) == c.startswith("raw")
            assert ("PREDICTION" in sec.splitlines()[0]) == c.startswith("fusion")
            for j in (*RETAINED_JOINTS, "total"):
                cell = pub.table2(m, c, j)
                line = next(ln for ln in sec.splitlines() if ln.startswith(f"| {row_label(j)} |"))
                if cell is None:
                    assert "n/a (lost in extraction)" in line
                    continue
                off = RAW_OFF if c.startswith("raw") else FUS_OFF
                assert f"| {cell[0]:g} ± {cell[1]:g} |" in line
                assert f"| {cell[0] + off:.1f} ± {cell[1] + SD_OFF:.1f} |" in line
                assert line.endswith(f"| {off:+.1f} | {SD_OFF:+.1f} |")
                n_checked += 1
        for c in ("raw", "fusion_H", "fusion_noH"):
            sec = _section(md, f"### {mlabel}, {column_label(c)}:", after="## Table 3")
            for s in (*SEGMENTS, "total"):
                cell = pub.table3(m, c, s)
                line = next(ln for ln in sec.splitlines() if ln.startswith(f"| {row_label(s)} |"))
                off = RAW_OFF if c == "raw" else FUS_OFF
                assert line.endswith(f"| {off:+.1f} | {SD_OFF:+.1f} |"), line
                n_checked += 1
    # 10 columns x 16 rows minus Kinect 2's 15 lost 0° cells, + 6 x 15 for Table 3
    assert n_checked == 160 - 15 + 90
    assert md.count("n/a (lost in extraction)") >= 15


def test_improvements_and_summary(pub):
    md = comparison_markdown(_rows(pub, 2), _rows(pub, 3), _improvements(pub), pub)
    impr = md[md.index("## Improvements"):]
    for pct in ("14.6 %", "28.9 %", "21.4 %", "16.8 %", "8.0 %", "23.4 %", "7.6 %", "2.2 %"):
        assert pct in impr
    # Kinect 2 Fusion H vs -80: raw 129, fused 103 -> 20.155 %, paper 14.6 -> +5.6 points
    line = next(ln for ln in impr.splitlines()
                if ln.startswith("| Kinect 2 | Fusion H | −80° |"))
    assert "| 20.2 % | 14.6 % | +5.6 |" in line
    assert "not in the paper" in impr  # our own H_gate variant
    summary = md[md.index("## Summary"):md.index("## Table 2")]
    # fitted cells differ by exactly RAW_OFF, predicted by |FUS_OFF|
    assert "FITTED cells 5.0 mm over 81 cells, PREDICTED cells 3.0 mm over 64 cells" in summary
    assert "FITTED cells 5.0 mm over 30 cells, PREDICTED cells 3.0 mm over 60 cells" in summary
    assert "The paper: 8 of 8 improvements positive. The reproduction: 8 of 8." in summary
    assert "| 2 | Kinect 2 | −80° | FITTED | 129.0 ± 56.0 | 124 ± 54 | +5.0 | +2.0 |" in summary
    assert "| 3 | Kinect 3 (Azure) | Fusion !H | PREDICTION | 17.0 ± 6.0 | 20 ± 4 |" in summary
    assert "Kinect 2: the better fusion is Fusion H" in summary
    assert "as in the paper" in summary
    assert ("| Kinect 2 | Fusion H_gate | −80° | 100.0 | 120.0 | -20.0 % | not in the paper |"
            in impr)
    assert "## Reproduced columns the paper does not have" not in md


def test_own_variants_listed_apart(pub):
    t2 = _rows(pub, 2)
    extra = pd.DataFrame([{"sensor_model": "azure_kinect", "source": "fusion",
                           "placement_deg": np.nan, "variant": "noH_gate_rts", "joint": "total",
                           "mean_mm": 77.0, "sd_mm": 30.0, "n_frames": 10}])
    md = comparison_markdown(pd.concat([t2, extra]), _rows(pub, 3), _improvements(pub), pub)
    tail = md[md.index("## Reproduced columns the paper does not have"):]
    assert "| 2 | Kinect 3 (Azure) | Fusion noH_gate_rts | 77.0 ± 30.0 |" in tail


def test_table3_raw_pooled_from_placements_when_no_pooled_rows(pub):
    t3 = _rows(pub, 3)
    t3 = t3[t3["variant"] != "all"]
    # two placements, unequal frames: pooled mean is frame-weighted
    extra = []
    for p, add, n in ((-80.0, 0.0, 100), (80.0, 20.0, 300)):
        for s in (*SEGMENTS, "total"):
            cell = pub.table3("kinect2", "raw", s)
            extra.append({"sensor_model": "kinect2", "source": "raw", "placement_deg": p,
                          "variant": np.nan, "segment": s, "mean_mm": cell[0] + add,
                          "sd_mm": 0.0, "n_frames": n})
    md = comparison_markdown(_rows(pub, 2), pd.concat([t3, pd.DataFrame(extra)]),
                             _improvements(pub), pub)
    sec = _section(md, "### Kinect 2, raw (all):", after="## Table 3")
    assert "pooled here" in sec
    line = next(ln for ln in sec.splitlines() if ln.startswith("| Clavicle R |"))
    # mean = 13 + 0.75 * 20 = 28; sd = sqrt(0.25*0.75)*20 = 8.66
    assert "| 28.0 ± 8.7 | 13 ± 15 | +15.0 | -6.3 |" in line


def test_pool_stats_law_of_total_variance(rng):
    a = rng.normal(10, 2, 400)
    b = rng.normal(30, 5, 100)
    st = pool_stats([(a.mean(), a.std(), 400), (b.mean(), b.std(), 100)])
    both = np.concatenate([a, b])
    assert math.isclose(st[0], both.mean(), rel_tol=1e-12)
    assert math.isclose(st[1], both.std(), rel_tol=1e-12)
    assert st[2] == 500


def test_best_columns_paper_rule():
    # facing camera excluded even when it is the smallest
    assert best_columns({"raw_0": 10, "raw_m80": 40, "raw_p80": 30, "fusion_H": 31}) == {"raw_p80"}
    # displayed ties are all bold (Kinect 3 Hip L: 27 and 27)
    assert best_columns({"raw_m80": 28, "raw_p80": 27.2, "fusion_noH": 26.8}) == {
        "raw_p80", "fusion_noH"}
    assert best_columns({"raw_0": 5.0, "fusion_H": float("nan")}) == frozenset()


def test_column_ids_and_labels():
    assert column_id("raw", -80.0, "") == "raw_m80"
    assert column_id("raw", 80.0, float("nan")) == "raw_p80"
    assert column_id("raw", float("nan"), "all") == "raw"
    assert column_id("fusion", float("nan"), "noH_gate_rts") == "fusion_noH_gate_rts"
    assert column_label("fusion_noH") == "Fusion !H"
    assert column_label("raw_m80") == "−80°"
    assert row_label("upper_arm_l") == "Upper Arm L"


def test_cell_map_pools_two_cameras_at_one_placement():
    df = pd.DataFrame([
        {"sensor_model": "kinect2", "source": "raw", "placement_deg": 0.0, "variant": "",
         "joint": "neck", "mean_mm": 10.0, "sd_mm": 0.0, "n_frames": 1},
        {"sensor_model": "kinect2", "source": "raw", "placement_deg": 0.0, "variant": "",
         "joint": "neck", "mean_mm": 20.0, "sd_mm": 0.0, "n_frames": 3},
    ])
    m, sd, n = cell_map(df, "joint")["kinect2"]["raw_0"]["neck"]
    assert (m, n) == (17.5, 4) and math.isclose(sd, math.sqrt(0.25 * 0.75) * 10)


def test_missing_column_is_a_clear_error(pub):
    from kinect_eval.errors import KinectEvalError

    with pytest.raises(KinectEvalError, match="lacks column"):
        comparison_markdown(pd.DataFrame({"joint": []}), _rows(pub, 3), _improvements(pub), pub)


def test_tables_read_back_from_csv(pub, tmp_path):
    """The tables as the pipeline writes them (blank variants become NaN on reading)."""
    t2, t3, impr = _rows(pub, 2), _rows(pub, 3), _improvements(pub)
    impr = pd.concat([impr, pd.DataFrame([{
        "sensor_model": "kinect2", "variant": "H", "placement_deg": 0.0, "raw_total_mm": 87.0,
        "fused_total_mm": 103.0, "improvement_pct": -18.39}])])
    for name, df in (("t2", t2), ("t3", t3), ("i", impr)):
        df.to_csv(tmp_path / f"{name}.csv", index=False, float_format="%.3f")
    back = [pd.read_csv(tmp_path / f"{n}.csv") for n in ("t2", "t3", "i")]
    assert back[0]["variant"].isna().any()
    assert comparison_markdown(*back, pub) == comparison_markdown(t2, t3, impr, pub)
    md = comparison_markdown(*back, pub)
    assert "| Kinect 2 | Fusion H | 0° | 87.0 | 103.0 | -18.4 % | not in the paper | – |" in md


def test_labels_follow_the_seed_s_provenance(pub):
    from kinect_eval.evaluation.comparison import Provenance, multiseed_markdown

    args = (_rows(pub, 2), _rows(pub, 3), _improvements(pub), pub)
    tuned = comparison_markdown(*args, provenance=Provenance(seed=0, fit_seed=0,
                                                             tuning_seeds=(0,)))
    pred = comparison_markdown(*args, provenance=Provenance(seed=3, fit_seed=0,
                                                            tuning_seeds=(0,)))
    assert "Kinect 2, Fusion H: TUNED" in tuned and "PREDICTION" not in tuned
    assert "Kinect 2, Fusion H: PREDICTION" in pred and "TUNED (" not in pred
    assert "seed 3" in pred and "fitted to this column, on seed 0; this is seed 3" in pred
    assert "| TUNED |" in tuned and "| PREDICTION |" in pred     # the totals table
    ms = pd.DataFrame([{"quantity": "improvement_pct", "sensor_model": "kinect2",
                        "column": "fusion_H vs raw_m80", "mean": 10.0, "min": -4.0,
                        "max": 20.0, "n_seeds": 5, "seeds": "1;2;3;4;5"},
                       {"quantity": "table2_total_mm", "sensor_model": "kinect2",
                        "column": "raw_p80", "mean": 150.0, "min": 140.0, "max": 160.0,
                        "n_seeds": 5, "seeds": "1;2;3;4;5"}])
    sec = multiseed_markdown(ms, pub, Provenance(seed=1, tuning_seeds=(0,)))
    assert "Seeds 1, 2, 3, 4, 5" in sec
    assert "| Improvement [%] | Kinect 2 | Fusion H vs −80° | PREDICTION | 10.0 | -4.0 | 20.0 " \
           "| 14.6 |" in sec
    assert "| Table 2 total [mm] | Kinect 2 | +80° | FITTED | 150.0 | 140.0 | 160.0 | 149 |" \
        in sec
