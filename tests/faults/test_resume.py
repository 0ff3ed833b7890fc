"""``kinect-eval cohort --resume``: a cohort killed (SIGKILL), interrupted (SIGTERM) and killed
in its final rename continues without redoing its complete sessions, and ends with the
tables of an uninterrupted run, byte for byte."""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from faultkit import (
    STOP_S,
    alive,
    beside,
    descendants,
    joined,
    kill_when_paused,
    lane,
    ok,
    one_line,
    run,
    start,
    wait_until,
)

pytestmark = pytest.mark.faults

TABLES = ("cohort_table2.csv", "cohort_table3.csv", "cohort_stats.csv", "cohort_subjects.csv")


def _records(out: Path) -> list[str]:
    """The subjects whose session completed in the stopped run (their resume records)."""
    sessions = out.parent / f".{out.name}.partial" / "sessions"
    if not sessions.is_dir():
        return []
    return sorted(p.name[1:-len(".resume.json")] for p in sessions.glob(".*.resume.json"))


def _uninterrupted(cohort: Path) -> dict[str, str]:
    """The cohort's four tables from an uninterrupted run (in this process, without files:
    the same code, ``run_cohort`` with no output folder; the CSV bytes as the CLI writes)."""
    from kinect_eval.pipeline.cohort import CohortOptions, run_cohort
    from kinect_eval.pipeline.run import RunOptions
    from kinect_eval.report.cohort_outputs import table_csv

    r = run_cohort(cohort, None, CohortOptions(run=RunOptions(variants=("H",))))
    t = r.tables
    return dict(zip(TABLES, (table_csv(t.table2), table_csv(t.table3), table_csv(t.stats),
                             table_csv(t.subjects)), strict=True))


@lane("test_cohort_killed_interrupted_and_resumed", "cohort_dir", "work")
def _cohort_chain(cohort_dir: Path, work: Path) -> None:
    rng = np.random.default_rng(2001)
    base = work / "cohort-resume"
    logs = base / "logs"
    cohort = base / "cohort"
    shutil.copytree(cohort_dir, cohort)
    out = base / "out"
    args = ["cohort", str(cohort), "--out", str(out), "--variants", "H", "--quiet"]

    # 1. SIGKILL at a random instant after its first session completed: no --out
    p = start([*args, "--jobs", "1"], logs)
    assert wait_until(lambda: bool(_records(out)) or p.popen.poll() is not None), p.stderr
    time.sleep(float(rng.uniform(0.0, 3.0)))
    p.popen.kill()
    p.wait()
    assert not out.exists()
    first = _records(out)
    assert first and len(first) < 3, first

    # 2. resumed with two workers, stopped by SIGTERM while they run: 143 within 2 s, one
    #    line saying how to continue, the workers gone, still no --out
    p = start([*args, "--resume", "--jobs", "2"], logs)
    assert wait_until(lambda: len(descendants(p.pid)) >= 2 or p.popen.poll() is not None)
    time.sleep(float(rng.uniform(0.0, 1.0)))
    kids = descendants(p.pid)
    t_sent = time.monotonic()
    p.popen.send_signal(signal.SIGTERM)
    assert p.wait(timeout=30) == 143, p.stderr
    assert time.monotonic() - t_sent <= STOP_S
    line = one_line(p.stderr)
    assert line.startswith("interrupted by SIGTERM") and "--resume" in line, line
    assert alive(kids) == [] and not out.exists()
    second = _records(out)
    assert set(first) <= set(second), (first, second)

    # 3. resumed to the end, killed in its final rename (stopped just before it): still no
    #    --out; its cohort.json (in the staging folder) lists what it reused and recomputed
    p = start([*args, "--resume", "--jobs", "1"], logs,
              env={"KINECT_EVAL_FAULT_PAUSE": f"commit:{out.name}"})
    kill_when_paused(p)
    assert not out.exists()
    staged = json.loads((out.parent / f".{out.name}.partial" / "cohort.json").read_text())
    assert staged["reused"] == second
    assert staged["recomputed"] == [s for s in ("S01", "S02", "S03") if s not in second]

    # 4. resumed: every session reused, the output appears, nothing is left beside it
    ok(run([*args, "--resume"], logs))
    info = json.loads((out / "cohort.json").read_text())
    assert info["reused"] == ["S01", "S02", "S03"] and info["recomputed"] == []
    assert beside(out) == []
    assert sorted(p.name for p in (out / "sessions").iterdir()) == [
        ".S01.resume.json", ".S02.resume.json", ".S03.resume.json", "S01", "S02", "S03"]
    ref = _uninterrupted(cohort)
    for name in TABLES:
        assert (out / name).read_text(encoding="utf-8") == ref[name], name



def test_cohort_killed_interrupted_and_resumed(lanes):
    """SIGKILL after the first session, SIGTERM while two workers run, SIGKILL in the final
    rename, then --resume to the end: every session reused, the uninterrupted tables."""
    joined(lanes, "test_cohort_killed_interrupted_and_resumed")


def test_a_session_is_reused_only_with_the_same_key(cohort_dir, tmp_path, monkeypatch):
    """The resume key: inputs' hashes, protocol, options, package version (each changed
    alone makes the record unusable); a record of another key or a missing folder: rerun."""
    import kinect_eval.pipeline.cohort as cohort_mod
    from kinect_eval.evaluation.cohort import SessionOutcome
    from kinect_eval.pipeline.run import RunOptions
    from kinect_eval.session.cohort_file import load_cohort

    co = load_cohort(cohort_dir)
    s = co.sessions[0]
    opts = RunOptions(variants=("H",), jobs=1)
    key = cohort_mod.session_key(s, opts)
    assert key is not None and any(p.endswith("session.toml") for p in key["inputs"])
    assert any(p.endswith("colombel2020.toml") for p in key["inputs"])  # the protocol's hash
    assert cohort_mod.session_key(s, dataclasses.replace(opts, variants=("noH",))) != key
    monkeypatch.setattr(cohort_mod, "__version__", "0.0.0-other")
    assert cohort_mod.session_key(s, opts) != key
    monkeypatch.undo()
    assert cohort_mod.session_key(s, opts) == key
    # one byte more in one input file (a copy of the session): another key
    copy = tmp_path / "copy"
    shutil.copytree(s.path, copy)
    moved = dataclasses.replace(s, path=copy)
    k_copy = cohort_mod.session_key(moved, opts)
    assert k_copy is not None and sorted(k_copy["inputs"].values()) == sorted(
        key["inputs"].values())  # same contents: same hashes (other paths)
    c3d = next(copy.rglob("*.c3d"))
    c3d.write_bytes(c3d.read_bytes() + b"\0")
    changed = cohort_mod.session_key(moved, opts)
    assert changed is not None and changed["inputs"][str(c3d)] != k_copy["inputs"][str(c3d)]

    import pandas as pd
    summary = pd.DataFrame({"subject": ["S01", "S01"], "placement_deg": [-80.0, float("nan")],
                            "variant": ["", "H"], "mean_mm": [0.1 + 0.2, 1e-300],
                            "n_frames": [100, 7]})
    sessions = tmp_path / "sessions"
    (sessions / s.subject).mkdir(parents=True)
    o = SessionOutcome(subject=s.subject, ok=True, summary=summary, elapsed_s=1.5,
                       worker="h:1", inputs=key["inputs"])
    cohort_mod._write_record(sessions, o, key)
    assert cohort_mod._reusable(sessions, s, key) is None  # no run.json: not complete
    (sessions / s.subject / "run.json").write_text("{}")
    back = cohort_mod._reusable(sessions, s, key)
    assert back is not None
    pd.testing.assert_frame_equal(back.summary, summary)  # exact values, same dtypes
    assert back.summary["mean_mm"].tolist() == [0.1 + 0.2, 1e-300]
    other = {**key, "inputs": {**key["inputs"], next(iter(key["inputs"])): "0" * 64}}
    assert cohort_mod._reusable(sessions, s, other) is None
