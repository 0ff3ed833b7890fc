"""The shipped published numbers of Colombel et al. 2020 load and hold the §3.3 figures."""

from __future__ import annotations

import math

import pytest

from kinect_eval.errors import InputFileError
from kinect_eval.evaluation.published import (
    load_published,
    parse_published,
    placement_column,
    side_key,
)
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS


@pytest.fixture(scope="module")
def pub():
    return load_published("colombel2020")


def test_totals_confirmed_by_text(pub):
    k2 = {"raw_0": (82, 36), "raw_m80": (124, 54), "raw_p80": (149, 71),
          "fusion_H": (106, 41), "fusion_noH": (114, 36)}
    k3 = {"raw_0": (121, 85), "raw_m80": (107, 59), "raw_p80": (101, 53),
          "fusion_H": (99, 206), "fusion_noH": (84, 36)}
    for model, cols in (("kinect2", k2), ("azure_kinect", k3)):
        for col, cell in cols.items():
            assert pub.table2(model, col, "total") == cell, (model, col)
    assert pub.table3("kinect2", "raw", "total") == (37, 19)
    assert pub.table3("azure_kinect", "fusion_noH", "total") == (20, 4)


def test_lost_cells_are_absent_not_invented(pub):
    for j in RETAINED_JOINTS:
        assert pub.table2("kinect2", "raw_0", j) is None
        assert pub.table2("azure_kinect", "raw_0", j) is not None
        for col in ("raw_m80", "raw_p80", "fusion_H", "fusion_noH"):
            assert pub.table2("kinect2", col, j) is not None
    for s in SEGMENTS:
        for model in ("kinect2", "azure_kinect"):
            for col in ("raw", "fusion_H", "fusion_noH"):
                assert pub.table3(model, col, s) is not None


def test_cells_the_text_quotes(pub):
    # §3.3: left elbow/wrist 121 mm for Fusion H, 201 and 183 mm for Fusion !H
    assert pub.table2("kinect2", "fusion_H", "elbow_l")[0] == 121
    assert pub.table2("kinect2", "fusion_H", "wrist_l")[0] == 121
    assert pub.table2("kinect2", "fusion_noH", "elbow_l")[0] == 201
    assert pub.table2("kinect2", "fusion_noH", "wrist_l")[0] == 183
    assert pub.table2("kinect2", "raw_m80", "elbow_l") == (55, 28)
    assert pub.table2("kinect2", "raw_p80", "elbow_l") == (270, 165)
    # feet SD under Kinect 3 Fusion H
    assert pub.table2("azure_kinect", "fusion_H", "foot_r")[1] == 1187
    assert pub.table2("azure_kinect", "fusion_H", "foot_l")[1] == 1259
    # "Arm R" of Table 3 is the forearm
    assert pub.table3("kinect2", "raw", "forearm_r") == (14, 12)


def test_improvements(pub):
    expect = {("kinect2", "H"): (14.6, 28.9), ("kinect2", "noH"): (8.0, 23.4),
              ("azure_kinect", "noH"): (21.4, 16.8), ("azure_kinect", "H"): (7.6, 2.2)}
    for (model, var), (m, p) in expect.items():
        assert pub.improvement(model, var, "m80") == m
        assert pub.improvement(model, var, "p80") == p
        # consistent with the published totals to the rounding of the totals
        for side, val in (("m80", m), ("p80", p)):
            raw = pub.table2(model, f"raw_{side}", "total")[0]
            fused = pub.table2(model, f"fusion_{var}", "total")[0]
            assert math.isclose((raw - fused) / raw * 100, val, abs_tol=0.6)


def test_table3_total_is_mean_of_segments(pub):
    for model in ("kinect2", "azure_kinect"):
        means = [pub.table3(model, "raw", s)[0] for s in SEGMENTS]
        assert abs(sum(means) / len(means) - pub.table3(model, "raw", "total")[0]) < 1.0


def test_column_names():
    assert placement_column(0.0) == "raw_0"
    assert placement_column(-80.0) == "raw_m80"
    assert placement_column(80) == "raw_p80"
    assert side_key(-80.0) == "m80"


def test_bad_file_is_named(tmp_path):
    p = tmp_path / "x.toml"
    with pytest.raises(InputFileError, match="unknown row 'elbow'"):
        parse_published(p, {"table2": {"kinect2": {"raw_0": {"elbow": [1, 2]}}}})
    with pytest.raises(InputFileError, match="unknown column"):
        parse_published(p, {"table2": {"kinect2": {"raw_45": {"neck": [1, 2]}}}})
    with pytest.raises(InputFileError, match=r"\[mean_mm, sd_mm\]"):
        parse_published(p, {"table3": {"kinect2": {"raw": {"hip_r": [1]}}}})
    with pytest.raises(InputFileError, match="unknown sensor model"):
        parse_published(p, {"table2": {"kinect1": {}}})
    p.write_text("[table2.kinect2.raw_0]\nneck = [1, 2]\n")
    assert load_published(p).table2("kinect2", "raw_0", "neck") == (1.0, 2.0)
