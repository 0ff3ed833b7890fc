"""A 10-minute single-trial session end to end: the `long` tier, run by CI after
`make test` (`make test-long`), not by the default suite."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pandas as pd
import pytest

from kinect_eval.io.c3d import load_c3d

pytestmark = pytest.mark.long

LENGTH_S = 600.0


def test_ten_minute_trial_end_to_end(tmp_path):
    session = tmp_path / "long"
    # simulated in a child process: a process started by this one carries this one's resident
    # size into its ru_maxrss (Linux counts the pre-exec copy), so this process stays small
    sim = subprocess.run(
        [sys.executable, "-m", "kinect_eval.cli.main", "simulate", str(session), "--seed", "11",
         "--tasks", "squat", "--repetitions", str(int(LENGTH_S / 3.0) + 2),
         "--duration-s", str(LENGTH_S)], capture_output=True, text=True)
    assert sim.returncode == 0, sim.stderr
    mocap = load_c3d(next((session / "mocap").glob("*.c3d")))
    assert mocap.time_s[-1] - mocap.time_s[0] > LENGTH_S - 5.0
    del mocap
    out = tmp_path / "out"
    err_file = tmp_path / "stderr.txt"
    with err_file.open("wb") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "kinect_eval.cli.main", "run", str(session), "--out",
             str(out), "--quiet", "--jobs", "1"],
            stdout=subprocess.DEVNULL, stderr=err)
        # wait4 on the run's pid: the peak of the run and of its children (the C3D writer's
        # forks, whose resident size counts the pages they share with the run)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    assert proc.returncode == 0, err_file.read_text()
    # The targets of docs/run.md, 500 MB constant and 0.5 MB per recorded second, give 800 MB for
    # 10 minutes (measured 2026-12-22: the run's own peak 640-650 MB with the numba kernels
    # loaded from their cache, about 95 MB more on a first run, which compiles them)
    bound_mb = 500 + 0.5 * LENGTH_S
    run = json.loads((out / "run.json").read_text())
    assert run["memory"]["peak_rss_mb"] < bound_mb, run["memory"]  # the run's own (VmHWM)
    assert usage.ru_maxrss / 1024 < bound_mb, usage.ru_maxrss / 1024  # kB on Linux
    t2 = pd.read_csv(out / "table2_joint_errors.csv")
    total = t2[(t2["joint"] == "total")]
    # every camera and fused variant evaluated over about 10 minutes at 30 Hz
    assert (total["n_frames"] > 0.9 * LENGTH_S * 30).all(), total[["variant", "n_frames"]]
    fused = total[total["source"] == "fusion"]
    raw_side = total[(total["source"] == "raw") & (total["placement_deg"].abs() == 80)]
    for model in ("kinect2", "azure_kinect"):
        assert (fused[fused["sensor_model"] == model]["mean_mm"].min()
                < raw_side[raw_side["sensor_model"] == model]["mean_mm"].min())
    assert run["timings_s"]["stages"]["fusion_H_kinect2"] > 0
    assert len(list((out / "fused").glob("*.c3d"))) == 10
