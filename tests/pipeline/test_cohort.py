"""Cohorts: the simulated cohort, the aggregation, the executors and failures."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from kinect_eval.pipeline.cohort import (
    Cohort,
    CohortOptions,
    CohortSession,
    SessionOutcome,
    aggregate,
    run_cohort,
)
from kinect_eval.pipeline.run import RunOptions
from kinect_eval.report.cohort_outputs import table_csv
from kinect_eval.session.cohort_file import dump_cohort, load_cohort
from kinect_eval.simulate.api import STATURE_BY_SEX_M, cohort_subject, simulate_cohort

TINY = {"tasks": ["squat"], "repetitions": 1, "duration_s": 4.0}
FAST = RunOptions(variants=("H",))


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    root = tmp_path_factory.mktemp("cohort") / "sim"
    return simulate_cohort(root, 3, seed=5, **TINY)


def test_simulated_cohort_is_listed_with_its_subjects(sim):
    co = load_cohort(sim.root)
    assert [s.subject for s in co.sessions] == ["S01", "S02", "S03"]
    for k, (s, simulated) in enumerate(zip(co.sessions, sim.sessions, strict=True), start=1):
        seed, sex, stature = cohort_subject(5, k)
        assert simulated.seed == seed == 5000 + k
        assert s.covariates == {"height_m": stature, "sex": sex}
        assert simulated.stature_m == pytest.approx(stature)  # the session has that stature
        mean, sd = STATURE_BY_SEX_M[sex]
        assert abs(stature - mean) <= 2.5 * sd + 1e-9
    assert cohort_subject(5, 1) == cohort_subject(5, 1) != cohort_subject(6, 1)


def _summary(subject: str, raw: float, fused: float, ref_len: float, cam_len: float
             ) -> pd.DataFrame:
    rows = []
    for src, placement, variant, v in (("raw", -80.0, "", raw), ("raw", 0.0, "", raw + 1),
                                       ("fusion", np.nan, "H", fused)):
        base = {"subject": subject, "sensor_model": "kinect2", "source": src,
                "placement_deg": placement, "variant": variant}
        rows.append({**base, "quantity": "joint_error", "item": "total", "mean_mm": v,
                     "sd_mm": 5.0, "rmse_mm": v + 2.0, "n_frames": 100})
        rows.append({**base, "quantity": "segment_length", "item": "upper_arm_l",
                     "mean_mm": cam_len, "sd_mm": 1.0, "rmse_mm": cam_len, "n_frames": 100})
    rows.append({"subject": subject, "sensor_model": "mocap", "source": "reference",
                 "placement_deg": np.nan, "variant": "", "quantity": "segment_length",
                 "item": "upper_arm_l", "mean_mm": ref_len, "sd_mm": 0.5, "rmse_mm": ref_len,
                 "n_frames": 120})
    return pd.DataFrame(rows)


def _outcomes() -> list[SessionOutcome]:
    raws, fused, refs = [100.0, 110.0, 120.0, 130.0], [90.0, 95.0, 100.0, 105.0], \
        [300.0, 310.0, 325.0, 330.0]
    return [SessionOutcome(f"S{k}", True, _summary(f"S{k}", r, f, ref, ref + 10.0))
            for k, (r, f, ref) in enumerate(zip(raws, fused, refs, strict=True), start=1)]


def test_aggregate_hand_computed_values_and_order_independence():
    co = Cohort("t", Path("cohort.toml"), (), seed=3, n_bootstrap=500)
    out = _outcomes()
    tables = aggregate(co, out, {"kinect2": [-80.0, 80.0]})
    t2 = tables.table2
    raw = t2[(t2["source"] == "raw") & (t2["placement_deg"] == -80.0)].iloc[0]
    assert raw["n_subjects"] == 4 and raw["mean_mm"] == pytest.approx(115.0)
    assert raw["between_sd_mm"] == pytest.approx(np.std([100, 110, 120, 130], ddof=1))
    assert raw["within_sd_mm"] == 5.0 and raw["rmse_mm"] == pytest.approx(117.0)
    assert raw["ci_low_mm"] < 115.0 < raw["ci_high_mm"]
    st = tables.stats.set_index(["analysis", "statistic"])
    paired = tables.stats[tables.stats["analysis"] == "fused_minus_raw"]
    # only the fused placements are compared (-80; 0 is not fused, +80 is absent)
    assert set(paired["versus"]) == {"kinect2 raw -80"}
    diff = st.loc[("fused_minus_raw", "mean_diff_mm"), "value"]
    assert float(diff) == pytest.approx(np.mean([-10, -15, -20, -25]))  # fused minus raw
    ba = tables.stats[(tables.stats["analysis"] == "agreement_with_reference")
                      & (tables.stats["placement_deg"] == -80.0)].set_index("statistic")
    assert ba.loc["ba_bias_mm", "value"] == pytest.approx(10.0)
    assert ba.loc["ba_loa_high_mm", "value"] == pytest.approx(10.0)  # SD of differences 0
    assert ba.loc["icc3_1", "value"] == pytest.approx(1.0)
    assert ba.loc["icc2_1", "value"] < 1.0  # the offset costs absolute agreement
    again = aggregate(co, list(reversed(out)), {"kinect2": [-80.0, 80.0]})
    for a, b in ((tables.table2, again.table2), (tables.table3, again.table3),
                 (tables.stats, again.stats)):
        assert table_csv(a) == table_csv(b)
    # a failed subject is left out of every statistic
    failed = aggregate(co, [*out[:3], SessionOutcome("S4", False, error="bad")],
                       {"kinect2": [-80.0]})
    assert set(failed.table2["n_subjects"]) == {3}


def _fake(session: CohortSession, out_dir: str | None, run_options: object = None, *,
          force: bool = False) -> SessionOutcome:
    """A task that does no work; crashes its process when told to (env variables)."""
    marker = Path(os.environ["KE_TEST_MARKERS"]) / session.subject
    if session.subject == os.environ.get("KE_TEST_ALWAYS_CRASH"):
        os._exit(3)
    if session.subject == os.environ.get("KE_TEST_RAISE"):
        raise RuntimeError("a bug")
    if session.subject == os.environ.get("KE_TEST_CRASH_ONCE") and not marker.exists():
        marker.write_text("crashed once")
        os._exit(3)
    k = int(session.subject[1:])
    return SessionOutcome(session.subject, True,
                          _summary(session.subject, 100.0 + k, 90.0 + k, 300.0, 305.0 + k))


def test_a_dead_worker_is_retried_once_and_a_second_death_reported(sim, tmp_path, monkeypatch):
    monkeypatch.setenv("KE_TEST_MARKERS", str(tmp_path))
    monkeypatch.setenv("KE_TEST_CRASH_ONCE", "S02")
    monkeypatch.setenv("KE_TEST_ALWAYS_CRASH", "S03")
    r = run_cohort(sim.manifest_path, None, CohortOptions(jobs=2), _task=_fake)
    by = {o.subject: o for o in r.outcomes}
    assert by["S01"].ok
    assert by["S02"].ok and by["S02"].attempts == 2  # its process died once: retried
    assert not by["S03"].ok and by["S03"].attempts == 2
    assert "failed twice" in by["S03"].error and "worker process died" in by["S03"].error
    assert r.summary["failed"] == [{"subject": "S03", "error": by["S03"].error, "attempts": 2}]
    assert set(r.table2["n_subjects"]) == {2}


def test_fail_fast_stops_at_the_first_failure(sim, tmp_path, monkeypatch):
    monkeypatch.setenv("KE_TEST_MARKERS", str(tmp_path))
    monkeypatch.setenv("KE_TEST_RAISE", "S01")
    r = run_cohort(sim.manifest_path, None, CohortOptions(jobs=1, fail_fast=True), _task=_fake)
    assert [o.ok for o in r.outcomes] == [False, False, False]
    assert r.outcomes[0].error == "RuntimeError: a bug" and r.outcomes[0].attempts == 1
    assert all("not run" in o.error for o in r.outcomes[1:])
    # without --fail-fast the others go on, and the failure is retried once
    r = run_cohort(sim.manifest_path, None, CohortOptions(jobs=1), _task=_fake)
    assert [o.ok for o in r.outcomes] == [False, True, True]
    assert r.outcomes[0].attempts == 2 and "failed twice: first RuntimeError" in \
        r.outcomes[0].error
    # with a pool: the failure is reported; what was running finishes
    r = run_cohort(sim.manifest_path, None, CohortOptions(jobs=2, fail_fast=True),
                   _task=_fake)
    assert not r.outcomes[0].ok and r.outcomes[0].error == "RuntimeError: a bug"


def test_dask_local_cluster_gives_byte_identical_tables(sim, tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    import cloudpickle
    import dask

    # the workers (processes of their own) crash on these subjects' tasks: S02 once, S03 always
    monkeypatch.setenv("KE_TEST_MARKERS", str(tmp_path))
    monkeypatch.setenv("KE_TEST_CRASH_ONCE", "S02")
    monkeypatch.setenv("KE_TEST_ALWAYS_CRASH", "S03")
    # two of the three subjects (kept short: 2 cores shared), listed by absolute path
    manifest = tmp_path / "cohort.toml"
    manifest.write_text(dump_cohort("two", [{"id": s, "session": str(sim.root / s)}
                                            for s in ("S01", "S03")], bootstrap=500),
                        encoding="utf-8")
    local = run_cohort(manifest, None, CohortOptions(jobs=1, run=FAST))
    assert not local.failed and set(local.table2["n_subjects"]) == {2}
    # a task is rescheduled once when its worker dies (docs/cohort.md: allowed-failures = 1);
    # worker-saturation 1: a worker holds only the task it runs, so that a death is charged to
    # that task alone (else a task queued on the dying worker counts a failure too)
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                     dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        on_cluster = run_cohort(manifest, None, CohortOptions(executor="dask", run=FAST),
                                client=client)
        cloudpickle.register_pickle_by_value(sys.modules[__name__])  # _fake to the workers
        try:
            crashes = run_cohort(sim.manifest_path, None, CohortOptions(executor="dask"),
                                 client=client, _task=_fake)
        finally:
            cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert not on_cluster.failed
    assert on_cluster.summary["executor"]["workers"] == 2
    by = {o.subject: o for o in crashes.outcomes}
    assert by["S01"].ok and by["S02"].ok  # S02's worker died once: its task ran again
    assert not by["S03"].ok and "KilledWorker" in by["S03"].error
    assert "failed twice" in by["S03"].error
    for a, b in ((local.table2, on_cluster.table2), (local.table3, on_cluster.table3),
                 (local.stats, on_cluster.stats)):
        assert table_csv(a) == table_csv(b)
    paired = local.stats[local.stats["analysis"] == "fused_minus_raw"]
    assert set(paired["versus"]) == {"kinect2 raw -80", "kinect2 raw +80",
                                     "azure_kinect raw -80", "azure_kinect raw +80"}


def test_a_broken_session_is_reported_and_the_rest_completes(sim, tmp_path):
    from pypdf import PdfReader

    from kinect_eval.cli.main import main

    root = tmp_path / "study"
    for sid in ("S01", "S02"):
        shutil.copytree(sim.root / sid, root / sid)
    (root / "cohort.toml").write_text('schema_version = 1\nname = "broken"\nglob = "S*"\n'
                                      '[statistics]\nbootstrap = 200\n', encoding="utf-8")
    for c3d in (root / "S02").rglob("*.c3d"):
        c3d.unlink()
    out = tmp_path / "out"
    rc = main(["cohort", str(root), "--out", str(out), "--variants", "H", "--quiet"])
    assert rc == 1
    info = json.loads((out / "cohort.json").read_text(encoding="utf-8"))
    assert [f["subject"] for f in info["failed"]] == ["S02"]
    assert "c3d" in info["failed"][0]["error"].lower()
    assert info["n_ok"] == 1 and info["sessions"]["S01"]["inputs"]
    assert (out / "sessions" / "S01" / "run.json").is_file()
    assert not (out / "sessions" / "S02").exists()
    t2 = pd.read_csv(out / "cohort_table2.csv")
    assert set(t2["n_subjects"]) == {1}
    assert {"mean_mm", "ci_low_mm", "rmse_mm", "within_sd_mm"} <= set(t2.columns)
    for name in ("cohort_table3.csv", "cohort_stats.csv", "bland_altman.png",
                 "per_subject_errors.png"):
        assert (out / name).stat().st_size > 0
    text = PdfReader(out / "cohort_report.pdf").pages[0].extract_text()
    assert "FAILED SESSIONS (1)" in text and "S02" in text
    # a non-empty --out is refused without --force
    assert main(["cohort", str(root), "--out", str(out), "--quiet"]) == 1


def test_cli_simulate_subjects_and_dask_needs_a_scheduler(tmp_path, capsys):
    from kinect_eval.cli.main import main

    out = tmp_path / "c"
    assert main(["simulate", str(out), "--subjects", "2", "--seed", "1", "--tasks", "squat",
                 "--repetitions", "1", "--duration-s", "2"]) == 0
    assert "2 subject(s)" in capsys.readouterr().out
    co = load_cohort(out / "cohort.toml")
    assert [s.subject for s in co.sessions] == ["S01", "S02"]
    assert co.sessions[1].covariates["height_m"] == cohort_subject(1, 2)[2]
    assert main(["cohort", str(out), "--out", str(tmp_path / "o"), "--executor", "dask"]) == 1
    assert "--scheduler" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before any output is made
