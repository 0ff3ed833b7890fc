"""`kinect-eval init` proposes sync groups from the recordings' time stamps."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from kinect_eval.cli.main import main
from kinect_eval.io.azure import write_azure_json
from kinect_eval.io.c3d import write_c3d
from kinect_eval.io.resources import load_layout
from kinect_eval.recordings import SkeletonRecording
from kinect_eval.session.propose import propose_sync_groups


def _azure(path: Path, t: np.ndarray, rng: np.random.Generator) -> None:
    lay = load_layout("azure_26")
    pos = rng.normal(scale=0.3, size=(t.size, lay.n_joints, 3)) + [0.0, 0.0, 2.5]
    rec = SkeletonRecording("azure_kinect", lay, t, pos, np.full(pos.shape[:2], -1, np.int8),
                            sdk_version="0.9.2", has_state=False)
    write_azure_json(path, rec, sdk_version="0.9.2")


def test_init_proposes_the_chain_whose_frames_coincide(tmp_path, rng, capsys):
    d = tmp_path / "S"
    for trial in ("squat", "tilt"):
        write_c3d(d / "mocap" / f"{trial}.c3d", ["LASI", "RASI"],
                  rng.normal(size=(100, 2, 3)), 100.0)
        frames = 3.0 + np.arange(90) / 30.0
        _azure(d / "azure" / f"master_{trial}.json", frames, rng)
        _azure(d / "azure" / f"sub1_{trial}.json", frames[5:] + 0.00016, rng)  # same clock
        _azure(d / "azure" / f"solo_{trial}.json", frames + 0.013, rng)  # its own phase
    assert main(["init", str(d)]) == 0
    out = capsys.readouterr().out
    text = (d / "session.toml").read_text()
    doc = tomllib.loads(text)
    groups = {s["id"]: s.get("sync_group") for s in doc["sensors"]}
    assert groups == {"master": "sync1", "sub1": "sync1", "solo": None}
    assert all("EDIT" in line for line in text.splitlines() if line.startswith("sync_group"))
    assert "sync group sync1: master, sub1" in out


def test_a_coincidence_in_one_trial_only_is_not_a_group():
    a = np.arange(100) / 30.0
    stamps = {"t1": {"a": a, "b": a + 0.0005, "c": a + 0.011},
              "t2": {"a": a, "b": a + 0.015, "c": a + 0.011}}
    assert propose_sync_groups(stamps) == {}
    stamps["t2"]["b"] = a + 0.001
    stamps["t1"]["d"] = a
    assert propose_sync_groups(stamps) == {"a": "sync1", "b": "sync1", "d": "sync1"}
