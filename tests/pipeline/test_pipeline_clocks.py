"""Clock offsets through the run: sync groups of the manifest, recording runs, the summary
and the untrusted-offset policy."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from kinect_eval.errors import KinectEvalError
from kinect_eval.pipeline.run import RunOptions, run_session
from kinect_eval.simulate import simulate_session

FRAME_S = 1 / 30


@pytest.fixture(scope="module")
def grouped(tmp_path_factory) -> Path:
    """A one-task simulated session whose three daisy-chained Azures are one sync group
    (none of the offsets given)."""
    root = tmp_path_factory.mktemp("simclk") / "session"
    simulate_session(root, protocol="colombel2020", seed=11, tasks=["squat"], repetitions=3)
    text = (root / "session.toml").read_text()
    text = re.sub(r'(id = "az_[^"]+"\n)', r'\1sync_group = "azure_chain"\n', text)
    (root / "session.toml").write_text(text)
    return root


def _truth(root: Path) -> dict[str, float]:
    doc = json.loads((root / "truth" / "cameras.json").read_text())
    return {k: v["time_offset_s"] for k, v in doc["trials"]["squat"].items()}


def test_a_sync_group_gets_one_offset_and_the_summary_says_how(grouped, tmp_path):
    from pypdf import PdfReader

    res = run_session(grouped, tmp_path / "out", RunOptions(variants=("H",)))
    run_json = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run_json["summary"]["clock_offsets"]["on_untrusted"] == "use"
    first_page = PdfReader(tmp_path / "out" / "report.pdf").pages[0].extract_text()
    assert "clock offsets: 6 estimated" in first_page
    offs = res.summary["per_trial"][0]["time_offsets_s"]
    truth = _truth(grouped)
    az = {k: v for k, v in offs.items() if k.startswith("az_")}
    assert len({v["offset_s"] for v in az.values()}) == 1
    for sid, v in az.items():
        assert v["clock"] == "group:azure_chain" and v["pooled"] == "group of 3"
        assert abs(v["offset_s"] - truth[sid]) < FRAME_S
        assert v["ci_s"][0] <= v["offset_s"] <= v["ci_s"][1]
    for sid, v in offs.items():
        if sid.startswith("k2_"):
            assert v["pooled"] == "camera" and v["clock"] == f"sensor:{sid}"
    clk = res.summary["clock_offsets"]
    assert clk["on_untrusted"] == "use"
    assert clk["estimated"] == 6
    assert "clock offsets: 6 estimated" in clk["text"]


def test_stop_policy_and_bad_policy(grouped, monkeypatch):
    """'stop' raises as soon as an estimate is untrusted; forced here by a trust rule no
    estimate can meet."""
    import kinect_eval.alignment.timealign as ta

    monkeypatch.setattr(ta, "TRUST_MAX_CI_HALFWIDTH_S", 0.0)
    monkeypatch.setattr(ta.estimate_joint_offset, "__kwdefaults__",
                        {**ta.estimate_joint_offset.__kwdefaults__, "max_ci_halfwidth_s": 0.0})
    with pytest.raises(KinectEvalError, match="trial squat: clock offset not trustworthy"):
        run_session(grouped, None, RunOptions(variants=("H",), on_untrusted="stop"))
    with pytest.raises(KinectEvalError, match="on_untrusted must be one of use, stop"):
        run_session(grouped, None, RunOptions(variants=("H",), on_untrusted="maybe"))
