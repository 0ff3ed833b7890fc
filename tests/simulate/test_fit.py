"""The fit: raw columns only, the pipeline's error definition, a stored result that holds."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kinect_eval.evaluation.published import load_published
from kinect_eval.joints import RETAINED_JOINTS, SEGMENTS
from kinect_eval.reference.bodyframe import to_body_frame
from kinect_eval.simulate import fit as F
from kinect_eval.simulate.protocol import load_simulation_protocol
from kinect_eval.simulate.recordings import simulate_arrays
from kinect_eval.simulate.truth import TRUTH_JOINTS


def test_targets_use_raw_columns_only_and_derive_kinect2_front() -> None:
    pub = load_published("colombel2020")
    t2, t3, notes = F.targets(pub, ["kinect2", "azure_kinect"])
    # change every fused cell: the targets must not move
    poisoned = {m: {c: ({j: (9999.0, 9999.0) for j in cells} if c.startswith("fusion")
                        else cells) for c, cells in cols.items()} for m, cols in pub.t2.items()}
    poisoned3 = {m: {c: ({g: (9999.0, 9999.0) for g in cells} if c != "raw" else cells)
                     for c, cells in cols.items()} for m, cols in pub.t3.items()}
    t2b, t3b, _ = F.targets(dataclasses.replace(pub, t2=poisoned, t3=poisoned3),
                            ["kinect2", "azure_kinect"])
    assert t2 == t2b and t3 == t3b
    assert set(t2["kinect2"]) == set(F.RAW_COLUMNS)
    assert t2["azure_kinect"]["raw_m80"]["elbow_l"] == (60, 36)
    front = t2["kinect2"]["raw_0"]
    assert np.mean([v[0] for v in front.values()]) == pytest.approx(82.0)
    assert np.mean([v[1] for v in front.values()]) == pytest.approx(36.0)
    assert any("derived" in n for n in notes)
    assert set(t3["kinect2"]) == set(SEGMENTS)


def test_measure_is_the_pipeline_error() -> None:
    proto = load_simulation_protocol("colombel2020")
    arr = simulate_arrays(proto, 5, tasks=["stepping"], repetitions=1, with_markers=False)
    t2, t3 = F.measure(arr)
    # independent computation for one camera and one joint
    ct = arr.trials[0].cameras["az_p80"]
    names = ["spine_base", *RETAINED_JOINTS]
    est = np.stack([ct.positions_m[:, ct.layout.canonical_index(n)] for n in names], axis=1)
    tru = ct.truth_m[:, [TRUTH_JOINTS.index(n) for n in names]]
    e = np.linalg.norm(to_body_frame(est, names) - to_body_frame(tru, names), axis=2)
    j = names.index("wrist_l")
    assert t2["azure_kinect"]["raw_p80"]["wrist_l"] == pytest.approx(
        (1000 * e[:, j].mean(), 1000 * e[:, j].std()))
    means = [t2["azure_kinect"]["raw_p80"][k][0] for k in RETAINED_JOINTS]
    assert t2["azure_kinect"]["raw_p80"]["total"][0] == pytest.approx(np.mean(means))
    # Table 3 pools the three placements of a model
    errs = []
    for sid in ("k2_0", "k2_m80", "k2_p80"):
        c = arr.trials[0].cameras[sid]
        p = np.stack([c.positions_m[:, c.layout.canonical_index(n)] for n in names], axis=1)
        a, b = SEGMENTS["upper_leg_r"]
        la = np.linalg.norm(p[:, names.index(b)] - p[:, names.index(a)], axis=1)
        ta, tb = TRUTH_JOINTS.index(a), TRUTH_JOINTS.index(b)
        lt = np.linalg.norm(c.truth_m[:, tb] - c.truth_m[:, ta], axis=1)
        errs.append(np.abs(la - lt))
    pooled = np.concatenate(errs) * 1000
    assert t3["kinect2"]["upper_leg_r"] == pytest.approx((pooled.mean(), pooled.std()))


def test_a_few_rounds_move_the_cells_towards_the_targets() -> None:
    proto = load_simulation_protocol("colombel2020")
    pub = load_published("colombel2020")
    blank = {m: dataclasses.replace(v, joint_error={}, length_error={})
             for m, v in proto.models.items()}
    proto = dataclasses.replace(proto, models=blank)
    t2, t3, _ = F.targets(pub, ["kinect2", "azure_kinect"])

    def misfit(p) -> float:  # type: ignore[no-untyped-def]
        s2, s3 = F.measure(simulate_arrays(p, 0, tasks=["squat"], repetitions=2,
                                           with_markers=False))
        rel = [abs(s2[m][c][j][0] - v[0]) / v[0] for m in t2 for c in t2[m]
               for j, v in t2[m][c].items()]
        rel += [abs(s3[m][g][0] - v[0]) / v[0] for m in t3 for g, v in t3[m].items()]
        return float(np.mean(rel))

    before = misfit(proto)
    fitted, _ = F.fit(proto, pub, seed=0, rounds=4, tasks=["squat"], repetitions=2,
                      log=lambda s: None)
    after = misfit(fitted)
    assert after < 0.5 * before
    assert after < 0.15


def test_fitted_block_round_trips(tmp_path: Path) -> None:
    proto = load_simulation_protocol("colombel2020")
    text = proto.path.read_text()
    block = F.render_fitted(proto, 0, ["a note"])
    new = F.replace_block(text, block)
    assert F.replace_block(new, block) == new
    path = tmp_path / "p.toml"
    path.write_text(new)
    tomllib.loads(new)
    again = load_simulation_protocol(path)
    for m, model in proto.models.items():
        for c, cells in model.joint_error.items():
            for j, (b, s, t) in cells.items():
                b2, s2, t2 = again.models[m].joint_error[c][j]
                assert math.isclose(b, b2, abs_tol=6e-5) and math.isclose(s, s2, abs_tol=6e-5)
                assert math.isclose(t, t2, abs_tol=6e-4)


def _published_row_mean(pub, model: str, column: str) -> float | None:
    """Mean of the published per-joint cells of a column (the paper's own total for Kinect 2
    at -80 deg, 124 mm, comes from its text and is not the mean of its rows)."""
    cells = [pub.table2(model, column, j) for j in RETAINED_JOINTS]
    if any(c is None for c in cells):
        return None
    return float(np.mean([c[0] for c in cells]))


def test_the_fit_converged_on_its_fitting_seed() -> None:
    """Seed 0 is what the sensor models were FITTED on: there the raw cells must match the
    paper closely (a statement about the fit, not a prediction)."""
    proto = load_simulation_protocol("colombel2020")
    pub = load_published("colombel2020")
    t2, t3 = F.measure(simulate_arrays(proto, 0, with_markers=False))
    for m in ("kinect2", "azure_kinect"):
        for c in F.RAW_COLUMNS:
            rows = _published_row_mean(pub, m, c)
            if rows is None:   # Kinect 2 at 0 deg: the paper gives no per-joint cells
                continue
            assert t2[m][c]["total"][0] == pytest.approx(rows, rel=0.02), (m, c)
            for j in RETAINED_JOINTS:
                cell = pub.table2(m, c, j)
                assert t2[m][c][j][0] == pytest.approx(cell[0], rel=0.20), (m, c, j)
        total3 = pub.table3(m, "raw", "total")
        assert t3[m]["total"][0] == pytest.approx(total3[0], rel=0.03)


def test_the_fit_predicts_the_raw_totals_on_a_held_out_seed() -> None:
    """Seed 1 (another subject, other noise) was not fitted on: every raw total, Kinect 2 at
    -80 deg included, stays within 15 % of the paper's (measured: at most 13 %), and Table 3's
    within 5 % (measured: 2 %)."""
    proto = load_simulation_protocol("colombel2020")
    pub = load_published("colombel2020")
    t2, t3 = F.measure(simulate_arrays(proto, 1, with_markers=False))
    for m in ("kinect2", "azure_kinect"):
        for c in F.RAW_COLUMNS:
            rows = _published_row_mean(pub, m, c)
            target = rows if rows is not None else pub.table2(m, c, "total")[0]
            assert t2[m][c]["total"][0] == pytest.approx(target, rel=0.15), (m, c)
        total3 = pub.table3(m, "raw", "total")
        assert t3[m]["total"][0] == pytest.approx(total3[0], rel=0.05)
