"""The world frame beside the body frame: ``run`` writes Table 2 and the improvements in the
world frame whatever ``--frame`` says, the report's first page gives both totals, and
``run.json`` records each camera's trunk-direction difference to the mocap."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from kinect_eval.evaluation.evaluate import trunk_direction_difference_deg
from kinect_eval.pipeline.run import RunOptions, run_session
from kinect_eval.report.figures import totals_rows, trunk_rows, trunk_summary_line
from kinect_eval.simulate import simulate_session


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[Path, object, object]:
    root = tmp_path_factory.mktemp("world") / "session"
    simulate_session(root, protocol="colombel2020", seed=8, tasks=["squat"], repetitions=1,
                     true_offsets=True)
    out = root.parent / "out"
    body = run_session(root, out, RunOptions(variants=("H",), jobs=1))
    world = run_session(root, None, RunOptions(variants=("H",), jobs=1, frame="world"))
    return out, body, world


def test_world_tables_are_written_beside_the_body_ones(runs) -> None:
    out, body, world = runs
    t2 = pd.read_csv(out / "table2_joint_errors.csv")
    t2w = pd.read_csv(out / "table2_joint_errors_world.csv")
    assert list(t2w.columns) == list(t2.columns)
    # the world file is what --frame world puts in table2_joint_errors.csv
    np.testing.assert_allclose(t2w["mean_mm"], world.table2["mean_mm"], atol=6e-4)
    np.testing.assert_allclose(t2["mean_mm"], body.table2["mean_mm"], atol=6e-4)
    assert (t2w[["joint", "sensor_model", "source"]].values
            == t2[["joint", "sensor_model", "source"]].values).all()
    # a side camera's lower-limb errors differ between the frames
    assert not np.allclose(t2w["mean_mm"], t2["mean_mm"], atol=1.0)
    imp = pd.read_csv(out / "improvements.csv")
    impw = pd.read_csv(out / "improvements_world.csv")
    assert list(impw.columns) == list(imp.columns) and len(impw) == len(imp) > 0
    np.testing.assert_allclose(impw["improvement_pct"], world.improvements["improvement_pct"],
                               atol=6e-4)
    assert not (out / "table3_segment_lengths_world.csv").exists()  # frame-independent
    assert set(world.table2_by_frame) == {"body", "world"}
    pd.testing.assert_frame_equal(world.table2_by_frame["body"], body.table2)


def test_first_page_gives_both_totals(runs) -> None:
    from pypdf import PdfReader

    out, body, world = runs
    rows = totals_rows(body.table2, body.table3, body.table2_by_frame, "body")
    fused = [r for r in rows if r[0] == "Kinect 2" and r[1] == "Fusion H"][0]
    tot = {f: t[(t["joint"] == "total") & (t["sensor_model"] == "kinect2")
                & (t["source"] == "fusion")].iloc[0] for f, t in body.table2_by_frame.items()}
    assert fused[2] == f"{tot['body']['mean_mm']:.0f} ± {tot['body']['sd_mm']:.0f}"
    assert fused[3] == f"{tot['world']['mean_mm']:.0f} ± {tot['world']['sd_mm']:.0f}"
    page = PdfReader(out / "report.pdf").pages[0].extract_text()
    assert "Table 2 total, body [mm]" in page and "Table 2 total, world [mm]" in page
    assert "Trunk direction (spine base to neck)" in page


def test_run_json_records_the_trunk_direction_difference(runs) -> None:
    out, body, _ = runs
    doc = json.loads((out / "run.json").read_text())
    trial = doc["summary"]["per_trial"][0]
    td = trial["trunk_direction_difference_deg"]
    assert set(td) == set(trial["camera_frames"])
    for v in td.values():
        assert set(v) == {"mean", "max"} and 0.0 < v["mean"] <= v["max"] < 45.0
    # the same numbers as the report's rows
    rows = trunk_rows(doc["summary"])
    assert len(rows) == len(td) and rows[0][3] == f"{td[rows[0][2]]['mean']:.1f}"
    assert trunk_summary_line(doc["summary"]).startswith("Trunk direction")


def test_trunk_direction_difference_is_the_angle_between_the_trunks() -> None:
    """A reference trunk turned by known angles about random axes, and moved rigidly: the
    angle comes back; a missing neck gives NaN."""
    rng = np.random.default_rng(3)
    names = ["spine_base", "hip_r", "hip_l", "neck"]
    n = 50
    ref = rng.normal(size=(n, 4, 3))
    angles = rng.uniform(0.0, 30.0, n)
    est = ref.copy()
    for i in range(n):
        axis = np.cross(ref[i, 3] - ref[i, 0], rng.normal(size=3))
        rot = Rotation.from_rotvec(np.radians(angles[i]) * axis / np.linalg.norm(axis))
        est[i] = rot.apply(ref[i] - ref[i, 0]) + ref[i, 0] + rng.normal(size=3)
    est[7, 3] = np.nan
    got = trunk_direction_difference_deg(est, names, ref, names)
    assert np.isnan(got[7])
    np.testing.assert_allclose(np.delete(got, 7), np.delete(angles, 7), atol=1e-9)
