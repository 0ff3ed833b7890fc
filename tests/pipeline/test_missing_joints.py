"""A recording that lacks joints nothing evaluates (a Kinect 2 export without hand joints)
validates with a note and runs; one that lacks a joint a table or the fusion needs is a
problem naming that joint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_eval.errors import ValidationFailed
from kinect_eval.io.kinect2_csv import load_kinect2_csv, write_kinect2_csv
from kinect_eval.pipeline.run import RunOptions, run_session
from kinect_eval.session.manifest_file import load_session
from kinect_eval.session.validate import joint_uses, validate_session
from kinect_eval.simulate import simulate_session


def _blank(path: Path, sdk_joints: tuple[str, ...]) -> None:
    """Rewrite a Kinect 2 CSV with ``sdk_joints`` NaN in every frame."""
    rec = load_kinect2_csv(path)
    pos = rec.positions_m.copy()
    for j in sdk_joints:
        pos[:, rec.layout.index_of(j)] = np.nan
    write_kinect2_csv(path, rec.__class__(**{**rec.__dict__, "positions_m": pos}))


@pytest.fixture(scope="module")
def handless(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("nohands") / "session"
    s = simulate_session(root, protocol="colombel2020", seed=21, tasks=["squat"],
                         repetitions=1, true_offsets=True)
    for f in sorted((s.root / "kinect2").glob("*.csv")):
        _blank(f, ("HandLeft", "HandRight"))
    return s.root


def test_joint_uses() -> None:
    assert joint_uses("hand_l") == []
    assert joint_uses("spine_chest") == []
    assert joint_uses("wrist_l") == ["Table 2", "Table 3 (forearm_l)", "the fusion"]
    assert joint_uses("spine_base") == ["the body frame", "Table 3 (hip_r, hip_l)",
                                        "the fusion"]
    assert joint_uses("head") == ["the fusion"]


def test_a_recording_without_hands_validates_with_a_note_and_runs(handless) -> None:
    rep = validate_session(load_session(handless))
    assert rep.ok, rep.problems
    hand_notes = [n for n in rep.notes if "HandLeft (hand_l)" in n]
    assert len(hand_notes) == 3  # one per Kinect 2 recording of the trial
    assert all("HandRight (hand_r)" in n and "the run goes on" in n for n in hand_notes)
    res = run_session(handless, None, RunOptions(variants=("H",), jobs=1))
    t2 = res.table2[res.table2["joint"] == "total"]
    k2 = t2[t2["sensor_model"] == "kinect2"]
    assert len(k2) == 4 and np.isfinite(k2["mean_mm"]).all()  # 3 raw + fusion H


def test_a_needed_joint_missing_is_a_problem_naming_it(handless, tmp_path) -> None:
    import shutil

    root = tmp_path / "session"
    shutil.copytree(handless, root)
    bad = sorted((root / "kinect2").glob("*.csv"))[0]
    _blank(bad, ("WristLeft",))
    rep = validate_session(load_session(root))
    assert len(rep.problems) == 1
    assert str(bad) in rep.problems[0]
    assert "joint WristLeft (wrist_l) is missing (NaN) in every frame" in rep.problems[0]
    assert "Table 2, Table 3 (forearm_l) and the fusion need it" in rep.problems[0]
    with pytest.raises(ValidationFailed, match="WristLeft"):
        run_session(root, None, RunOptions(variants=("H",), jobs=1))
