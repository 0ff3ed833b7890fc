"""The robustness matrix: per-seed rows from a run, the summary over seeds, the outputs, the
refusals; the out-of-sample world registration it scores with."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pypdf import PdfReader

from kinect_eval.alignment.calibration import apply_transform, register_to_reference
from kinect_eval.alignment.timealign import resample
from kinect_eval.errors import KinectEvalError, OutputError
from kinect_eval.evaluation.evaluate import joint_errors_m
from kinect_eval.evaluation.robustness import failing_cells
from kinect_eval.io.c3d import load_c3d
from kinect_eval.io.detect import load_skeleton
from kinect_eval.pipeline.robustness import (
    RobustnessOptions,
    RobustnessResult,
    rows_from_result,
    run_matrix,
    summarise,
)
from kinect_eval.pipeline.run import RunOptions, run_session
from kinect_eval.reference.centres import reference_joint_centres
from kinect_eval.reference.markersets import load_marker_set
from kinect_eval.report.figures import robustness_rows
from kinect_eval.report.robustness_outputs import write_outputs
from kinect_eval.session.manifest_file import load_session
from kinect_eval.simulate import simulate_session


@pytest.fixture(scope="module")
def world_run(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("rob") / "S"
    simulate_session(root, seed=1001, tasks=["squat", "stepping"], repetitions=1,
                     true_offsets=True)
    res = run_session(root, None, RunOptions(frame="world", variants=("noH",)))
    return root, res


def test_rows_from_a_run_agree_with_the_pipeline_s_improvements(world_run) -> None:
    _, res = world_run
    rows = pd.DataFrame(rows_from_result(res, "baseline", 1001))
    assert set(rows["frame"]) == {"body", "world"}
    world = rows[rows["frame"] == "world"]
    imp = res.improvements
    assert len(world) == len(imp) == 4                   # 2 models x 2 side cameras
    for _, r in world.iterrows():
        m = imp[(imp["sensor_model"] == r["sensor_model"]) & (imp["variant"] == r["variant"])
                & (imp["placement_deg"] == r["placement_deg"])]
        assert len(m) == 1
        assert r["raw_total_mm"] == pytest.approx(m["raw_total_mm"].iloc[0], rel=1e-9)
        assert r["fused_total_mm"] == pytest.approx(m["fused_total_mm"].iloc[0], rel=1e-9)
        assert r["improvement_pct"] == pytest.approx(m["improvement_pct"].iloc[0], rel=1e-9)
    body = rows[rows["frame"] == "body"]
    assert not np.allclose(body["raw_total_mm"].to_numpy(), world["raw_total_mm"].to_numpy())


def test_world_frame_scoring_uses_the_other_trial_s_registration(world_run) -> None:
    root, res = world_run
    assert res.parameters["world_registration"].startswith("out of sample")
    # independent computation: register k2_m80 on the stepping trial, score squat with it
    sess = load_session(root)
    trials = {t.id: t for t in sess.trials}
    sensor = next(s for s in sess.sensors if s.id == "k2_m80")
    mset = load_marker_set(sess.marker_set)

    def ref_rec(tid: str):
        t = trials[tid]
        ref = reference_joint_centres(load_c3d(t.c3d, subject=sess.subject), mset,
                                      measurements=sess.measurements)
        rec = load_skeleton(t.recordings["k2_m80"], sensor_model=sensor.model,
                            sdk_version=sensor.sdk_version, units=sensor.units)
        return ref, rec, float(t.time_offsets_s["k2_m80"])

    ref_s, rec_s, off_s = ref_rec("squat")
    ref_o, rec_o, off_o = ref_rec("stepping")
    other = register_to_reference(rec_o, ref_o, time_offset_s=off_o)
    own = register_to_reference(rec_s, ref_s, time_offset_s=off_s)
    at = resample(ref_s, rec_s.time_s - off_s)
    names = list(ref_s.names)

    def err(reg) -> np.ndarray:
        est = apply_transform(rec_s.canonical(names), reg.rotation, reg.translation_m)
        return joint_errors_m(est, names, at.positions_m, at.names, frame="world")

    cam = next(c for t in res.trials if t.trial_id == "squat" for c in t.cameras
               if c.sensor_id == "k2_m80")
    # kept as float32 (results.ERROR_DTYPE): equal to its rounding
    np.testing.assert_allclose(cam.joint_err_by_frame["world"], err(other), atol=1e-7,
                               equal_nan=True)
    assert np.nanmean(np.abs(err(own) - err(other))) > 1e-4   # in sample would differ


def test_summary_over_seeds_is_mean_min_max() -> None:
    rows = []
    for seed, (raw, fused) in zip((1000, 1001, 1002), ((100.0, 90.0), (110.0, 121.0),
                                                        (90.0, 81.0)), strict=True):
        rows.append({"profile": "p", "seed": seed, "sensor_model": "kinect2", "variant": "H",
                     "placement_deg": -80.0, "frame": "body", "raw_total_mm": raw,
                     "fused_total_mm": fused, "improvement_pct": (raw - fused) / raw * 100})
    t = summarise(pd.DataFrame(rows))
    assert len(t) == 1
    r = t.iloc[0]
    assert r["raw_total_mm"] == pytest.approx(100.0)
    assert r["fused_total_mm"] == pytest.approx(292.0 / 3)
    assert r["improvement_pct"] == pytest.approx((10.0 - 10.0 + 10.0) / 3)
    assert r["improvement_min_pct"] == pytest.approx(-10.0)
    assert r["improvement_max_pct"] == pytest.approx(10.0)
    assert r["seeds"] == "1000;1001;1002" and r["n_seeds"] == 3
    assert len(failing_cells(t)) == 1                      # one seed worse: the cell fails
    body = robustness_rows(t)
    assert body[0][:3] == ["p", "Kinect 2", "Fusion H"] and body[0][3].endswith("✗")


def test_outputs_are_written_whole(tmp_path: Path) -> None:
    rows = [{"profile": "baseline", "seed": 1000, "sensor_model": m, "variant": v,
             "placement_deg": p, "frame": f, "raw_total_mm": 100.0, "fused_total_mm": 80.0,
             "improvement_pct": 20.0}
            for m in ("kinect2", "azure_kinect") for v in ("H", "noH") for p in (-80.0, 80.0)
            for f in ("body", "world")]
    by_seed = pd.DataFrame(rows)
    res = RobustnessResult(table=summarise(by_seed), by_seed=by_seed,
                           options=RobustnessOptions(seeds=(1000,)), variants=("H", "noH"),
                           profiles=("baseline",), elapsed_s=1.0)
    out = write_outputs(res, tmp_path / "rob")
    assert {p.name for p in out.iterdir()} == {"robustness.csv", "robustness_by_seed.csv",
                                                "robustness.md", "robustness.pdf",
                                                "robustness.json", "robustness_verdicts.csv"}
    verdicts = pd.read_csv(out / "robustness_verdicts.csv")
    assert len(verdicts) == 8 and set(verdicts["verdict"]) == {"beats both"}
    assert json.loads((out / "robustness.json").read_text())["verdicts"] == {"beats both": 8}
    back = pd.read_csv(out / "robustness.csv")
    assert list(back.columns)[:9] == ["profile", "sensor_model", "variant", "placement_deg",
                                      "frame", "raw_total_mm", "fused_total_mm",
                                      "improvement_pct", "improvement_min_pct"]
    text = "".join(page.extract_text() for page in PdfReader(out / "robustness.pdf").pages)
    assert "Robustness" in text and "baseline" in text
    with pytest.raises(OutputError, match="not empty"):
        write_outputs(res, out)


def test_the_matrix_refuses_tuning_seeds_and_unknown_profiles() -> None:
    with pytest.raises(KinectEvalError, match=r"seed\(s\) 0 were used to tune"):
        run_matrix(RobustnessOptions(seeds=(0, 1000)))
    with pytest.raises(KinectEvalError, match="unknown stress profile 'nope'"):
        run_matrix(RobustnessOptions(profiles=("baseline", "nope")))
    with pytest.raises(KinectEvalError, match="variant"):
        run_matrix(RobustnessOptions(variants=("Hx",)))


def test_multiseed_is_mean_min_max_of_every_quantity(world_run) -> None:
    from kinect_eval.pipeline.robustness import multiseed, paper_rows

    _, res = world_run
    rows = paper_rows(res.table2, res.table3, res.improvements, 7)
    shifted = [{**r, "seed": 8, "value": r["value"] + 3.0} for r in rows]
    ms = multiseed(rows + shifted)
    assert set(ms["quantity"]) == {"table2_total_mm", "table3_total_mm", "improvement_pct"}
    assert len(ms) == len(rows)
    imp = res.improvements.iloc[0]
    key = f"fusion_{imp['variant']} vs raw_{'m' if imp['placement_deg'] < 0 else 'p'}" \
          f"{abs(imp['placement_deg']):g}"
    r = ms[(ms["column"] == key) & (ms["sensor_model"] == imp["sensor_model"])].iloc[0]
    assert r["min"] == pytest.approx(imp["improvement_pct"])
    assert r["max"] == pytest.approx(imp["improvement_pct"] + 3.0)
    assert r["mean"] == pytest.approx(imp["improvement_pct"] + 1.5)
    assert r["seed_7"] == pytest.approx(imp["improvement_pct"]) and r["seeds"] == "7;8"
    t2 = res.table2
    k2 = t2[(t2["joint"] == "total") & (t2["source"] == "raw") & (t2["sensor_model"] == "kinect2")
            & (t2["placement_deg"] == -80.0)]["mean_mm"].iloc[0]
    assert ms[(ms["column"] == "raw_m80") & (ms["quantity"] == "table2_total_mm")
              & (ms["sensor_model"] == "kinect2")]["seed_7"].iloc[0] == pytest.approx(k2)


def test_multiseed_run_refuses_tuning_seeds_and_skips_the_given_ones(monkeypatch) -> None:
    """MultiseedRun (reproduce-paper's background seeds): a tuning seed is refused before
    anything starts; the skipped seed is not run, its rows come from ``have``; every other
    seed is run once (here in this process, jobs = 1)."""
    import kinect_eval.pipeline.robustness as rb

    with pytest.raises(KinectEvalError, match=r"seed\(s\) 100 were used to tune"):
        rb.MultiseedRun("colombel2020", (1, 100), ("H",))
    ran = []

    def fake(args):
        _, seed, variants = args
        ran.append(seed)
        return [{"seed": seed, "quantity": "q", "sensor_model": "m", "column": "c",
                 "value": float(seed)}]

    monkeypatch.setattr(rb, "evaluate_paper_seed", fake)
    have = [{"seed": 1, "quantity": "q", "sensor_model": "m", "column": "c", "value": 10.0}]
    with rb.MultiseedRun("colombel2020", (1, 2, 3), ("H",), jobs=1, skip=[1]) as ms:
        assert [a[1] for a in ms.todo] == [2, 3]
        out = ms.result(have)
    assert ran == [2, 3]
    row = out.iloc[0]
    assert (row["min"], row["max"], row["n_seeds"]) == (2.0, 10.0, 3)
    assert row["mean"] == pytest.approx(5.0)


def test_cell_verdicts_apply_item_3s_rule() -> None:
    """Beats both / within 5 % of a far better placed camera / fails, on the worst seed."""
    from kinect_eval.evaluation.robustness import cell_verdicts, verdict_lines

    def rows(profile, raw_a, raw_b, fused, lo_a, lo_b):
        base = {"profile": profile, "sensor_model": "kinect2", "variant": "H", "frame": "body",
                "fused_total_mm": fused}
        return [{**base, "placement_deg": -80.0, "raw_total_mm": raw_a,
                 "improvement_min_pct": lo_a},
                {**base, "placement_deg": 80.0, "raw_total_mm": raw_b,
                 "improvement_min_pct": lo_b}]

    t = pd.DataFrame(rows("both", 120, 130, 100, 10.0, 20.0)
                     + rows("far", 100, 160, 104, -4.0, 30.0)        # 1.6 x apart, -4 %
                     + rows("near", 100, 110, 102, -2.0, 5.0)        # not far apart: fails
                     + rows("far_but_6", 100, 160, 106, -6.0, 30.0))  # beyond 5 %: fails
    v = cell_verdicts(t).set_index("profile")["verdict"]
    assert v.to_dict() == {"both": "beats both", "far": "within 5 %", "near": "fails",
                           "far_but_6": "fails"}
    text = "\n".join(verdict_lines(t))
    assert "1 of 4 cells" in text and "| far | kinect2 | H | body | 100 / 160 | 104 |" in text
