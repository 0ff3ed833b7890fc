"""A 10-minute single-trial session end to end (issue 15): the `long` tier, run by CI after
`make test` (`make test-long`), not by the default suite."""

from __future__ import annotations

import json
import resource
import subprocess
import sys

import pandas as pd
import pytest

from kinect_eval.simulate import simulate_session

pytestmark = pytest.mark.long

LENGTH_S = 600.0


def test_ten_minute_trial_end_to_end(tmp_path):
    session = tmp_path / "long"
    sim = simulate_session(session, protocol="colombel2020", seed=11, tasks=["squat"],
                           repetitions=int(LENGTH_S / 3.0) + 2, duration_s=LENGTH_S)
    n_mocap = sim.n_mocap_frames[sim.trials[0]]
    assert n_mocap / sim.mocap_rate_hz > LENGTH_S - 5.0
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "kinect_eval.cli.main", "run", str(session), "--out", str(out),
         "--quiet", "--jobs", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, stderr = proc.communicate()
    assert proc.returncode == 0, stderr.decode()
    # the largest child of this test process: the run. Issue 15's targets, 500 MB constant
    # and 0.5 MB per recorded second, give 800 MB for 10 minutes (measured ~450-600 MB)
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    assert peak_mb < 500 + 0.5 * LENGTH_S, peak_mb
    t2 = pd.read_csv(out / "table2_joint_errors.csv")
    total = t2[(t2["joint"] == "total")]
    # every camera and fused variant evaluated over about 10 minutes at 30 Hz
    assert (total["n_frames"] > 0.9 * LENGTH_S * 30).all(), total[["variant", "n_frames"]]
    fused = total[total["source"] == "fusion"]
    raw_side = total[(total["source"] == "raw") & (total["placement_deg"].abs() == 80)]
    for model in ("kinect2", "azure_kinect"):
        assert (fused[fused["sensor_model"] == model]["mean_mm"].min()
                < raw_side[raw_side["sensor_model"] == model]["mean_mm"].min())
    run = json.loads((out / "run.json").read_text())
    assert run["timings_s"]["stages"]["fusion_H_kinect2"] > 0
    assert len(list((out / "fused").glob("*.c3d"))) == 10
